//! `POST /cmm/estimate`: the common GNSS error of a group of vehicles (issue 2).
//!
//! The handler reads the raw body, then parses, validates, estimates and serialises on the
//! compute pool (so a 100 000-vehicle request never blocks the async runtime), and reports
//! the split in a `Server-Timing` header (`parse`, `validate`, `estimate`, `serialise`, ms).

use std::time::Instant;

use axum::extract::State;
use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::routing::post;
use axum::Router;
use nalgebra::{Matrix2, Vector2, Vector3};
use serde::{Deserialize, Deserializer, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::json::{parse_json, JsonBytes};
use super::state::{AppState, Limits};
use crate::cancel::CancelToken;
use crate::estimator::particle::{estimate_particle, ParticleParams};
use crate::estimator::weighted::{
    estimate_weighted_with, Prior, WeightedParams, MAX_PRIOR_STD_M, MIN_PRIOR_STD_M,
};
use crate::estimator::{estimate_centroid, EstimatorError, Status, Vehicle, VehicleLimits};
use crate::geodesy::hints::{looks_like_degrees, swap_hint, DEGREE_SPREAD};
use crate::geodesy::{Geodetic, LocalTangentPlane};

/// Default `sigma`, metres: σ² = 0.5 m², the non-common error variance of the paper's
/// accuracy maps (section 4), so σ = √0.5 ≈ 0.7071 m.
pub const DEFAULT_SIGMA_M: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Most particles accepted for `method: "particle"`.
pub const MAX_PARTICLES: usize = 100_000;
/// Most particle-vehicle weight evaluations (particles × vehicles) in one request.
pub const MAX_PARTICLE_EVALUATIONS: usize = 50_000_000;

/// Largest accepted distance of a WGS84 position from the `origin`, metres. The tangent plane
/// is a local approximation; V2V groups span a few kilometres.
pub const MAX_WGS84_DISTANCE_M: f64 = 100_000.0;

/// The routes of this module.
pub fn routes() -> Router<AppState> {
    Router::new().route("/cmm/estimate", post(estimate))
}

/// Estimator selection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimateMethod {
    /// Centroid of the feasible set Ω (paper eq. 7), with its exact linearised covariance.
    Centroid,
    /// Posterior mean under a Gaussian prior with per-vehicle outlier probabilities (issue 4).
    Weighted,
    /// The paper's particle baseline (section 4.2): seeded uniform particles in a box, weighted
    /// by their lane-constraint violations.
    Particle,
}

impl EstimateMethod {
    const ALL: [(&'static str, EstimateMethod); 3] = [
        ("centroid", EstimateMethod::Centroid),
        ("weighted", EstimateMethod::Weighted),
        ("particle", EstimateMethod::Particle),
    ];

    fn parse(name: Option<&str>) -> Result<Self, ApiError> {
        let Some(name) = name else {
            return Ok(EstimateMethod::Centroid);
        };
        Self::ALL
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, m)| *m)
            .ok_or_else(|| {
                ApiError::unprocessable(
                    "unknown_method",
                    format!(
                        "unknown method {name:?}; valid methods: {}",
                        Self::ALL.map(|(n, _)| n).join(", ")
                    ),
                )
            })
    }
}

/// Coordinate frame of positions in the request and of `corrected` in the response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CoordinateFrame {
    /// `[east, north]` in metres in a local east/north frame of the caller's choice.
    Enu,
    /// `[latitude, longitude]` in degrees (WGS84), mapped to the east/north tangent plane at
    /// `origin`.
    Wgs84,
}

impl CoordinateFrame {
    fn parse(name: Option<&str>) -> Result<Self, ApiError> {
        match name {
            None | Some("enu") => Ok(CoordinateFrame::Enu),
            Some("wgs84") => Ok(CoordinateFrame::Wgs84),
            Some(other) => Err(ApiError::unprocessable(
                "unknown_frame",
                format!("unknown frame {other:?}; valid frames: enu, wgs84"),
            )),
        }
    }
}

/// One coordinate of a position, |value| ≤ 10⁷: metres in the local east/north frame
/// (`enu`), or degrees (`wgs84`: latitude, longitude).
pub struct CoordinateM;

impl utoipa::PartialSchema for CoordinateM {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        let limit = VehicleLimits::default().max_abs_coordinate_m;
        utoipa::openapi::ObjectBuilder::new()
            .schema_type(utoipa::openapi::schema::Type::Number)
            .format(Some(utoipa::openapi::SchemaFormat::KnownFormat(
                utoipa::openapi::KnownFormat::Double,
            )))
            .minimum(Some(-limit))
            .maximum(Some(limit))
            .description(Some(
                "Metres in the local east/north frame (`enu`), or degrees (`wgs84`)",
            ))
            .into()
    }
}

impl ToSchema for CoordinateM {}

