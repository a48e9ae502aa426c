//! The method settings of an estimate: the weighted posterior's prior and outlier
//! probabilities, and the particle baseline's box, count and seed.

use nalgebra::Vector2;

use super::{
    FieldPath, InputError, RawParticle, RawVehicle, MAX_PARTICLES, MAX_PARTICLE_EVALUATIONS,
};
use crate::estimator::particle::ParticleParams;
use crate::estimator::weighted::{Prior, WeightedParams, MAX_PRIOR_STD_M, MIN_PRIOR_STD_M};
use crate::estimator::VehicleLimits;

/// An outlier probability ε, which must lie in [0, 1).
fn outlier_probability(value: f64, path: FieldPath) -> Result<f64, InputError> {
    if value.is_finite() && (0.0..1.0).contains(&value) {
        Ok(value)
    } else {
        Err(InputError::OutlierProbability { path, value })
    }
}

/// The weighted posterior's settings: the defaults of [`WeightedParams`] overridden by the
/// request. Checks the prior mean (`|component| <=` [`VehicleLimits::max_abs_coordinate_m`]),
/// the prior std (in [[`MIN_PRIOR_STD_M`], [`MAX_PRIOR_STD_M`]] m) and every ε.
pub(super) fn weighted(
    prior: Option<super::RawPrior>,
    request_epsilon: Option<f64>,
    vehicles: &[RawVehicle],
) -> Result<WeightedParams, InputError> {
    let mut params = WeightedParams::default();
    if let Some(prior) = prior {
        let mean = prior
            .mean
            .unwrap_or([params.prior.mean.x, params.prior.mean.y]);
        let std_m = prior.std_m.unwrap_or(params.prior.std_m);
        let limit = VehicleLimits::default().max_abs_coordinate_m;
        if !mean.iter().all(|v| v.is_finite() && v.abs() <= limit) {
            return Err(InputError::PriorMean { limit });
        }
        if !(std_m.is_finite() && (MIN_PRIOR_STD_M..=MAX_PRIOR_STD_M).contains(&std_m)) {
            return Err(InputError::PriorStd { value: std_m });
        }
        params.prior = Prior {
            mean: Vector2::new(mean[0], mean[1]),
            std_m,
        };
    }
    if let Some(eps) = request_epsilon {
        params.outlier_probability =
            outlier_probability(eps, FieldPath::root("outlier_probability"))?;
    }
    params.vehicle_outlier_probability = vehicles
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.outlier_probability
                .map(|eps| outlier_probability(eps, FieldPath::vehicle(i, "outlier_probability")))
                .transpose()
        })
        .collect::<Result<_, _>>()?;
    Ok(params)
}

/// The particle baseline's settings: the defaults of [`ParticleParams`] overridden by the
/// request. At most [`MAX_PARTICLES`] particles and [`MAX_PARTICLE_EVALUATIONS`] particle ×
/// vehicle evaluations; the box centre within the coordinate limit, its half-width in
/// (0, [`VehicleLimits::max_length_m`]].
pub(super) fn particle(
    input: Option<RawParticle>,
    vehicles: usize,
) -> Result<ParticleParams, InputError> {
    let mut params = ParticleParams::default();
    let Some(input) = input else {
        return Ok(params);
    };
    if let Some(particles) = input.particles {
        if particles == 0 || particles > MAX_PARTICLES {
            return Err(InputError::ParticleCount { value: particles });
        }
        params.particles = particles;
    }
    let evaluations = params.particles.saturating_mul(vehicles);
    if evaluations > MAX_PARTICLE_EVALUATIONS {
        return Err(InputError::ParticleEvaluations { evaluations });
    }
    let limits = VehicleLimits::default();
    if let Some(center) = input.center {
        if !center
            .iter()
            .all(|c| c.is_finite() && c.abs() <= limits.max_abs_coordinate_m)
        {
            return Err(InputError::ParticleCenter {
                limit: limits.max_abs_coordinate_m,
            });
        }
        params.center = Vector2::new(center[0], center[1]);
    }
    if let Some(h) = input.half_width_m {
        if !(h.is_finite() && h > 0.0 && h <= limits.max_length_m) {
            return Err(InputError::ParticleHalfWidth {
                value: h,
                limit: limits.max_length_m,
            });
        }
        params.half_width_m = h;
    }
    if let Some(seed) = input.seed {
        params.seed = seed;
    }
    Ok(params)
}
