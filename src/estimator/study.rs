//! Seeded, deterministic studies of the weighted estimator, as plain functions returning rows:
//!
//! - [`fig5`]: the paper's Fig. 5, mean square error against N for orthogonal and uniformly
//!   random road directions with σ = 1 m, with fitted log-log slopes;
//! - [`outlier_study`]: a fraction of vehicles matched to the wrong lane, centroid against the
//!   weighted posterior with and without the outlier mixture;
//! - [`particle_gap`]: the paper's particle baseline against the exact posterior.
//!
//! Every trial draws from its own ChaCha8 stream seeded by `(seed, study, N, trial)`, so the
//! results do not depend on the order or the number of threads that compute them.
//!
//! Simulation model (paper section 4, `w = 2 m`): road normal `n_i` at angle `θ_i`; the true
//! position lies `s_i ~ U(−w, w)` off the lane centre along `n_i`; the fix is
//! `x_i = p_i + (s_i + η_i) n_i + τ*` with `η_i ~ N(0, σ²)` and a common error
//! `τ* ~ N(0, (3 m)² I)`. A wrong-lane vehicle reports the lane centre `p_i ± 2w n_i`.

use std::f64::consts::PI;

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::particle::{estimate_particle, ParticleParams};
use super::weighted::{estimate_weighted, WeightedParams};
use super::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};

/// Standard deviation of the simulated common error per axis, metres.
pub const TRUE_COMMON_ERROR_STD_M: f64 = 3.0;

/// Distribution of road directions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoadLayout {
    /// Normals at 0°, 90°, 180°, 270° in turn (equal numbers when N is a multiple of 4).
    Orthogonal,
    /// Normals at independent uniform angles.
    Uniform,
}

/// One simulated CMM snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scenario {
    pub vehicles: usize,
    pub layout: RoadLayout,
    /// Non-common error σ along the normal, metres.
    pub sigma_m: f64,
    /// Lane half-width w, metres.
    pub half_width_m: f64,
    pub two_sided: bool,
    /// Probability that a vehicle is matched to the neighbouring lane.
    pub wrong_lane_fraction: f64,
}

/// Simulated vehicles (as reported), the true common error, and which are wrong-lane.
pub fn simulate(
    scenario: &Scenario,
    rng: &mut ChaCha8Rng,
) -> (Vec<Vehicle>, Vector2<f64>, Vec<bool>) {
    let truth = Vector2::new(
        TRUE_COMMON_ERROR_STD_M * rng.sample::<f64, _>(StandardNormal),
        TRUE_COMMON_ERROR_STD_M * rng.sample::<f64, _>(StandardNormal),
    );
    let w = scenario.half_width_m;
    let mut wrong = Vec::with_capacity(scenario.vehicles);
    let vehicles = (0..scenario.vehicles)
        .map(|i| {
            let angle = match scenario.layout {
                RoadLayout::Orthogonal => 0.5 * PI * (i % 4) as f64,
                RoadLayout::Uniform => rng.random_range(0.0..2.0 * PI),
            };
            let normal = Vector2::new(angle.cos(), angle.sin());
            let lane_point = Vector2::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
            );
            let inside = rng.random_range(-w..w);
            let noise = scenario.sigma_m * rng.sample::<f64, _>(StandardNormal);
            let fix = lane_point + normal * (inside + noise) + truth;
            let is_wrong = rng.random::<f64>() < scenario.wrong_lane_fraction;
            let reported_lane = if is_wrong {
                let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
                lane_point + normal * (2.0 * w * side)
            } else {
                lane_point
            };
            wrong.push(is_wrong);
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix: [fix.x, fix.y],
                    lane_point: [reported_lane.x, reported_lane.y],
                    normal: [normal.x, normal.y],
                    half_width: w,
                    sigma: scenario.sigma_m,
                    two_sided: scenario.two_sided,
                },
                &VehicleLimits::default(),
            )
            .expect("simulated values are finite and in range")
        })
        .collect();
    (vehicles, truth, wrong)
}

