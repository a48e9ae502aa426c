//! CMM estimators of the common GNSS error.
//!
//! Notation follows the paper (Shen, Sun and Zhao), section 2. Vehicle *i* reports a fix
//! `x_i`, a lane-centre point `p_i`, the lane's outward unit normal `n_i` and half-width `w_i`
//! (all in metres, local east/north frame). Its signed offset from the lane centre along the
//! normal is `d_i = (x_i − p_i)·n_i`. The common error `τ` is feasible when
//! `(x_i − τ − p_i)·n_i < w_i`, i.e. `−n_i·τ < w_i − d_i` (paper eqs. 2–4); a two-sided lane adds
//! `n_i·τ < w_i + d_i`.

pub mod centroid;
pub mod input;
pub mod particle;
pub mod study;
pub mod vehicle;
pub mod weighted;

pub use centroid::{
    centroid_of_omega, estimate_centroid, linearized_error, linearized_error_for, CentroidEstimate,
    LinearizedError,
};
pub use vehicle::{Vehicle, VehicleLimits, VehicleReport, UNIT_NORMAL_TOLERANCE};

use serde::Serialize;

/// Outcome of the centroid rule on the feasible set Ω.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Ω is a non-empty bounded polygon; the estimate is its centroid.
    Ok,
    /// All normals lie in a closed half-circle: Ω has infinite area and no centroid.
    Unbounded,
    /// Ω is empty, or has zero area (constraints that only touch) or an area below
    /// [`centroid::MIN_AREA_M2`] (numerically meaningless).
    Infeasible,
}

/// Invalid estimator input. Each variant has a stable [`EstimatorError::code`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EstimatorError {
    #[error("no vehicles were given: at least one is required")]
    NoVehicles,
    #[error("{count} vehicles were given, more than the limit of {limit}")]
    TooManyVehicles { count: usize, limit: usize },
    #[error("vehicle {index}: {field} is not a finite number")]
    NonFinite { index: usize, field: &'static str },
    #[error("vehicle {index}: the normal has zero length; give the lane's outward normal")]
    ZeroNormal { index: usize },
    #[error("vehicle {index}: half_width must be > 0 m, got {value}")]
    NonPositiveHalfWidth { index: usize, value: f64 },
    #[error("vehicle {index}: sigma must be >= 0 m, got {value}")]
    NegativeSigma { index: usize, value: f64 },
    #[error("vehicle {index}: |{field}| = {value:e} exceeds the limit of {limit:e} m")]
    OutOfRange {
        index: usize,
        field: &'static str,
        value: f64,
        limit: f64,
    },
    #[error("prior.{field} must be a finite number (std_m > 0 m), got {value}")]
    InvalidPrior { field: &'static str, value: f64 },
    #[error("outlier probability{} must be in [0, 1), got {value}", match index { Some(i) => format!(" of vehicle {i}"), None => String::new() })]
    InvalidOutlierProbability { index: Option<usize>, value: f64 },
    #[error("{count} per-vehicle outlier probabilities were given for {vehicles} vehicles")]
    OutlierOverrideCount { count: usize, vehicles: usize },
    #[error("particle baseline: {field} is invalid, got {value}")]
    InvalidParticleSettings { field: &'static str, value: f64 },
    #[error(
        "vehicle {index}: half_width must be >= {min:e} m for method \"weighted\", got {value:e}"
    )]
    HalfWidthTooSmall { index: usize, value: f64, min: f64 },
    #[error("prior.{field} must be in [{min:e}, {max:e}] m, got {value:e}")]
    PriorOutOfRange {
        field: &'static str,
        value: f64,
        min: f64,
        max: f64,
    },
    /// The weighted posterior's quadrature ended without a usable result (non-finite moments,
    /// or its budget ran out with an a-posteriori mean error above the reporting bound).
    #[error(
        "the weighted posterior did not converge ({detail}); the input is numerically degenerate"
    )]
    NotConverged { detail: String },
    /// The computation's [`crate::cancel::CancelToken`] was cancelled (timeout, client gone,
    /// shutdown).
    #[error("the estimate was cancelled before it finished")]
    Cancelled,
}

impl From<crate::cancel::Cancelled> for EstimatorError {
    fn from(_: crate::cancel::Cancelled) -> Self {
        EstimatorError::Cancelled
    }
}

impl EstimatorError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            EstimatorError::NoVehicles => "no_vehicles",
            EstimatorError::TooManyVehicles { .. } => "too_many_vehicles",
            EstimatorError::NonFinite { .. } => "non_finite",
            EstimatorError::ZeroNormal { .. } => "zero_normal",
            EstimatorError::NonPositiveHalfWidth { .. } => "invalid_half_width",
            EstimatorError::NegativeSigma { .. } => "invalid_sigma",
            EstimatorError::OutOfRange { .. } => "out_of_range",
            EstimatorError::InvalidPrior { .. } => "invalid_prior",
            EstimatorError::InvalidOutlierProbability { .. }
            | EstimatorError::OutlierOverrideCount { .. } => "invalid_outlier_probability",
            EstimatorError::InvalidParticleSettings { .. } => "invalid_particle_settings",
            EstimatorError::HalfWidthTooSmall { .. } => "invalid_half_width",
            EstimatorError::PriorOutOfRange { .. } => "invalid_prior",
            EstimatorError::NotConverged { .. } => "not_converged",
            EstimatorError::Cancelled => "request_timeout",
        }
    }
}
