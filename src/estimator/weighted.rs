//! The weighted CMM posterior (`method: "weighted"`): see issue 4. STUB, to be implemented.

use nalgebra::{Matrix2, Vector2};

use super::{EstimatorError, Vehicle};

/// Gaussian prior N(mean, std_m² I) on the common error, metres east/north.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub mean: Vector2<f64>,
    pub std_m: f64,
}

/// Parameters of the weighted posterior. `Default` gives the documented defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedParams {
    pub prior: Prior,
    /// Request-wide outlier probability ε in [0, 1).
    pub outlier_probability: f64,
    /// Per-vehicle overrides of ε, in vehicle order (`None` = request-wide value). May be empty.
    pub vehicle_outlier_probability: Vec<Option<f64>>,
}

impl Default for WeightedParams {
    fn default() -> Self {
        Self {
            prior: Prior {
                mean: Vector2::zeros(),
                std_m: 10.0,
            },
            outlier_probability: 0.01,
            vehicle_outlier_probability: Vec::new(),
        }
    }
}

/// Posterior summary.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedEstimate {
    /// Posterior mean of the common error, metres east/north.
    pub common_error: Vector2<f64>,
    /// Posterior covariance, m².
    pub covariance: Matrix2<f64>,
    /// Whether the hard feasible set Ω is non-empty.
    pub feasible: bool,
    /// Posterior probability that each vehicle is an outlier, in vehicle order.
    pub outlier_probability: Vec<f64>,
}

/// Posterior mean and covariance of the common error. STUB.
pub fn estimate_weighted(
    _vehicles: &[Vehicle],
    _params: &WeightedParams,
) -> Result<WeightedEstimate, EstimatorError> {
    todo!("issue 4")
}
