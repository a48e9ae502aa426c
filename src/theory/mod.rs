//! The paper's closed forms (sections 3–5, eqs. 12–38) next to exact counterparts (issue 3).
//!
//! - [`paper`]: the formulas as printed, by equation number.
//! - [`exact`]: sampling-free exact values (Gaussian order statistics by quadrature for
//!   orthogonal roads, exact spacing laws, von Mises functionals, corrected asymptotics).
//! - [`roads`]: road-angle models (orthogonal, uniform, von Mises, explicit angles).
//! - [`simulate`]: seeded simulation through the real estimator (linearised eq. 24 with exact
//!   geometry, and the full nonlinear centroid rule under Gaussian noise), with heavy-tail
//!   summaries.
//! - [`mc_integration`]: the paper's own numerical method (section 4) as a baseline.
//!
//! Findings (details, numbers and reproducing commands in the README section of issue 3):
//! eq. 17 is within 4 % of the exact E[e²] for N ≥ 40 but converges only like 1/log N;
//! the spacing law eq. 29 and the exponential law eq. 32–33 are the wrong laws (4× low second
//! moments); eq. 30 drops cross terms that cancel the diagonal, so the true E[e₀²] is
//! O(w²/N⁵), not 2w²/(9N); eq. 26 is 4× low (true leading order 6σ²/N); eq. 34 drops a factor
//! 1/π and eq. 37's coefficient should be 192π⁵, not 32π⁵. The uniform density is still the
//! optimum, globally, through `∫ dθ/p` rather than `∫ dθ/p²`.
//!
//! Frames and units: metres, local east/north; a road normal's angle is in degrees clockwise
//! from north at the API and radians internally (normal = (sin a, cos a)).

pub mod exact;
pub mod mc_integration;
pub mod paper;
pub mod roads;
pub mod simulate;

pub use roads::RoadModel;
pub use simulate::{
    expected_error, expected_error_with, ExpectedError, ExpectedErrorRequest, SimulationLimits,
    Summary,
};

/// Errors of the theory layer. Each variant has a stable [`TheoryError::code`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TheoryError {
    #[error("n must be between {min} and {max}, got {value}")]
    InvalidN {
        value: usize,
        min: usize,
        max: usize,
    },
    #[error("samples must be between 1 and {max}, got {value}")]
    TooManySamples { value: usize, max: usize },
    #[error("sigma must be a finite number in [0, {max}] m, got {value}")]
    InvalidSigma { value: f64, max: f64 },
    #[error("half_width must be a finite number in (0, {max}] m, got {value}")]
    InvalidHalfWidth { value: f64, max: f64 },
    #[error("invalid roads: {0}")]
    InvalidRoads(String),
    #[error("{0}")]
    Invalid(String),
    /// The computation's token was cancelled (time limit, client gone or shutdown).
    #[error("the computation was cancelled before it finished")]
    Cancelled,
}

impl From<crate::cancel::Cancelled> for TheoryError {
    fn from(_: crate::cancel::Cancelled) -> Self {
        TheoryError::Cancelled
    }
}

impl TheoryError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            TheoryError::InvalidN { .. } => "invalid_n",
            TheoryError::TooManySamples { .. } => "too_many_samples",
            TheoryError::InvalidSigma { .. } => "invalid_sigma",
            TheoryError::InvalidHalfWidth { .. } => "invalid_half_width",
            TheoryError::InvalidRoads(_) => "invalid_roads",
            TheoryError::Invalid(_) => "invalid_request",
            TheoryError::Cancelled => "request_timeout",
        }
    }
}

/// Per-sample seed derived from `(seed, index, stream)` by SplitMix64 mixing, so that every
/// draw is reproducible on its own, whatever the thread count or evaluation order.
pub fn sample_seed(seed: u64, index: u64, stream: u64) -> u64 {
    use crate::seed::splitmix64 as mix;
    mix(mix(mix(seed) ^ index) ^ stream.wrapping_mul(0xD6E8_FEB8_6659_FD93))
}
