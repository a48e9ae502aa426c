//! Input ranges of the weighted posterior: what its numerics support.
//!
//! The bounds keep every quantity the quadrature forms far from underflow and overflow:
//! the prior precision `1/s₀²` lies in [1e-8, 1e6] m⁻², every slope `|n_i|/σ_i` is at most
//! `1/`[`SIGMA_FLOOR_M`] = 100 m⁻¹, every standardized offset `|u_i|` stays below ~1e10 (so
//! `u_i²` is finite), and a two-sided lane's standardized width `2w_i/σ_i` is at least
//! `2·MIN_HALF_WIDTH_M / MAX_LENGTH_M = 2e-10`, which [`super::log_ndtr_interval`] resolves
//! without cancellation. Outside them the request is refused with a stable code; inside them
//! every loop is bounded anyway, and a result that is not usable is `not_converged`.

use super::{EstimatorError, Vehicle, WeightedParams};

/// Smallest lane half-width the weighted posterior accepts, metres (1 µm). Narrower lanes are
/// physically meaningless and, for two-sided lanes, make `Φ(u) − Φ(u − 2w/σ)` vanish in f64.
pub const MIN_HALF_WIDTH_M: f64 = 1e-6;
/// Accepted range of the prior standard deviation `s₀`, metres: 1 mm to 10 km.
pub const MIN_PRIOR_STD_M: f64 = 1e-3;
/// See [`MIN_PRIOR_STD_M`].
pub const MAX_PRIOR_STD_M: f64 = 1e4;
/// Largest accepted `|component|` of the prior mean and of a vehicle's coordinates, metres.
pub const MAX_COORDINATE_M: f64 = 1e7;
/// Largest accepted half-width and σ, metres.
pub const MAX_LENGTH_M: f64 = 1e4;

/// Checks the parameters and the vehicles against the posterior's bounds; returns each
/// vehicle's ε.
pub(super) fn validate(
    vehicles: &[Vehicle],
    params: &WeightedParams,
) -> Result<Vec<f64>, EstimatorError> {
    if vehicles.is_empty() {
        return Err(EstimatorError::NoVehicles);
    }
    let prior = &params.prior;
    if !(prior.std_m.is_finite() && prior.std_m > 0.0) {
        return Err(EstimatorError::InvalidPrior {
            field: "std_m",
            value: prior.std_m,
        });
    }
    for value in prior.mean.iter() {
        if !value.is_finite() {
            return Err(EstimatorError::InvalidPrior {
                field: "mean",
                value: *value,
            });
        }
    }
    if !(MIN_PRIOR_STD_M..=MAX_PRIOR_STD_M).contains(&prior.std_m) {
        return Err(EstimatorError::PriorOutOfRange {
            field: "std_m",
            value: prior.std_m,
            min: MIN_PRIOR_STD_M,
            max: MAX_PRIOR_STD_M,
        });
    }
    for value in prior.mean.iter() {
        if value.abs() > MAX_COORDINATE_M {
            return Err(EstimatorError::PriorOutOfRange {
                field: "mean",
                value: *value,
                min: -MAX_COORDINATE_M,
                max: MAX_COORDINATE_M,
            });
        }
    }
    for (index, v) in vehicles.iter().enumerate() {
        validate_vehicle(index, v)?;
    }
    let valid = |e: f64| (0.0..1.0).contains(&e);
    if !valid(params.outlier_probability) {
        return Err(EstimatorError::InvalidOutlierProbability {
            index: None,
            value: params.outlier_probability,
        });
    }
    if params.vehicle_outlier_probability.len() > vehicles.len() {
        return Err(EstimatorError::OutlierOverrideCount {
            count: params.vehicle_outlier_probability.len(),
            vehicles: vehicles.len(),
        });
    }
    let mut epsilon = vec![params.outlier_probability; vehicles.len()];
    for (index, value) in params.vehicle_outlier_probability.iter().enumerate() {
        if let Some(value) = *value {
            if !valid(value) {
                return Err(EstimatorError::InvalidOutlierProbability {
                    index: Some(index),
                    value,
                });
            }
            epsilon[index] = value;
        }
    }
    Ok(epsilon)
}

/// The weighted posterior's own bounds on a vehicle. [`Vehicle::from_report`] already
/// guarantees finite values, a unit normal, `w_i > 0` and `σ_i >= 0`; what is left is the
/// lower bound [`MIN_HALF_WIDTH_M`] and the ranges [`MAX_COORDINATE_M`] and [`MAX_LENGTH_M`],
/// which a vehicle built with looser [`crate::estimator::VehicleLimits`] than the default
/// may exceed.
fn validate_vehicle(index: usize, v: &Vehicle) -> Result<(), EstimatorError> {
    for (field, point) in [("fix", v.fix()), ("lane_point", v.lane_point())] {
        for value in point.iter() {
            if value.abs() > MAX_COORDINATE_M {
                return Err(EstimatorError::OutOfRange {
                    index,
                    field,
                    value: *value,
                    limit: MAX_COORDINATE_M,
                });
            }
        }
    }
    if v.half_width() < MIN_HALF_WIDTH_M {
        return Err(EstimatorError::HalfWidthTooSmall {
            index,
            value: v.half_width(),
            min: MIN_HALF_WIDTH_M,
        });
    }
    for (field, value) in [("half_width", v.half_width()), ("sigma", v.sigma())] {
        if value > MAX_LENGTH_M {
            return Err(EstimatorError::OutOfRange {
                index,
                field,
                value,
                limit: MAX_LENGTH_M,
            });
        }
    }
    Ok(())
}
