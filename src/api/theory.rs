//! `POST /theory/expected-error`: the expected CMM error for a road-angle model, N vehicles,
//! noise σ and half-width w (a design tool: "how many vehicles at this road diversity?").
//! Thin handler: parse, validate, run [`crate::theory::expected_error`] on the compute pool.

use axum::extract::State;
use axum::routing::post;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::json::ApiJson;
use super::state::AppState;
use crate::theory::simulate::expected_error_full;
use crate::theory::simulate::SimulationLimits;
use crate::theory::{ExpectedError, ExpectedErrorRequest, RoadModel, Summary};

/// Default `samples` when the request omits it.
pub const DEFAULT_SAMPLES: usize = 4000;
/// Default lane half-width w, metres, when the request omits it.
pub const DEFAULT_HALF_WIDTH_M: f64 = 2.0;
/// Threads one request may use inside its pool job.
pub const MAX_THREADS_PER_REQUEST: usize = 4;

/// Road-angle model. Angles are degrees clockwise from north of the lanes' outward normals.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum RoadsInput {
    /// N split equally over the normals east, north, west, south (paper §3.1).
    Orthogonal,
    /// N iid uniform normal angles (paper §3.2).
    Uniform,
    /// N iid von Mises normal angles; `kappa = 0` is uniform.
    VonMises {
        /// Mean normal direction, degrees clockwise from north.
        mean_deg: f64,
        /// Concentration, dimensionless, in [0, 100].
        #[schema(minimum = 0, maximum = 100)]
        kappa: f64,
    },
    /// Fixed normals (degrees clockwise from north); only the noise is random.
    Angles {
        /// Normal directions, degrees clockwise from north, 1 to 10 000 of them.
        #[schema(min_items = 1, max_items = 10000)]
        normals_deg: Vec<f64>,
    },
}

/// Request body of `POST /theory/expected-error`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExpectedErrorInput {
    pub roads: RoadsInput,
    /// Vehicles per draw, 1..=10 000 (≥ 4 for orthogonal). Optional for `angles` (then the
    /// number of angles; if given it must match).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(minimum = 1, maximum = 10000)]
    pub n: Option<i64>,
    /// Standard deviation of each vehicle's composite non-common error projected on its normal,
    /// metres, in [0, 10⁴].
    #[schema(minimum = 0, maximum = 10000)]
    pub sigma: f64,
    /// Lane half-width w, metres, in (0, 10⁴] (default 2).
    #[schema(exclusive_minimum = 0, maximum = 10000)]
    pub half_width: Option<f64>,
    /// Monte Carlo draws, 1..=100 000 and `samples × n ≤ 2·10⁷` (default 4000).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(minimum = 1, maximum = 100000)]
    pub samples: Option<i64>,
    /// Seed, 0 to 2⁶⁴ − 1; the same seed gives the same answer whatever the thread count
    /// (default 0).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub seed: Option<u64>,
    /// Also run the weighted posterior (`POST /cmm/estimate` defaults) on every draw and
    /// report `weighted_m2` (default false; then `samples × n` ≤ 2 000: one weighted draw can
    /// take seconds at large N, `too_many_samples` above).
    pub weighted: Option<bool>,
}

/// Distribution of one per-draw mean square error, m², over the draws where it is defined.
/// `mean` is the plain uncapped mean; for random road angles it is heavy-tailed (see
/// `median`, `p95`).
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct SummaryOutput {
    pub mean: Option<f64>,
    pub stderr: Option<f64>,
    pub median: Option<f64>,
    pub p95: Option<f64>,
    /// Draws where the quantity is defined.
    pub count: usize,
}

impl From<Summary> for SummaryOutput {
    fn from(s: Summary) -> Self {
        Self {
            mean: s.mean,
            stderr: s.stderr,
            median: s.median,
            p95: s.p95,
            count: s.count,
        }
    }
}

/// Response of `POST /theory/expected-error`. All values are mean square errors in m².
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ExpectedErrorOutput {
    /// The paper's formula: eq. 17 (orthogonal), eqs. 25+26 (uniform), theorem eq. 34–35 +
    /// eq. 26 (von Mises); null for explicit angles or where undefined.
    pub paper_asymptotic_m2: Option<f64>,
    /// Corrected leading order `(3σ²/(2π²N)) ∫ dθ/p` of the linearised error (random angles).
    pub corrected_asymptotic_m2: Option<f64>,
    /// Orthogonal only: exact E[e²] of eq. 12 by quadrature, no sampling.
    pub quadrature_m2: Option<f64>,
    /// Paper eq. 24 with exact geometry, per draw (draws with bounded Ω₀).
    pub linearized_m2: SummaryOutput,
    /// The bias part |e₀|² of `linearized_m2`.
    pub linearized_bias_m2: SummaryOutput,
    /// Exact nonlinear centroid rule under drawn Gaussian noise (observable draws).
    pub exact_m2: SummaryOutput,
    /// The weighted posterior mean's squared error on the same draws, m² (only with
    /// `weighted: true`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weighted_m2: Option<SummaryOutput>,
    /// Fraction of draws where Ω is unbounded or empty.
    pub unobservable_fraction: f64,
    /// Fraction of draws where the noise-free Ω₀ is unbounded.
    pub linearized_unbounded_fraction: f64,
    pub samples: usize,
}

