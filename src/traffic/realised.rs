//! One draw of a prediction, run through the service's own estimators (issue 9).
//!
//! A draw makes N road normals from the heading distribution ([`draw_normals`]) and then one
//! of three things, chosen by [`Estimator`]:
//!
//! - **`linearized`** (the paper's eq. 24 with exact geometry): `e = sqrt(|c(Ω₀)|² + σ² Σ|J_i|²)`
//!   on the noise-free polygon Ω₀, through [`crate::estimator::linearized_error`]. This is an
//!   RMS over noise of the *linearised centroid*, not the error of an estimator that runs.
//! - **`centroid`** and **`weighted`**: a realised run. The common error is drawn from the
//!   weighted estimator's default prior, `τ ~ N(0, (10 m)² I)` ([`WeightedParams::default`]).
//!   Vehicle *i* is on its lane centre `p_i = 0` plus a lateral offset `o_i` along the outward
//!   normal (`o_i = 0` unless `lateral_std_m > 0`, then `o_i ~ N(0, lateral_std_m²)` truncated
//!   to the lane, `|o_i| < w`, by rejection with at most [`MAX_LATERAL_TRIES`] tries, then
//!   uniform on (−w, w)), and reports the fix `x_i = p_i + (o_i + s_i) n_i + τ` with the
//!   non-common error `s_i ~ N(0, σ²)` along its normal. Lanes are one-sided as in the paper's
//!   eq. 4 (`(x_i − τ − p_i)·n_i < w`), each with `sigma = σ`. The vehicles go through the same
//!   code as `POST /cmm/estimate` with its defaults (the Ω and centroid of `estimate_centroid`,
//!   through `centroid_of_omega`, which skips its covariance, or `estimate_weighted` (its mean
//!   only, `estimate_weighted_mean_to`) with prior N(0, (10 m)² I) and ε = 0.01), and the
//!   draw's error is `e = |τ̂ − τ|`. The weighted draws integrate to
//!   [`Tolerances::PREDICTION`] (1 mm in the mean instead of the 0.05 mm of an estimate;
//!   measured to move a draw's mean by at most 4.5 mm, with up to 9× fewer evaluations).
//!
//! Outcomes that give no error are counted by kind ([`Outcome`]); the statistics are in
//! [`super::predict`].

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::distribution::HEADING_BINS;
use super::predict::{PredictParams, WithinBin};
use crate::cancel::CancelToken;
use crate::estimator::weighted::{estimate_weighted_mean_to, Tolerances, WeightedParams};
use crate::estimator::{
    centroid_of_omega, EstimatorError, Status, Vehicle, VehicleLimits, VehicleReport,
};

/// Most rejection tries for one truncated lateral offset before falling back to uniform.
pub const MAX_LATERAL_TRIES: usize = 64;

/// Which estimator a prediction describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimator {
    /// The weighted posterior mean of `POST /cmm/estimate` (`method: weighted`), realised.
    /// Always answers, so it is the default.
    #[default]
    Weighted,
    /// The exact centroid of Ω (`method: centroid`, the paper's eq. 7), realised; empty Ω
    /// (infeasible) draws are counted, not scored.
    Centroid,
    /// The paper's eq. 24 with exact geometry: the linearised centroid's RMS over noise on
    /// the noise-free Ω₀. Not a realised run; kept to reproduce the paper's tables.
    Linearized,
}

impl Estimator {
    /// The name used in queries and answers.
    pub fn name(self) -> &'static str {
        match self {
            Estimator::Weighted => "weighted",
            Estimator::Centroid => "centroid",
            Estimator::Linearized => "linearized",
        }
    }

    /// Parses a query value.
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "weighted" => Some(Estimator::Weighted),
            "centroid" => Some(Estimator::Centroid),
            "linearized" => Some(Estimator::Linearized),
            _ => None,
        }
    }

    /// Every value, in documentation order.
    pub const ALL: [Estimator; 3] = [
        Estimator::Weighted,
        Estimator::Centroid,
        Estimator::Linearized,
    ];
}