/// Outcome of the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimateStatus {
    /// An estimate was computed.
    Ok,
    /// Centroid rule: all normals lie in a closed half-circle, Ω has infinite area.
    Unbounded,
    /// Centroid rule: Ω is empty (or only touching constraints, zero area).
    Infeasible,
}

impl From<Status> for EstimateStatus {
    fn from(status: Status) -> Self {
        match status {
            Status::Ok => EstimateStatus::Ok,
            Status::Unbounded => EstimateStatus::Unbounded,
            Status::Infeasible => EstimateStatus::Infeasible,
        }
    }
}

/// Request body of `POST /cmm/estimate`.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
// The README's crossroads: four vehicles whose Ω is a bounded rectangle (status `ok`).
#[schema(example = json!({
    "method": "centroid",
    "vehicles": [
        {"id": "east-1", "fix": [1.9, 0.4], "lane_point": [0.0, 0.0], "normal": [1.0, 0.0],
         "half_width": 1.75, "sigma": 0.3},
        {"id": "west-1", "fix": [-1.2, 30.0], "lane_point": [-3.5, 0.0], "normal": [-1.0, 0.0],
         "half_width": 1.75, "sigma": 0.3},
        {"id": "north-1", "fix": [-40.0, 2.2], "lane_point": [0.0, 0.0], "normal": [0.0, 1.0],
         "half_width": 1.75},
        {"id": "south-1", "fix": [25.0, -4.6], "lane_point": [0.0, -3.5], "normal": [0.0, -1.0],
         "half_width": 1.75, "two_sided": true}
    ]
}))]
pub struct EstimateRequest {
    /// Estimator: `centroid` (default), `weighted` or `particle`. Anything else is
    /// `unknown_method`.
    #[schema(value_type = Option<EstimateMethod>, default = "centroid")]
    pub method: Option<String>,
    /// Frame of `fix` and `lane_point` (and of `corrected` in the response): `enu` (default,
    /// `[east, north]` metres) or `wgs84` (`[latitude, longitude]` degrees; needs `origin`).
    #[schema(value_type = Option<CoordinateFrame>, default = "enu")]
    pub frame: Option<String>,
    /// Origin of the east/north tangent plane. Required when `frame` is `wgs84`, rejected
    /// otherwise.
    pub origin: Option<Origin>,
    /// The reporting vehicles, 1 to the configured maximum (default 100 000).
    #[schema(min_items = 1, max_items = 100000)]
    pub vehicles: Vec<VehicleReport>,
    /// `weighted` only: Gaussian prior on the common error (default mean `[0, 0]`, `std_m` 10).
    pub prior: Option<PriorInput>,
    /// `weighted` only: request-wide outlier probability ε in [0, 1) (default 0.01).
    #[schema(minimum = 0, exclusive_maximum = 1)]
    pub outlier_probability: Option<f64>,
    /// `particle` only: the particle settings (defaults: 1000 particles, box centre `[0, 0]`,
    /// box half-width 10 m, seed 0).
    pub particle: Option<ParticleInput>,
}

/// Settings of `method: "particle"`.
#[derive(Debug, Clone, Copy, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ParticleInput {
    /// Number of particles, 1 to 100 000 (default 1000; particles × vehicles at most 5e7).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(minimum = 1, maximum = 100000)]
    pub particles: Option<usize>,
    /// Centre of the square sampling box of the common error, `[east, north]` metres
    /// (default `[0, 0]`).
    #[serde(default, deserialize_with = "optional_pair")]
    #[schema(min_items = 2, max_items = 2, value_type = Option<[CoordinateM; 2]>, example = json!([0.0, 0.0]))]
    pub center: Option<[f64; 2]>,
    /// Half-width of the sampling box, metres, in (0, 10⁴] (default 10).
    #[schema(exclusive_minimum = 0, maximum = 10000)]
    pub half_width_m: Option<f64>,
    /// Seed of the ChaCha8 generator, 0 to 2⁶⁴ − 1 (default 0): equal requests give equal
    /// answers.
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub seed: Option<u64>,
}

/// Origin of the local tangent plane (WGS84).
#[derive(Debug, Clone, Copy, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Origin {
    /// Latitude, degrees north (WGS84), in [-90, 90].
    #[schema(minimum = -90, maximum = 90)]
    pub lat: f64,
    /// Longitude, degrees east (WGS84), in [-180, 180].
    #[schema(minimum = -180, maximum = 180)]
    pub lon: f64,
    /// Ellipsoidal height above the WGS84 ellipsoid, metres, |height| ≤ 10⁵ (default 0).
    /// Vehicle positions are taken at this height.
    #[schema(minimum = -100000, maximum = 100000)]
    pub height_m: Option<f64>,
}