impl From<ExpectedError> for ExpectedErrorOutput {
    fn from(e: ExpectedError) -> Self {
        Self {
            paper_asymptotic_m2: e.paper_asymptotic_m2,
            corrected_asymptotic_m2: e.corrected_asymptotic_m2,
            quadrature_m2: e.quadrature_m2,
            linearized_m2: e.linearized_m2.into(),
            linearized_bias_m2: e.linearized_bias_m2.into(),
            exact_m2: e.exact_m2.into(),
            weighted_m2: e.weighted_m2.map(Into::into),
            unobservable_fraction: e.unobservable_fraction,
            linearized_unbounded_fraction: e.linearized_unbounded_fraction,
            samples: e.samples,
        }
    }
}

fn to_request(input: ExpectedErrorInput) -> Result<ExpectedErrorRequest, ApiError> {
    let roads = match input.roads {
        RoadsInput::Orthogonal => RoadModel::Orthogonal,
        RoadsInput::Uniform => RoadModel::Uniform,
        RoadsInput::VonMises { mean_deg, kappa } => RoadModel::VonMises {
            mean_rad: mean_deg.to_radians(),
            kappa,
        },
        RoadsInput::Angles { normals_deg } => RoadModel::Angles {
            normals_rad: normals_deg.iter().map(|a| a.to_radians()).collect(),
        },
    };
    let n = match (input.n, &roads) {
        (Some(n), _) => usize::try_from(n).map_err(|_| {
            ApiError::unprocessable("invalid_n", format!("n must be positive, got {n}"))
        })?,
        (None, RoadModel::Angles { normals_rad }) => normals_rad.len(),
        (None, _) => return Err(ApiError::unprocessable("invalid_n", "n is required")),
    };
    let samples = match input.samples {
        Some(s) => usize::try_from(s).map_err(|_| {
            ApiError::unprocessable(
                "too_many_samples",
                format!("samples must be positive, got {s}"),
            )
        })?,
        None => DEFAULT_SAMPLES,
    };
    Ok(ExpectedErrorRequest {
        roads,
        n,
        sigma: input.sigma,
        half_width: input.half_width.unwrap_or(DEFAULT_HALF_WIDTH_M),
        samples,
        seed: input.seed.unwrap_or(0),
    })
}

/// Expected CMM error for a road model: paper formula, linearised eq. 24 and exact estimator.
#[utoipa::path(
    post,
    path = "/theory/expected-error",
    tag = "theory",
    request_body = ExpectedErrorInput,
    responses(
        (status = 200, description = "Expected error summaries", body = ExpectedErrorOutput),
        (status = 400, description = "Malformed JSON (`malformed_json`)", body = ErrorBody),
        (status = 415, description = "Not JSON (`unsupported_media_type`)", body = ErrorBody),
        (status = 422, description = "Invalid values (`invalid_n`, `too_many_samples`, `invalid_sigma`, `invalid_half_width`, `invalid_roads`) or schema errors (`unknown_field`, `missing_field`, `invalid_type`, `invalid_request`)", body = ErrorBody),
        (status = 503, description = "`overloaded` (compute pool saturated, with Retry-After), `request_timeout` (work cancelled) or `shutting_down`", body = ErrorBody),
    )
)]
pub async fn expected_error_handler(
    State(state): State<AppState>,
    ApiJson(input): ApiJson<ExpectedErrorInput>,
) -> Result<Json<ExpectedErrorOutput>, ApiError> {
    let weighted = input.weighted.unwrap_or(false);
    let request = to_request(input)?;
    let limits = SimulationLimits::default();
    request.validate(&limits)?;
    let threads = state.job_threads.min(MAX_THREADS_PER_REQUEST);
    let result = state
        .pool
        .run_cancellable(move |cancel| {
            expected_error_full(&request, weighted, &limits, threads, cancel)
        })
        .await??;
    Ok(Json(result.into()))
}

/// Routes of the theory API.
pub fn routes() -> Router<AppState> {
    Router::new().route("/theory/expected-error", post(expected_error_handler))
}

/// OpenAPI fragment of the theory API (merged by the service).
#[derive(utoipa::OpenApi)]
#[openapi(
    paths(expected_error_handler),
    components(schemas(RoadsInput, ExpectedErrorInput, ExpectedErrorOutput, SummaryOutput))
)]
pub struct TheoryApi;