/// What one draw gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    /// The draw's error `e_k`, metres.
    Error(f64),
    /// Ω (or Ω₀) has infinite area: the centroid does not exist.
    Unbounded,
    /// The estimator reported an empty Ω.
    Infeasible,
    /// The estimator returned an error or a non-finite value (never expected; counted).
    Failed,
}

/// The heading cdf over [`HEADING_BINS`] bins from a pmf (normalised; last entry exactly 1).
pub fn heading_cdf(heading_pmf: &[f64; HEADING_BINS]) -> [f64; HEADING_BINS] {
    let mut cdf = [0.0; HEADING_BINS];
    let mut acc = 0.0;
    for (c, p) in cdf.iter_mut().zip(heading_pmf) {
        acc += p;
        *c = acc;
    }
    cdf.iter_mut().for_each(|c| *c /= acc);
    cdf[HEADING_BINS - 1] = 1.0;
    cdf
}

/// Draws `n` outward normals into `normals`: a heading bin from `cdf`, a heading inside it
/// (uniform, or the centre), and the normal at bearing heading + 90° (right-hand traffic),
/// `n = (sin, cos)` of the bearing in (east, north).
pub fn draw_normals(
    rng: &mut ChaCha8Rng,
    cdf: &[f64; HEADING_BINS],
    n: usize,
    within_bin: WithinBin,
    normals: &mut Vec<Vector2<f64>>,
) {
    normals.clear();
    let bin_width = 360.0 / HEADING_BINS as f64;
    for _ in 0..n {
        let u: f64 = rng.random();
        let bin = cdf.partition_point(|&c| c <= u).min(HEADING_BINS - 1);
        let within = match within_bin {
            WithinBin::Uniform => rng.random::<f64>(),
            WithinBin::Centre => 0.5,
        };
        let heading = (bin as f64 + within) * bin_width;
        let normal_bearing = (heading + 90.0).to_radians();
        normals.push(Vector2::new(normal_bearing.sin(), normal_bearing.cos()));
    }
}

/// A lateral offset inside a lane of half-width `w`: N(0, std²) truncated to (−w, w) (see the
/// module documentation); 0 when `std == 0`.
fn lateral_offset(rng: &mut ChaCha8Rng, std: f64, w: f64) -> f64 {
    if std <= 0.0 {
        return 0.0;
    }
    for _ in 0..MAX_LATERAL_TRIES {
        let z: f64 = rng.sample(StandardNormal);
        let o = std * z;
        if o.abs() < w {
            return o;
        }
    }
    w * (2.0 * rng.random::<f64>() - 1.0)
}

/// The vehicles of one realised draw and the true common error `τ` (module documentation).
pub fn draw_vehicles(
    rng: &mut ChaCha8Rng,
    normals: &[Vector2<f64>],
    params: &PredictParams,
    prior_std_m: f64,
) -> Result<(Vec<Vehicle>, Vector2<f64>), EstimatorError> {
    let tau = Vector2::new(
        prior_std_m * rng.sample::<f64, _>(StandardNormal),
        prior_std_m * rng.sample::<f64, _>(StandardNormal),
    );
    let sigma = params.sigma2_m2.sqrt();
    let w = params.half_width_m;
    let limits = VehicleLimits::default();
    // Sized up front: collecting an iterator of `Result`s cannot, and grew the vector in steps.
    let mut vehicles = Vec::with_capacity(normals.len());
    for (i, normal) in normals.iter().enumerate() {
        let offset = lateral_offset(rng, params.lateral_std_m, w);
        let noise = sigma * rng.sample::<f64, _>(StandardNormal);
        let fix = normal * (offset + noise) + tau;
        vehicles.push(Vehicle::from_report(
            i,
            &VehicleReport {
                fix: [fix.x, fix.y],
                lane_point: [0.0, 0.0],
                normal: [normal.x, normal.y],
                half_width: w,
                sigma,
                two_sided: false,
            },
            &limits,
        )?);
    }
    Ok((vehicles, tau))
}

