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
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Deserializer, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::json::{parse_json, JsonBytes};
use super::state::{AppState, Limits};
use crate::cancel::CancelToken;
use crate::estimator::estimate_centroid;
use crate::estimator::input::{
    EstimateInput, Frame, InputWarning, Method, RawEstimate, RawOrigin, RawParticle, RawPrior,
    RawVehicle,
};
pub use crate::estimator::input::{
    DEFAULT_SIGMA_M, MAX_PARTICLES, MAX_PARTICLE_EVALUATIONS, MAX_WGS84_DISTANCE_M,
};
use crate::estimator::particle::estimate_particle;
use crate::estimator::weighted::estimate_weighted_with;
use crate::estimator::{Status, VehicleLimits};

/// The routes of this module.
pub fn routes() -> Router<AppState> {
    Router::new().route("/cmm/estimate", post(estimate))
}

mod respond;
mod wire;

pub use respond::ValidatedRequest;
pub use wire::*;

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