/// One vehicle's report.
#[derive(Debug, Clone, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct VehicleReport {
    /// Optional identifier, echoed back in `per_vehicle`.
    pub id: Option<String>,
    /// GNSS fix `x_i`: `[east, north]` metres (frame `enu`) or `[latitude, longitude]` degrees
    /// (frame `wgs84`).
    #[serde(deserialize_with = "pair")]
    #[schema(min_items = 2, max_items = 2, value_type = [CoordinateM; 2], example = json!([1.9, 0.4]))]
    pub fix: [f64; 2],
    /// A point `p_i` on the lane centre line, in the same frame as `fix`.
    #[serde(deserialize_with = "pair")]
    #[schema(min_items = 2, max_items = 2, value_type = [CoordinateM; 2], example = json!([0.0, 0.0]))]
    pub lane_point: [f64; 2],
    /// The lane's outward normal `n_i` as `[east, north]` components (always in the local
    /// east/north plane, also for `wgs84`). Any non-zero length; it is normalised.
    #[serde(deserialize_with = "pair")]
    #[schema(min_items = 2, max_items = 2, example = json!([1.0, 0.0]))]
    pub normal: [f64; 2],
    /// Lane half-width `w_i`, metres, in (0, 10⁴]; for method `weighted` at least 10⁻⁶ m
    /// (`invalid_half_width` otherwise).
    #[schema(exclusive_minimum = 0, maximum = 10000)]
    pub half_width: f64,
    /// Standard deviation of the non-common error along the normal, metres, >= 0
    /// (default √0.5 ≈ 0.7071: the paper's σ² = 0.5 m²).
    #[schema(default = json!(DEFAULT_SIGMA_M), minimum = 0, maximum = 10000)]
    pub sigma: Option<f64>,
    /// When true the lane is a strip: both `±(x_i − τ − p_i)·n_i < w_i` (default false: only
    /// the outer boundary, paper eq. 2).
    #[schema(default = false)]
    pub two_sided: Option<bool>,
    /// `weighted` only: this vehicle's outlier probability ε_i in [0, 1), overriding the
    /// request-wide value.
    #[schema(minimum = 0, exclusive_maximum = 1)]
    pub outlier_probability: Option<f64>,
}

/// Gaussian prior N(mean, std_m² I) on the common error (`weighted` only).
#[derive(Debug, Clone, Copy, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PriorInput {
    /// Prior mean `[east, north]`, metres, local east/north frame (default `[0, 0]`).
    #[serde(default, deserialize_with = "optional_pair")]
    #[schema(min_items = 2, max_items = 2, value_type = Option<[CoordinateM; 2]>, example = json!([0.0, 0.0]))]
    pub mean: Option<[f64; 2]>,
    /// Prior standard deviation per axis, metres, in [10⁻³, 10⁴] (default 10): the range the
    /// weighted posterior's numerics support.
    #[schema(minimum = 0.001, maximum = 10000)]
    pub std_m: Option<f64>,
}

/// Response of `POST /cmm/estimate`. Non-finite numbers are never sent: any value that is
/// not finite is `null`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct EstimateResponse {
    /// `ok`, `unbounded` or `infeasible` (the last two only for `centroid`; `weighted` and
    /// `particle` always answer `ok`).
    pub status: EstimateStatus,
    /// The estimator used.
    pub method: EstimateMethod,
    /// Frame of `corrected` (the request's frame).
    pub frame: CoordinateFrame,
    /// Number of vehicles used.
    pub vehicles: usize,
    /// Whether Ω is non-empty (`centroid`: status is not `infeasible`; `weighted`: reported by
    /// the estimator, which still answers when some reports are outliers).
    pub feasible: bool,
    /// Estimated common error `[east, north]`, metres, always in the local east/north frame;
    /// `null` unless `status` is `ok`.
    #[schema(min_items = 2, max_items = 2, example = json!([2.1, 0.55]))]
    pub common_error: Option<[f64; 2]>,
    /// Covariance of `common_error`, `[[ee, en], [ne, nn]]`, m²: `Σ σ_i² J_i J_iᵀ` for
    /// `centroid` (paper eqs. 18–22 with exact geometry), the posterior covariance for
    /// `weighted`; `null` unless `status` is `ok`.
    #[schema(example = json!([[0.045, 0.0], [0.0, 0.25]]))]
    pub covariance: Option<[[f64; 2]; 2]>,
    /// Area of Ω, m² (`centroid` with status `ok`; else `null`).
    pub area_m2: Option<f64>,
    /// Predicted RMS error of the centroid rule, metres: `sqrt(|c(Ω₀)|² + Σ σ_i² |J_i(Ω₀)|²)`
    /// on the noise-free geometry Ω₀ (paper eq. 24, exact). Depends only on normals,
    /// half-widths and sigmas; `null` when Ω₀ is unbounded, and for `weighted`.
    pub predicted_rms_m: Option<f64>,
    /// Each fix minus the common error, in request order and in the request's frame
    /// (`[east, north]` m, or `[latitude, longitude]` deg); `null` unless `status` is `ok`.
    #[schema(example = json!([[-0.2, -0.15], [-3.3, 29.45], [-42.1, 1.65], [22.9, -5.15]]))]
    pub corrected: Option<Vec<Option<[f64; 2]>>>,
    /// `particle` only: Kish effective sample size `(Σw)²/Σw²` of the particle weights.
    pub effective_sample_size: Option<f64>,
    /// Per-vehicle details, in request order.
    pub per_vehicle: Vec<VehicleEstimate>,
    /// Likely mistakes in the request that did not stop the estimate; omitted when there
    /// are none. Codes: `looks_like_wgs84` (positions look like latitude/longitude degrees,
    /// but the frame is `enu`, metres).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub warnings: Vec<Warning>,
}