/// One draw with its own generator `ChaCha8Rng::seed_from_u64(seed)` (module documentation).
/// `cancel` reaches the weighted estimator, which checks it while it integrates.
pub fn one_draw(
    cdf: &[f64; HEADING_BINS],
    n: usize,
    params: &PredictParams,
    seed: u64,
    normals: &mut Vec<Vector2<f64>>,
    cancel: &CancelToken,
) -> Outcome {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    draw_normals(&mut rng, cdf, n, params.within_bin, normals);
    if params.estimator == Estimator::Linearized {
        let sigma = params.sigma2_m2.sqrt();
        return match crate::estimator::linearized_error(normals, params.half_width_m, sigma, false)
        {
            Some(e) if e.mean_square_m2().is_finite() => Outcome::Error(e.mean_square_m2().sqrt()),
            Some(_) => Outcome::Failed,
            None => Outcome::Unbounded,
        };
    }
    let weighted = WeightedParams::default();
    let Ok((vehicles, tau)) = draw_vehicles(&mut rng, normals, params, weighted.prior.std_m) else {
        return Outcome::Failed;
    };
    let estimate = match params.estimator {
        Estimator::Centroid => {
            let (status, centroid) = centroid_of_omega(&vehicles);
            match status {
                Status::Ok => centroid,
                Status::Unbounded => return Outcome::Unbounded,
                Status::Infeasible => return Outcome::Infeasible,
            }
        }
        _ => estimate_weighted_mean_to(&vehicles, &weighted, &Tolerances::PREDICTION, cancel)
            .ok()
            .map(|w| w.common_error),
    };
    match estimate.map(|t| (t - tau).norm()) {
        Some(e) if e.is_finite() => Outcome::Error(e),
        _ => Outcome::Failed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimator_names_round_trip() {
        for e in Estimator::ALL {
            assert_eq!(Estimator::parse(e.name()), Some(e));
            assert_eq!(
                serde_json::to_value(e).unwrap(),
                serde_json::Value::String(e.name().into())
            );
        }
        assert_eq!(Estimator::parse("mean"), None);
    }

    #[test]
    fn lateral_offsets_stay_inside_the_lane_with_the_truncated_normal_variance() {
        // Truncated N(0, 1) on (−1, 1): variance 1 − 2φ(1)/(2Φ(1) − 1) = 0.291 (closed form).
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let draws: Vec<f64> = (0..40_000)
            .map(|_| lateral_offset(&mut rng, 1.0, 1.0))
            .collect();
        assert!(draws.iter().all(|o| o.abs() < 1.0));
        let var = draws.iter().map(|o| o * o).sum::<f64>() / draws.len() as f64;
        let phi1 = (-0.5f64).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let big_phi1 = 0.841_344_746_068_542_9;
        let expected = 1.0 - 2.0 * phi1 / (2.0 * big_phi1 - 1.0);
        assert!((var - expected).abs() < 0.01, "{var} vs {expected}");
        // A very wide offset distribution falls back to uniform: still inside the lane.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        assert!((0..1000).all(|_| lateral_offset(&mut rng, 1e3, 0.5).abs() <= 0.5));
    }

    #[test]
    fn a_realised_draw_puts_the_truth_inside_the_lanes() {
        // Zero noise, centre lanes: τ satisfies every constraint with margin w.
        let params = PredictParams {
            sigma2_m2: 0.0,
            ..PredictParams::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let normals: Vec<Vector2<f64>> = (0..12)
            .map(|i| {
                let a = f64::from(i) * 0.5;
                Vector2::new(a.cos(), a.sin())
            })
            .collect();
        let (vehicles, tau) = draw_vehicles(&mut rng, &normals, &params, 10.0).unwrap();
        for v in &vehicles {
            assert!(((v.fix() - tau - v.lane_point()).dot(&v.normal())).abs() < 1e-12);
        }
    }
}
