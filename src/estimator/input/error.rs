//! The error of [`super::EstimateInput::parse`]: what is wrong, and where (a field path).

use std::fmt;

use super::{MAX_PARTICLES, MAX_PARTICLE_EVALUATIONS, MAX_WGS84_DISTANCE_M, METHOD_NAMES};
use crate::estimator::weighted::{MAX_PRIOR_STD_M, MIN_PRIOR_STD_M};
use crate::estimator::EstimatorError;
use crate::geodesy::GeodesyError;

/// Where a value sits in the request, e.g. `vehicles[3].half_width` or `prior.std_m`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldPath(String);

impl FieldPath {
    /// A top-level field.
    pub fn root(name: &str) -> Self {
        Self(name.to_string())
    }

    /// A field of vehicle `index`: `vehicles[index].name`.
    pub fn vehicle(index: usize, name: &str) -> Self {
        Self(format!("vehicles[{index}].{name}"))
    }

    /// A field inside this one: `self.name`.
    pub fn field(&self, name: &str) -> Self {
        Self(format!("{}.{name}", self.0))
    }

    /// The path as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for FieldPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Invalid input to an estimate. Each variant has a stable [`InputError::code`] and names
/// the offending field ([`InputError::path`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("unknown method {name:?}; valid methods: {}", METHOD_NAMES.join(", "))]
    UnknownMethod { name: String },
    #[error("unknown frame {name:?}; valid frames: enu, wgs84")]
    UnknownFrame { name: String },
    /// A field given for a method or frame that does not use it.
    #[error("`{path}` applies only {when}; remove it")]
    NotApplicable { path: FieldPath, when: &'static str },
    #[error("\"frame\": \"wgs84\" needs \"origin\": {{\"lat\": .., \"lon\": ..}}")]
    MissingOrigin,
    /// A WGS84 position (the origin, a fix or a lane point) that is not one; `hint` says
    /// when latitude and longitude look exchanged.
    #[error("{source}{hint}")]
    Position {
        path: FieldPath,
        source: GeodesyError,
        hint: String,
    },
    /// A WGS84 position farther than [`MAX_WGS84_DISTANCE_M`] from the origin.
    #[error("{path} is {distance_m:.0} m from origin, more than {MAX_WGS84_DISTANCE_M} m{advice}")]
    TooFarFromOrigin {
        path: FieldPath,
        distance_m: f64,
        advice: String,
    },
    #[error("{path} must be in [0, 1), got {value}")]
    OutlierProbability { path: FieldPath, value: f64 },
    #[error("prior.mean must be finite with |component| <= {limit:e} m")]
    PriorMean { limit: f64 },
    #[error(
        "prior.std_m must be finite and in [{MIN_PRIOR_STD_M:e}, {MAX_PRIOR_STD_M:e}] m, got {value}"
    )]
    PriorStd { value: f64 },
    #[error("particle.particles must be in 1..={MAX_PARTICLES}, got {value}")]
    ParticleCount { value: usize },
    #[error(
        "particles x vehicles = {evaluations} exceeds {MAX_PARTICLE_EVALUATIONS}; use fewer particles"
    )]
    ParticleEvaluations { evaluations: usize },
    #[error("particle.center must be finite with |component| <= {limit:e} m")]
    ParticleCenter { limit: f64 },
    #[error("particle.half_width_m must be finite, > 0 and <= {limit:e} m, got {value}")]
    ParticleHalfWidth { value: f64, limit: f64 },
    /// A check of the estimator layer ([`crate::estimator::Vehicle::from_report`], the vehicle
    /// count, the weighted posterior's smallest half-width), placed at `path`.
    #[error("{source}")]
    Estimator {
        path: FieldPath,
        source: EstimatorError,
    },
}

impl InputError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            InputError::UnknownMethod { .. } => "unknown_method",
            InputError::UnknownFrame { .. } => "unknown_frame",
            InputError::NotApplicable { .. } => "field_not_applicable",
            InputError::MissingOrigin => "missing_origin",
            InputError::Position { source, .. } => source.code(),
            InputError::TooFarFromOrigin { .. } => "too_far_from_origin",
            InputError::OutlierProbability { .. } => "invalid_outlier_probability",
            InputError::PriorMean { .. } | InputError::PriorStd { .. } => "invalid_prior",
            InputError::ParticleCount { .. }
            | InputError::ParticleEvaluations { .. }
            | InputError::ParticleCenter { .. }
            | InputError::ParticleHalfWidth { .. } => "invalid_particle_settings",
            InputError::Estimator { source, .. } => source.code(),
        }
    }

    /// The field the error is about, e.g. `vehicles[3].half_width`.
    pub fn path(&self) -> FieldPath {
        match self {
            InputError::UnknownMethod { .. } => FieldPath::root("method"),
            InputError::UnknownFrame { .. } => FieldPath::root("frame"),
            InputError::MissingOrigin => FieldPath::root("origin"),
            InputError::NotApplicable { path, .. }
            | InputError::Position { path, .. }
            | InputError::TooFarFromOrigin { path, .. }
            | InputError::OutlierProbability { path, .. }
            | InputError::Estimator { path, .. } => path.clone(),
            InputError::PriorMean { .. } => FieldPath::root("prior").field("mean"),
            InputError::PriorStd { .. } => FieldPath::root("prior").field("std_m"),
            InputError::ParticleCount { .. } | InputError::ParticleEvaluations { .. } => {
                FieldPath::root("particle").field("particles")
            }
            InputError::ParticleCenter { .. } => FieldPath::root("particle").field("center"),
            InputError::ParticleHalfWidth { .. } => {
                FieldPath::root("particle").field("half_width_m")
            }
        }
    }

    /// An error of [`crate::estimator::Vehicle::from_report`] (or the weighted posterior's
    /// smallest half-width) for vehicle `index`, at the field it names.
    pub(super) fn vehicle(index: usize, source: EstimatorError) -> Self {
        let field = match &source {
            EstimatorError::NonFinite { field, .. } | EstimatorError::OutOfRange { field, .. } => {
                Some(*field)
            }
            EstimatorError::ZeroNormal { .. } => Some("normal"),
            EstimatorError::NonPositiveHalfWidth { .. }
            | EstimatorError::HalfWidthTooSmall { .. } => Some("half_width"),
            EstimatorError::NegativeSigma { .. } => Some("sigma"),
            // Not about one field of a vehicle: the vehicle as a whole.
            EstimatorError::NoVehicles
            | EstimatorError::TooManyVehicles { .. }
            | EstimatorError::InvalidPrior { .. }
            | EstimatorError::InvalidOutlierProbability { .. }
            | EstimatorError::OutlierOverrideCount { .. }
            | EstimatorError::InvalidParticleSettings { .. }
            | EstimatorError::PriorOutOfRange { .. }
            | EstimatorError::NotConverged { .. }
            | EstimatorError::Cancelled => None,
        };
        let path = match field {
            Some(field) => FieldPath::vehicle(index, field),
            None => FieldPath(format!("vehicles[{index}]")),
        };
        InputError::Estimator { path, source }
    }
}