/// A likely mistake in a request that was answered anyway.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Warning {
    /// Stable machine-readable code.
    pub code: &'static str,
    /// What looks wrong and how to fix it.
    pub message: String,
}

/// The warning for degrees sent in the metric frame (see
/// [`crate::geodesy::hints::looks_like_degrees`]).
fn degrees_warning(vehicles: &[VehicleReport]) -> Option<Warning> {
    let points: Vec<[f64; 2]> = vehicles
        .iter()
        .flat_map(|v| [v.fix, v.lane_point])
        .collect();
    (vehicles.len() >= 2 && looks_like_degrees(&points)).then(|| Warning {
        code: "looks_like_wgs84",
        message: format!(
            "every fix and lane_point looks like [latitude, longitude] in degrees, but the \
             frame is enu (metres, the default when \"frame\" is absent), so the vehicles were \
             taken to lie within {DEGREE_SPREAD} m of each other; for WGS84 positions send \
             \"frame\": \"wgs84\" and an \"origin\""
        ),
    })
}

/// Per-vehicle part of the response.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct VehicleEstimate {
    /// Position in the request, from 0.
    pub index: usize,
    /// The request's `id`, if any.
    pub id: Option<String>,
    /// `centroid`: `J_i = ∂common_error/∂d_i` (metres per metre), where
    /// `d_i = (x_i − p_i)·n_i` is the vehicle's offset along its unit normal; `null` unless
    /// `status` is `ok`, and for `weighted`.
    #[schema(min_items = 2, max_items = 2, example = json!([0.5, 0.0]))]
    pub jacobian: Option<[f64; 2]>,
    /// `centroid`: whether the vehicle's lane boundary is an edge of Ω (J_i ≠ 0); `null`
    /// unless `status` is `ok`, and for `weighted`.
    pub active: Option<bool>,
    /// `weighted`: posterior probability that this report is an outlier; else `null`.
    pub outlier_probability: Option<f64>,
}

/// Wall time of each stage of one request, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimings {
    pub parse_ms: f64,
    pub validate_ms: f64,
    pub estimate_ms: f64,
    pub serialise_ms: f64,
}

impl StageTimings {
    /// The `Server-Timing` header value.
    pub fn header_value(&self) -> String {
        format!(
            "parse;dur={:.3}, validate;dur={:.3}, estimate;dur={:.3}, serialise;dur={:.3}",
            self.parse_ms, self.validate_ms, self.estimate_ms, self.serialise_ms
        )
    }
}

/// Estimate the common GNSS error of a group of vehicles.
///
/// The feasible set Ω = ∩ᵢ {τ : (x_i − τ − p_i)·n_i < w_i} (paper eq. 4) is computed exactly;
/// the estimate is its centroid (eq. 7) with covariance `Σ σ_i² J_i J_iᵀ`. A valid request
/// always gets 200, with `status` telling whether Ω is bounded and non-empty.
#[utoipa::path(
    post,
    path = "/cmm/estimate",
    tag = "cmm",
    request_body = EstimateRequest,
    responses(
        (status = 200, description = "Estimate computed (check `status`)", body = EstimateResponse,
         headers(("server-timing" = String, description = "parse, validate, estimate and serialise time, ms"))),
        (status = 400, description = "`malformed_json` or `body_read_failed`", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 422, description = "Invalid values: `unknown_field`, `missing_field`, `invalid_type`, `non_finite`, `out_of_range`, `no_vehicles`, `too_many_vehicles`, `zero_normal`, `invalid_half_width`, `invalid_sigma`, `unknown_method`, `unknown_frame`, `missing_origin`, `field_not_applicable`, `invalid_latitude`, `invalid_longitude`, `invalid_height`, `too_far_from_origin`, `invalid_prior`, `invalid_outlier_probability`, `invalid_particle_settings`", body = ErrorBody),
        (status = 503, description = "`overloaded` (with Retry-After), `request_timeout` or `shutting_down`", body = ErrorBody),
    )
)]
pub async fn estimate(
    State(state): State<AppState>,
    JsonBytes(body): JsonBytes,
) -> Result<Response, ApiError> {
    let limits = state.limits.clone();
    let (bytes, timings) = state
        .pool
        .run_cancellable(move |cancel| estimate_json_with(&body, &limits, cancel))
        .await??;
    tracing::debug!(
        parse_ms = timings.parse_ms,
        validate_ms = timings.validate_ms,
        estimate_ms = timings.estimate_ms,
        serialise_ms = timings.serialise_ms,
        "estimate stages"
    );
    let mut response = (
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("application/json"),
        )],
        bytes,
    )
        .into_response();
    if let Ok(value) = HeaderValue::from_str(&timings.header_value()) {
        response.headers_mut().insert("server-timing", value);
    }
    Ok(response)
}