/// SplitMix64 finaliser: a seed per `(seed, study, n, trial)`.
fn trial_seed(seed: u64, study: u64, n: usize, trial: usize) -> u64 {
    let mut z = seed
        ^ study.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (n as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9)
        ^ (trial as u64).wrapping_mul(0x94D0_49BB_1331_11EB);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Least-squares slope of `ln y` against `ln x` (NaN with fewer than two points).
pub fn log_log_slope(xs: &[f64], ys: &[f64]) -> f64 {
    let points: Vec<(f64, f64)> = xs.iter().zip(ys).map(|(x, y)| (x.ln(), y.ln())).collect();
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    sxy / sxx
}

/// Settings of [`fig5`].
#[derive(Debug, Clone, PartialEq)]
pub struct Fig5Config {
    pub counts: Vec<usize>,
    pub trials: usize,
    pub sigma_m: f64,
    pub half_width_m: f64,
    pub seed: u64,
}

impl Default for Fig5Config {
    fn default() -> Self {
        Self {
            counts: vec![4, 8, 16, 32, 64, 128, 256],
            trials: 200,
            sigma_m: 1.0,
            half_width_m: 2.0,
            // The seed of `cmm-accuracy simulate` (its --seed default), so that the CLI and
            // the long test print the README's table.
            seed: 1,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fig5Row {
    pub layout: RoadLayout,
    pub vehicles: usize,
    pub trials: usize,
    /// Mean of `|τ̂ − τ*|²` over trials, m².
    pub mse_m2: f64,
    /// Standard error of that mean, m².
    pub mse_standard_error_m2: f64,
}

/// Fig. 5 result: rows and the fitted log-log slope of MSE against N per layout.
#[derive(Debug, Clone, PartialEq)]
pub struct Fig5 {
    pub rows: Vec<Fig5Row>,
    /// Slopes fitted over all N.
    pub orthogonal_slope: f64,
    pub uniform_slope: f64,
    /// Slopes fitted over N ≥ 16 only (small uniform snapshots are often unbounded, so their
    /// error is set by the prior, which steepens the all-N fit).
    pub orthogonal_slope_large_n: f64,
    pub uniform_slope_large_n: f64,
}

/// Fig. 5: one-sided lanes (the paper's constraints), weighted estimator with default
/// parameters (prior N(0, (10 m)²), ε = 0.01).
pub fn fig5(config: &Fig5Config) -> Fig5 {
    let mut rows = Vec::new();
    for (study, layout) in [(1, RoadLayout::Orthogonal), (2, RoadLayout::Uniform)] {
        for &n in &config.counts {
            let scenario = Scenario {
                vehicles: n,
                layout,
                sigma_m: config.sigma_m,
                half_width_m: config.half_width_m,
                two_sided: false,
                wrong_lane_fraction: 0.0,
            };
            let errors: Vec<f64> = (0..config.trials)
                .map(|trial| {
                    let mut rng =
                        ChaCha8Rng::seed_from_u64(trial_seed(config.seed, study, n, trial));
                    let (vehicles, truth, _) = simulate(&scenario, &mut rng);
                    let estimate = estimate_weighted(&vehicles, &WeightedParams::default())
                        .expect("simulated input is valid");
                    (estimate.common_error - truth).norm_squared()
                })
                .collect();
            let (mean, standard_error) = mean_and_standard_error(&errors);
            rows.push(Fig5Row {
                layout,
                vehicles: n,
                trials: config.trials,
                mse_m2: mean,
                mse_standard_error_m2: standard_error,
            });
        }
    }
    let slope = |layout, smallest: usize| {
        let (xs, ys): (Vec<f64>, Vec<f64>) = rows
            .iter()
            .filter(|r| r.layout == layout && r.vehicles >= smallest)
            .map(|r| (r.vehicles as f64, r.mse_m2))
            .unzip();
        log_log_slope(&xs, &ys)
    };
    Fig5 {
        orthogonal_slope: slope(RoadLayout::Orthogonal, 0),
        uniform_slope: slope(RoadLayout::Uniform, 0),
        orthogonal_slope_large_n: slope(RoadLayout::Orthogonal, 16),
        uniform_slope_large_n: slope(RoadLayout::Uniform, 16),
        rows,
    }
}

fn mean_and_standard_error(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let mean = values.iter().sum::<f64>() / n;
    let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (mean, (variance / n).sqrt())
}

fn rms(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    (values.iter().map(|v| v * v).sum::<f64>() / values.len() as f64).sqrt()
}

/// Settings of [`outlier_study`].
#[derive(Debug, Clone, PartialEq)]
pub struct OutlierConfig {
    pub fractions: Vec<f64>,
    pub vehicles: usize,
    pub trials: usize,
    pub sigma_m: f64,
    pub half_width_m: f64,
    /// ε of the robust weighted run.
    pub outlier_probability: f64,
    pub seed: u64,
}

impl Default for OutlierConfig {
    fn default() -> Self {
        Self {
            fractions: vec![0.0, 0.05, 0.2],
            vehicles: 20,
            trials: 200,
            sigma_m: 0.3,
            half_width_m: 2.0,
            outlier_probability: 0.05,
            seed: 7,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutlierRow {
    pub wrong_lane_fraction: f64,
    pub trials: usize,
    /// RMS error of the centroid over the trials where Ω was bounded and non-empty, metres.
    pub centroid_rms_m: f64,
    pub centroid_ok: usize,
    pub centroid_infeasible: usize,
    pub centroid_unbounded: usize,
    /// RMS error of the weighted posterior mean with ε = 0, metres (all trials).
    pub weighted_rms_eps0_m: f64,
    /// RMS error with ε = `outlier_probability`, metres (all trials).
    pub weighted_rms_eps_m: f64,
    /// Mean posterior outlier probability of wrong-lane and of correct vehicles (ε > 0 run).
    pub mean_outlier_probability_wrong: f64,
    pub mean_outlier_probability_correct: f64,
}

/// Outlier study on uniform roads with two-sided lanes.
pub fn outlier_study(config: &OutlierConfig) -> Vec<OutlierRow> {
    config
        .fractions
        .iter()
        .enumerate()
        .map(|(k, &fraction)| {
            let scenario = Scenario {
                vehicles: config.vehicles,
                layout: RoadLayout::Uniform,
                sigma_m: config.sigma_m,
                half_width_m: config.half_width_m,
                two_sided: true,
                wrong_lane_fraction: fraction,
            };
            let (mut centroid_errors, mut eps0_errors, mut eps_errors) = (vec![], vec![], vec![]);
            let (mut infeasible, mut unbounded) = (0, 0);
            let (mut wrong_p, mut correct_p) = (vec![], vec![]);
            for trial in 0..config.trials {
                let mut rng = ChaCha8Rng::seed_from_u64(trial_seed(
                    config.seed,
                    10 + k as u64,
                    config.vehicles,
                    trial,
                ));
                let (vehicles, truth, wrong) = simulate(&scenario, &mut rng);
                let centroid = estimate_centroid(&vehicles);
                match centroid.status {
                    Status::Ok => centroid_errors
                        .push((centroid.common_error.expect("ok has an estimate") - truth).norm()),
                    Status::Infeasible => infeasible += 1,
                    Status::Unbounded => unbounded += 1,
                }
                let mut params = WeightedParams {
                    outlier_probability: 0.0,
                    ..WeightedParams::default()
                };
                let plain = estimate_weighted(&vehicles, &params).expect("valid input");
                eps0_errors.push((plain.common_error - truth).norm());
                params.outlier_probability = config.outlier_probability;
                let robust = estimate_weighted(&vehicles, &params).expect("valid input");
                eps_errors.push((robust.common_error - truth).norm());
                for (p, is_wrong) in robust.outlier_probability.iter().zip(&wrong) {
                    if *is_wrong {
                        wrong_p.push(*p);
                    } else {
                        correct_p.push(*p);
                    }
                }
            }
            let mean = |v: &[f64]| {
                if v.is_empty() {
                    f64::NAN
                } else {
                    v.iter().sum::<f64>() / v.len() as f64
                }
            };
            OutlierRow {
                wrong_lane_fraction: fraction,
                trials: config.trials,
                centroid_rms_m: rms(&centroid_errors),
                centroid_ok: centroid_errors.len(),
                centroid_infeasible: infeasible,
                centroid_unbounded: unbounded,
                weighted_rms_eps0_m: rms(&eps0_errors),
                weighted_rms_eps_m: rms(&eps_errors),
                mean_outlier_probability_wrong: mean(&wrong_p),
                mean_outlier_probability_correct: mean(&correct_p),
            }
        })
        .collect()
}

/// Settings of [`particle_gap`].
#[derive(Debug, Clone, PartialEq)]
pub struct ParticleGapConfig {
    pub counts: Vec<usize>,
    pub trials: usize,
    pub sigma_m: f64,
    pub seed: u64,
}

impl Default for ParticleGapConfig {
    fn default() -> Self {
        Self {
            counts: vec![4, 16, 64],
            trials: 100,
            sigma_m: 1.0,
            seed: 11,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParticleGapRow {
    pub vehicles: usize,
    pub trials: usize,
    /// RMS of `|particle mean − exact posterior mean|`, metres.
    pub rms_difference_m: f64,
    /// RMS error against the truth of the particle and of the exact posterior mean, metres.
    pub particle_rms_error_m: f64,
    pub weighted_rms_error_m: f64,
    /// Mean Kish effective sample size of the particle weights.
    pub mean_effective_sample_size: f64,
}

/// Particle baseline (1 000 particles in the ±10 m box around the prior mean, per-trial seed)
/// against the exact weighted posterior (ε = 0, default prior), uniform one-sided roads.
pub fn particle_gap(config: &ParticleGapConfig) -> Vec<ParticleGapRow> {
    config
        .counts
        .iter()
        .map(|&n| {
            let scenario = Scenario {
                vehicles: n,
                layout: RoadLayout::Uniform,
                sigma_m: config.sigma_m,
                half_width_m: 2.0,
                two_sided: false,
                wrong_lane_fraction: 0.0,
            };
            let (mut gap, mut particle_err, mut exact_err, mut ess) = (vec![], vec![], vec![], 0.0);
            for trial in 0..config.trials {
                let seed = trial_seed(config.seed, 20, n, trial);
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let (vehicles, truth, _) = simulate(&scenario, &mut rng);
                let params = WeightedParams {
                    outlier_probability: 0.0,
                    ..WeightedParams::default()
                };
                let exact = estimate_weighted(&vehicles, &params).expect("valid input");
                let particle = estimate_particle(
                    &vehicles,
                    &ParticleParams {
                        seed,
                        ..ParticleParams::default()
                    },
                )
                .expect("valid input");
                gap.push((particle.common_error - exact.common_error).norm());
                particle_err.push((particle.common_error - truth).norm());
                exact_err.push((exact.common_error - truth).norm());
                ess += particle.effective_sample_size;
            }
            ParticleGapRow {
                vehicles: n,
                trials: config.trials,
                rms_difference_m: rms(&gap),
                particle_rms_error_m: rms(&particle_err),
                weighted_rms_error_m: rms(&exact_err),
                mean_effective_sample_size: ess / config.trials as f64,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slope_of_a_power_law() {
        let xs = [4.0, 8.0, 16.0, 32.0];
        let ys: Vec<f64> = xs.iter().map(|x: &f64| 3.0 * x.powf(-1.5)).collect();
        assert!((log_log_slope(&xs, &ys) + 1.5).abs() < 1e-12);
    }

    #[test]
    fn orthogonal_layout_balances_directions_and_wrong_lanes_shift_by_two_widths() {
        let scenario = Scenario {
            vehicles: 8,
            layout: RoadLayout::Orthogonal,
            sigma_m: 0.0,
            half_width_m: 2.0,
            two_sided: true,
            wrong_lane_fraction: 0.5,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (vehicles, truth, wrong) = simulate(&scenario, &mut rng);
        for (i, (v, is_wrong)) in vehicles.iter().zip(&wrong).enumerate() {
            let angle = 0.5 * PI * (i % 4) as f64;
            assert!((v.normal() - Vector2::new(angle.cos(), angle.sin())).norm() < 1e-12);
            // With σ = 0 the truth satisfies |d_i(τ*)| < w exactly for correct vehicles and
            // lies 2w off for wrong-lane ones.
            let d = v.offset() - v.normal().dot(&truth);
            if *is_wrong {
                assert!(d.abs() > 2.0 - 1e-9 && d.abs() < 6.0 + 1e-9, "{d}");
            } else {
                assert!(d.abs() < 2.0, "{d}");
            }
        }
    }

    #[test]
    fn studies_are_deterministic() {
        let config = Fig5Config {
            counts: vec![4, 8],
            trials: 3,
            ..Fig5Config::default()
        };
        // Debug strings: with N < 16 only, the large-N slopes are NaN, and NaN ≠ NaN.
        assert_eq!(
            format!("{:?}", fig5(&config)),
            format!("{:?}", fig5(&config))
        );
        let outliers = OutlierConfig {
            vehicles: 8,
            trials: 2,
            ..OutlierConfig::default()
        };
        // Debug strings: rows may hold NaN (no wrong-lane vehicle drawn), and NaN ≠ NaN.
        assert_eq!(
            format!("{:?}", outlier_study(&outliers)),
            format!("{:?}", outlier_study(&outliers))
        );
    }
}
