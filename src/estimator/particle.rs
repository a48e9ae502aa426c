//! The paper's particle baseline (section 4.2, after Rohani et al.'s weighted road map):
//! hypotheses of the common error drawn uniformly over a box, each weighted by
//! `Π_i exp(−v_i(τ)²/(2σ_i²))` where `v_i(τ) = max(0, d_i(τ) − w_i)` is the violation of
//! vehicle *i*'s lane constraint (plus `max(0, −w_i − d_i(τ))` for two-sided lanes), and the
//! estimate is the weighted mean. Kept as a comparison for [`super::weighted`], which computes
//! the exact posterior instead.

use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::weighted::SIGMA_FLOOR_M;
use super::{EstimatorError, Vehicle};

/// Settings of the particle baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParticleParams {
    /// Number of particles (the paper: 1 000).
    pub particles: usize,
    /// Centre of the sampling box, metres east/north.
    pub center: Vector2<f64>,
    /// Half-width of the (square) sampling box, metres.
    pub half_width_m: f64,
    /// RNG seed (ChaCha8).
    pub seed: u64,
}

impl Default for ParticleParams {
    fn default() -> Self {
        Self {
            particles: 1000,
            center: Vector2::zeros(),
            half_width_m: 10.0,
            seed: 0,
        }
    }
}

/// Weighted-particle summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParticleEstimate {
    /// Weighted mean of the particles, metres east/north.
    pub common_error: Vector2<f64>,
    /// Weighted covariance of the particles, m².
    pub covariance: Matrix2<f64>,
    /// Kish effective sample size `(Σw)²/Σw²`.
    pub effective_sample_size: f64,
}

/// `Σ_i v_i(τ)²/(2σ_i²)`, the negative log weight of hypothesis `τ` (σ_i floored at
/// [`SIGMA_FLOOR_M`]).
pub fn violation_penalty(vehicles: &[Vehicle], tau: &Vector2<f64>) -> f64 {
    vehicles
        .iter()
        .map(|v| {
            let sigma = v.sigma().max(SIGMA_FLOOR_M);
            let d = v.offset() - v.normal().dot(tau);
            let mut violation = (d - v.half_width()).max(0.0);
            if v.two_sided() {
                violation += (-v.half_width() - d).max(0.0);
            }
            0.5 * (violation / sigma).powi(2)
        })
        .sum()
}

/// The particle estimate. Weights are normalised by the largest one, so some particle always
/// has weight 1 and the result is defined for any finite input.
pub fn estimate_particle(
    vehicles: &[Vehicle],
    params: &ParticleParams,
) -> Result<ParticleEstimate, EstimatorError> {
    if vehicles.is_empty() {
        return Err(EstimatorError::NoVehicles);
    }
    if params.particles == 0 {
        return Err(EstimatorError::InvalidParticleSettings {
            field: "particles",
            value: 0.0,
        });
    }
    if !(params.half_width_m.is_finite() && params.half_width_m > 0.0) {
        return Err(EstimatorError::InvalidParticleSettings {
            field: "half_width_m",
            value: params.half_width_m,
        });
    }
    if let Some(&value) = params.center.iter().find(|c| !c.is_finite()) {
        return Err(EstimatorError::InvalidParticleSettings {
            field: "center",
            value,
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let h = params.half_width_m;
    let particles: Vec<Vector2<f64>> = (0..params.particles)
        .map(|_| params.center + Vector2::new(rng.random_range(-h..h), rng.random_range(-h..h)))
        .collect();
    let log_weights: Vec<f64> = particles
        .iter()
        .map(|p| -violation_penalty(vehicles, p))
        .collect();
    let highest = log_weights
        .iter()
        .cloned()
        .fold(f64::NEG_INFINITY, f64::max);
    let weights: Vec<f64> = log_weights.iter().map(|l| (l - highest).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mean = particles
        .iter()
        .zip(&weights)
        .map(|(p, w)| p * *w)
        .sum::<Vector2<f64>>()
        / total;
    let covariance = particles
        .iter()
        .zip(&weights)
        .map(|(p, w)| (p - mean) * (p - mean).transpose() * *w)
        .sum::<Matrix2<f64>>()
        / total;
    let effective_sample_size = total * total / weights.iter().map(|w| w * w).sum::<f64>();
    Ok(ParticleEstimate {
        common_error: mean,
        covariance,
        effective_sample_size,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::{VehicleLimits, VehicleReport};

    fn vehicle(normal: [f64; 2], sigma: f64) -> Vehicle {
        Vehicle::from_report(
            0,
            &VehicleReport {
                fix: [0.0, 0.0],
                lane_point: [0.0, 0.0],
                normal,
                half_width: 2.0,
                sigma,
                two_sided: false,
            },
            &VehicleLimits::default(),
        )
        .unwrap()
    }

    /// Four orthogonal one-sided roads with zero offsets: Ω is the square [−2, 2]², and with
    /// σ = 0 (floored) only particles inside it keep weight, so the mean is near 0 and the
    /// covariance near the uniform square's 4/3 m² per axis.
    #[test]
    fn hard_square_gives_uniform_moments() {
        let vehicles: Vec<Vehicle> = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]
            .iter()
            .map(|&n| vehicle(n, 0.0))
            .collect();
        let params = ParticleParams {
            particles: 20_000,
            ..ParticleParams::default()
        };
        let estimate = estimate_particle(&vehicles, &params).unwrap();
        // ~3 200 particles land inside: standard error of the mean ≈ 1.15/√3200 ≈ 0.02 m.
        assert!(
            estimate.common_error.norm() < 0.1,
            "{:?}",
            estimate.common_error
        );
        for k in 0..2 {
            assert!((estimate.covariance[(k, k)] - 4.0 / 3.0).abs() < 0.1);
        }
    }

    #[test]
    fn seeded_and_rejects_bad_settings() {
        let vehicles = vec![vehicle([1.0, 0.0], 1.0)];
        let params = ParticleParams::default();
        assert_eq!(
            estimate_particle(&vehicles, &params),
            estimate_particle(&vehicles, &params)
        );
        let bad = ParticleParams {
            half_width_m: -1.0,
            ..params
        };
        assert_eq!(
            estimate_particle(&vehicles, &bad).unwrap_err().code(),
            "invalid_particle_settings"
        );
        assert_eq!(
            estimate_particle(&[], &params).unwrap_err().code(),
            "no_vehicles"
        );
    }
}