/// The whole request on bytes: parse, validate, estimate, serialise. Runs on the pool.
pub fn estimate_json(body: &[u8], limits: &Limits) -> Result<(Vec<u8>, StageTimings), ApiError> {
    estimate_json_with(body, limits, &CancelToken::never())
}

/// [`estimate_json`], checking `cancel` between the stages (each stage is bounded by the
/// body and vehicle limits).
pub fn estimate_json_with(
    body: &[u8],
    limits: &Limits,
    cancel: &CancelToken,
) -> Result<(Vec<u8>, StageTimings), ApiError> {
    let mut timings = StageTimings::default();
    let t0 = Instant::now();
    let request: EstimateRequest = parse_json(body)?;
    cancel.check()?;
    let t1 = Instant::now();
    let validated = ValidatedRequest::new(request, limits)?;
    cancel.check()?;
    let t2 = Instant::now();
    let response = validated.estimate_with(cancel)?;
    cancel.check()?;
    let t3 = Instant::now();
    let bytes = serde_json::to_vec(&response)
        .map_err(|err| ApiError::internal(format!("could not serialise the response: {err}")))?;
    let t4 = Instant::now();
    let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
    timings.parse_ms = ms(t0, t1);
    timings.validate_ms = ms(t1, t2);
    timings.estimate_ms = ms(t2, t3);
    timings.serialise_ms = ms(t3, t4);
    Ok((bytes, timings))
}

/// The request after validation, in the local east/north frame.
pub struct ValidatedRequest {
    method: EstimateMethod,
    frame: ValidatedFrame,
    vehicles: Vec<Vehicle>,
    ids: Vec<Option<String>>,
    weighted: Option<WeightedParams>,
    particle: Option<ParticleParams>,
    warnings: Vec<Warning>,
}

enum ValidatedFrame {
    Enu,
    /// The tangent plane and each fix's up coordinate in it (kept so that the corrected
    /// fixes map back to the input's height: a zero correction round-trips exactly).
    Wgs84 {
        plane: LocalTangentPlane,
        fix_up_m: Vec<f64>,
    },
}

fn not_applicable(field: &str, when: &str) -> ApiError {
    ApiError::unprocessable(
        "field_not_applicable",
        format!("`{field}` applies only {when}; remove it"),
    )
}

fn check_outlier_probability(value: f64, what: &str) -> Result<f64, ApiError> {
    if value.is_finite() && (0.0..1.0).contains(&value) {
        Ok(value)
    } else {
        Err(ApiError::unprocessable(
            "invalid_outlier_probability",
            format!("{what} must be in [0, 1), got {value}"),
        ))
    }
}

fn weighted_params(request: &EstimateRequest) -> Result<WeightedParams, ApiError> {
    let mut params = WeightedParams::default();
    if let Some(prior) = request.prior {
        let mean = prior
            .mean
            .unwrap_or([params.prior.mean.x, params.prior.mean.y]);
        let std_m = prior.std_m.unwrap_or(params.prior.std_m);
        let limit = VehicleLimits::default().max_abs_coordinate_m;
        if !mean.iter().all(|v| v.is_finite() && v.abs() <= limit) {
            return Err(ApiError::unprocessable(
                "invalid_prior",
                format!("prior.mean must be finite with |component| <= {limit:e} m"),
            ));
        }
        if !(std_m.is_finite() && (MIN_PRIOR_STD_M..=MAX_PRIOR_STD_M).contains(&std_m)) {
            return Err(ApiError::unprocessable(
                "invalid_prior",
                format!(
                    "prior.std_m must be finite and in [{MIN_PRIOR_STD_M:e}, {MAX_PRIOR_STD_M:e}] m, got {std_m}"
                ),
            ));
        }
        params.prior = Prior {
            mean: Vector2::new(mean[0], mean[1]),
            std_m,
        };
    }
    if let Some(eps) = request.outlier_probability {
        params.outlier_probability = check_outlier_probability(eps, "outlier_probability")?;
    }
    params.vehicle_outlier_probability = request
        .vehicles
        .iter()
        .enumerate()
        .map(|(i, v)| {
            v.outlier_probability
                .map(|eps| {
                    check_outlier_probability(eps, &format!("vehicles[{i}].outlier_probability"))
                })
                .transpose()
        })
        .collect::<Result<_, _>>()?;
    Ok(params)
}

fn invalid_particle(message: String) -> ApiError {
    ApiError::unprocessable("invalid_particle_settings", message)
}

fn particle_params(
    input: Option<ParticleInput>,
    vehicles: usize,
) -> Result<ParticleParams, ApiError> {
    let mut params = ParticleParams::default();
    let Some(input) = input else {
        return Ok(params);
    };
    if let Some(particles) = input.particles {
        if particles == 0 || particles > MAX_PARTICLES {
            return Err(invalid_particle(format!(
                "particle.particles must be in 1..={MAX_PARTICLES}, got {particles}"
            )));
        }
        params.particles = particles;
    }
    if params.particles.saturating_mul(vehicles) > MAX_PARTICLE_EVALUATIONS {
        return Err(invalid_particle(format!(
            "particles x vehicles = {} exceeds {MAX_PARTICLE_EVALUATIONS}; use fewer particles",
            params.particles.saturating_mul(vehicles)
        )));
    }
    let limits = VehicleLimits::default();
    if let Some(center) = input.center {
        if !center
            .iter()
            .all(|c| c.is_finite() && c.abs() <= limits.max_abs_coordinate_m)
        {
            return Err(invalid_particle(format!(
                "particle.center must be finite with |component| <= {:e} m",
                limits.max_abs_coordinate_m
            )));
        }
        params.center = Vector2::new(center[0], center[1]);
    }
    if let Some(h) = input.half_width_m {
        if !(h.is_finite() && h > 0.0 && h <= limits.max_length_m) {
            return Err(invalid_particle(format!(
                "particle.half_width_m must be finite, > 0 and <= {:e} m, got {h}",
                limits.max_length_m
            )));
        }
        params.half_width_m = h;
    }
    if let Some(seed) = input.seed {
        params.seed = seed;
    }
    Ok(params)
}

impl ValidatedRequest {
    /// Validates every field; the first problem found is returned.
    pub fn new(request: EstimateRequest, limits: &Limits) -> Result<Self, ApiError> {
        let method = EstimateMethod::parse(request.method.as_deref())?;
        let frame = CoordinateFrame::parse(request.frame.as_deref())?;
        let count = request.vehicles.len();
        if count == 0 {
            return Err(EstimatorError::NoVehicles.into());
        }
        if count > limits.max_vehicles {
            return Err(EstimatorError::TooManyVehicles {
                count,
                limit: limits.max_vehicles,
            }
            .into());
        }
        if method != EstimateMethod::Particle && request.particle.is_some() {
            return Err(not_applicable("particle", "to method \"particle\""));
        }
        let particle = match method {
            EstimateMethod::Particle => Some(particle_params(request.particle, count)?),
            _ => None,
        };
        let weighted = match method {
            EstimateMethod::Weighted => Some(weighted_params(&request)?),
            EstimateMethod::Centroid | EstimateMethod::Particle => {
                if request.prior.is_some() {
                    return Err(not_applicable("prior", "to method \"weighted\""));
                }
                if request.outlier_probability.is_some() {
                    return Err(not_applicable(
                        "outlier_probability",
                        "to method \"weighted\"",
                    ));
                }
                if let Some(i) = request
                    .vehicles
                    .iter()
                    .position(|v| v.outlier_probability.is_some())
                {
                    return Err(not_applicable(
                        &format!("vehicles[{i}].outlier_probability"),
                        "to method \"weighted\"",
                    ));
                }
                None
            }
        };
        let plane = match (frame, request.origin) {
            (CoordinateFrame::Enu, None) => None,
            (CoordinateFrame::Enu, Some(_)) => {
                return Err(not_applicable("origin", "with \"frame\": \"wgs84\""))
            }
            (CoordinateFrame::Wgs84, None) => {
                return Err(ApiError::unprocessable(
                    "missing_origin",
                    "\"frame\": \"wgs84\" needs \"origin\": {\"lat\": .., \"lon\": ..}",
                ))
            }
            (CoordinateFrame::Wgs84, Some(origin)) => Some(LocalTangentPlane::new(
                Geodetic::new(
                    origin.lat,
                    origin.lon,
                    origin.height_m.unwrap_or(0.0),
                    "origin",
                )
                .map_err(ApiError::from)?,
            )),
        };
        let warnings: Vec<Warning> = match frame {
            CoordinateFrame::Enu => degrees_warning(&request.vehicles).into_iter().collect(),
            CoordinateFrame::Wgs84 => Vec::new(),
        };
        let vehicle_limits = VehicleLimits::default();
        let mut vehicles = Vec::with_capacity(count);
        let mut ids = Vec::with_capacity(count);
        let mut fix_up_m = Vec::new();
        for (index, report) in request.vehicles.into_iter().enumerate() {
            let (fix, lane_point) = match &plane {
                None => (report.fix, report.lane_point),
                Some(plane) => {
                    let fix = to_plane(plane, report.fix, &format!("vehicles[{index}].fix"))?;
                    let lane = to_plane(
                        plane,
                        report.lane_point,
                        &format!("vehicles[{index}].lane_point"),
                    )?;
                    fix_up_m.push(fix.z);
                    ([fix.x, fix.y], [lane.x, lane.y])
                }
            };
            vehicles.push(Vehicle::new(
                index,
                fix,
                lane_point,
                report.normal,
                report.half_width,
                report.sigma.unwrap_or(DEFAULT_SIGMA_M),
                report.two_sided.unwrap_or(false),
                &vehicle_limits,
            )?);
            ids.push(report.id);
        }
        let frame = match plane {
            None => ValidatedFrame::Enu,
            Some(plane) => ValidatedFrame::Wgs84 { plane, fix_up_m },
        };
        Ok(Self {
            method,
            frame,
            vehicles,
            ids,
            weighted,
            particle,
            warnings,
        })
    }

    /// Runs the selected estimator and builds the response.
    pub fn estimate(self) -> Result<EstimateResponse, ApiError> {
        self.estimate_with(&CancelToken::never())
    }

    /// [`ValidatedRequest::estimate`] with the request's cancellation token, for the
    /// estimators whose cost is not bounded by the input size alone (the weighted
    /// posterior's adaptive cells).
    pub fn estimate_with(self, cancel: &CancelToken) -> Result<EstimateResponse, ApiError> {
        match self.method {
            EstimateMethod::Centroid => Ok(self.centroid()),
            EstimateMethod::Weighted => self.weighted(cancel),
            EstimateMethod::Particle => self.particle(),
        }
    }

    fn centroid(self) -> EstimateResponse {
        let estimate = estimate_centroid(&self.vehicles);
        let corrected = estimate.common_error.map(|tau| self.corrected(tau));
        let ok = estimate.status == Status::Ok;
        let per_vehicle = self
            .ids
            .into_iter()
            .enumerate()
            .map(|(index, id)| {
                let jacobian = if ok {
                    estimate.jacobians.get(index)
                } else {
                    None
                };
                VehicleEstimate {
                    index,
                    id,
                    jacobian: jacobian.and_then(|j| finite_pair(*j)),
                    active: jacobian.map(|j| j.x != 0.0 || j.y != 0.0),
                    outlier_probability: None,
                }
            })
            .collect();
        EstimateResponse {
            status: estimate.status.into(),
            method: EstimateMethod::Centroid,
            frame: self.frame.name(),
            vehicles: self.vehicles.len(),
            feasible: estimate.status != Status::Infeasible,
            common_error: estimate.common_error.and_then(finite_pair),
            covariance: estimate.covariance.and_then(finite_matrix),
            area_m2: estimate.area_m2.and_then(finite),
            predicted_rms_m: estimate.predicted_rms_m.and_then(finite),
            corrected,
            effective_sample_size: None,
            per_vehicle,
            warnings: self.warnings,
        }
    }

    fn weighted(self, cancel: &CancelToken) -> Result<EstimateResponse, ApiError> {
        let params = self.weighted.clone().unwrap_or_default();
        let estimate = estimate_weighted_with(&self.vehicles, &params, cancel)?;
        Ok(self.point_estimate(
            EstimateMethod::Weighted,
            estimate.common_error,
            estimate.covariance,
            estimate.feasible,
            Some(&estimate.outlier_probability),
            None,
        ))
    }

    fn particle(self) -> Result<EstimateResponse, ApiError> {
        let params = self.particle.unwrap_or_default();
        let estimate = estimate_particle(&self.vehicles, &params)?;
        let feasible = estimate_centroid(&self.vehicles).status != Status::Infeasible;
        Ok(self.point_estimate(
            EstimateMethod::Particle,
            estimate.common_error,
            estimate.covariance,
            feasible,
            None,
            Some(estimate.effective_sample_size),
        ))
    }

    /// The response of an estimator that always gives a point estimate and a covariance
    /// (`weighted`, `particle`).
    fn point_estimate(
        self,
        method: EstimateMethod,
        common_error: Vector2<f64>,
        covariance: Matrix2<f64>,
        feasible: bool,
        outlier_probability: Option<&[f64]>,
        effective_sample_size: Option<f64>,
    ) -> EstimateResponse {
        let corrected = Some(self.corrected(common_error));
        let vehicles = self.vehicles.len();
        let frame = self.frame.name();
        let per_vehicle = self
            .ids
            .into_iter()
            .enumerate()
            .map(|(index, id)| VehicleEstimate {
                index,
                id,
                jacobian: None,
                active: None,
                outlier_probability: outlier_probability
                    .and_then(|p| p.get(index))
                    .copied()
                    .and_then(finite),
            })
            .collect();
        EstimateResponse {
            status: EstimateStatus::Ok,
            method,
            frame,
            vehicles,
            feasible,
            common_error: finite_pair(common_error),
            covariance: finite_matrix(covariance),
            area_m2: None,
            predicted_rms_m: None,
            corrected,
            effective_sample_size: effective_sample_size.and_then(finite),
            per_vehicle,
            warnings: self.warnings,
        }
    }

    /// `x_i − τ` for every vehicle, in the request's frame.
    fn corrected(&self, tau: Vector2<f64>) -> Vec<Option<[f64; 2]>> {
        match &self.frame {
            ValidatedFrame::Enu => self
                .vehicles
                .iter()
                .map(|v| finite_pair(v.fix - tau))
                .collect(),
            ValidatedFrame::Wgs84 { plane, fix_up_m } => self
                .vehicles
                .iter()
                .zip(fix_up_m)
                .map(|(v, up)| {
                    let enu = Vector3::new(v.fix.x - tau.x, v.fix.y - tau.y, *up);
                    let geo = plane.to_geodetic(&enu);
                    finite_pair(Vector2::new(geo.lat_deg, geo.lon_deg))
                })
                .collect(),
        }
    }
}

impl ValidatedFrame {
    fn name(&self) -> CoordinateFrame {
        match self {
            ValidatedFrame::Enu => CoordinateFrame::Enu,
            ValidatedFrame::Wgs84 { .. } => CoordinateFrame::Wgs84,
        }
    }
}

/// `[lat, lon]` at the origin's height → ENU metres, checked against
/// [`MAX_WGS84_DISTANCE_M`].
fn to_plane(
    plane: &LocalTangentPlane,
    lat_lon: [f64; 2],
    what: &str,
) -> Result<Vector3<f64>, ApiError> {
    let origin = plane.origin();
    let hint = || match swap_hint(&origin, lat_lon, MAX_WGS84_DISTANCE_M) {
        Some(distance_m) => format!(
            "; read as [longitude, latitude] it would be {distance_m:.0} m from origin, so \
             latitude and longitude look exchanged in it or in the origin: positions are \
             [latitude, longitude], the origin is {{\"lat\", \"lon\"}}"
        ),
        None => String::new(),
    };
    let position = Geodetic::new(lat_lon[0], lat_lon[1], origin.height_m, what).map_err(|e| {
        let api = ApiError::from(e);
        ApiError::unprocessable(api.code, format!("{}{}", api.message, hint()))
    })?;
    let enu = plane.to_enu(&position);
    let distance = enu.norm();
    if distance.is_nan() || distance > MAX_WGS84_DISTANCE_M {
        let advice = match hint() {
            h if h.is_empty() => "; give an origin near the vehicles".to_string(),
            h => h,
        };
        return Err(ApiError::unprocessable(
            "too_far_from_origin",
            format!(
                "{what} is {distance:.0} m from origin, more than {MAX_WGS84_DISTANCE_M} m{advice}"
            ),
        ));
    }
    Ok(enu)
}

fn finite(value: f64) -> Option<f64> {
    value.is_finite().then_some(value)
}

fn finite_pair(v: Vector2<f64>) -> Option<[f64; 2]> {
    (v.x.is_finite() && v.y.is_finite()).then_some([v.x, v.y])
}

fn finite_matrix(m: Matrix2<f64>) -> Option<[[f64; 2]; 2]> {
    m.iter()
        .all(|v| v.is_finite())
        .then(|| [[m[(0, 0)], m[(0, 1)]], [m[(1, 0)], m[(1, 1)]]])
}

/// Deserialises exactly two numbers, with a clear error for any other length (serde's own
/// `[f64; 2]` reports a longer array as a JSON syntax error).
fn pair<'de, D: Deserializer<'de>>(deserializer: D) -> Result<[f64; 2], D::Error> {
    struct PairVisitor;
    impl<'de> serde::de::Visitor<'de> for PairVisitor {
        type Value = [f64; 2];
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an array of exactly two numbers")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<[f64; 2], A::Error> {
            let mut values = [0.0; 2];
            for (i, slot) in values.iter_mut().enumerate() {
                *slot = seq
                    .next_element()?
                    .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
            }
            let mut extra = 0;
            while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                extra += 1;
            }
            if extra > 0 {
                return Err(serde::de::Error::invalid_length(2 + extra, &self));
            }
            Ok(values)
        }
    }
    deserializer.deserialize_seq(PairVisitor)
}

fn optional_pair<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<[f64; 2]>, D::Error> {
    #[derive(Deserialize)]
    struct Wrapper(#[serde(deserialize_with = "pair")] [f64; 2]);
    Option::<Wrapper>::deserialize(deserializer).map(|w| w.map(|Wrapper(p)| p))
}
