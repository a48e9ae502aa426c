//! `/accuracy`: predicted CMM accuracy by place and time from the loaded traffic distribution.
//!
//! Handlers only translate: [`params`] turns query strings and batch bodies into domain
//! queries, [`crate::traffic::AccuracyService`] validates and answers them on the compute
//! pool, and [`schema`] turns domain results into the JSON (and OpenAPI schemas) of the
//! responses. Every answer names the distribution that produced it.

pub mod encoded;
pub mod params;
pub mod schema;

use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

use self::params::{
    batch_query, map_query, parse_num, query_from_params, AccuracyParams, MapParams,
    PredictionParams,
};
use self::schema::{
    AccuracyResult, BatchItem, BatchQuery, BatchRequest, BatchResponse, CacheStats, Estimator,
    MapFormat, PredictParams, TimeBinInfo, Unobservable,
};
use super::error::{ApiError, ErrorBody, ErrorDetail};
use super::json::{encode, parse_json, JsonBytes};
use super::query::ApiQuery;
use super::state::AppState;
use crate::render::png::{check_px_per_cell, map_png, MapPngOptions};
use crate::render::{geojson, ColourScale};
use crate::traffic::AccuracyService;

/// The `/accuracy` routes.
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/accuracy", get(get_accuracy).post(post_accuracy))
        .route("/accuracy/map", get(get_map))
        .route("/accuracy/cache", get(get_cache))
}

/// OpenAPI description of the `/accuracy` routes.
#[derive(utoipa::OpenApi)]
#[openapi(
    paths(get_accuracy, post_accuracy, get_map, get_cache),
    components(schemas(
        AccuracyResult,
        BatchRequest,
        BatchQuery,
        BatchResponse,
        BatchItem,
        CacheStats,
        PredictParams,
        Estimator,
        Unobservable,
        MapFormat,
        TimeBinInfo
    ))
)]
pub struct AccuracyApi;

fn service(state: &AppState) -> Result<Arc<AccuracyService>, ApiError> {
    state.traffic.clone().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "not_ready",
            "no traffic distribution is loaded yet",
        )
    })
}

/// Predicted CMM accuracy at one place and time.
#[utoipa::path(
    get,
    path = "/accuracy",
    params(AccuracyParams, PredictionParams),
    responses(
        (status = 200, description = "Prediction", body = AccuracyResult),
        (status = 400, description = "`invalid_latitude`, `invalid_longitude`, `invalid_time`, `invalid_parameter`, `unknown_parameter`, `duplicate_parameter`", body = ErrorBody),
        (status = 422, description = "`outside_coverage`, `n_too_large`, `k_too_large`, `too_expensive`", body = ErrorBody),
        (status = 503, description = "`not_ready`, `overloaded`, `request_timeout` or `shutting_down`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn get_accuracy(
    State(state): State<AppState>,
    ApiQuery((params, prediction)): ApiQuery<(AccuracyParams, PredictionParams)>,
) -> Result<Response, ApiError> {
    let service = service(&state)?;
    let query = query_from_params(&params, &prediction)?;
    // Cache hits are answered here, without a hop to the blocking pool.
    let answer = match service.cached(&query)? {
        Some(hit) => hit,
        None => {
            service.admit(&query)?;
            state
                .pool
                .run_cancellable(move |cancel| service.predict(&query, cancel))
                .await??
        }
    };
    let json = state.accuracy_json.json(&answer)?;
    Ok(([(header::CONTENT_TYPE, "application/json")], json).into_response())
}

/// `200 application/json` with `value`; a serialisation failure is a 500 (see [`encode`]).
fn json_response<T: serde::Serialize>(value: &T) -> Result<Response, ApiError> {
    Ok(([(header::CONTENT_TYPE, "application/json")], encode(value)?).into_response())
}

/// A batch of up to 10 000 queries; each answer is a result or that query's own error.
#[utoipa::path(
    post,
    path = "/accuracy",
    request_body = BatchRequest,
    responses(
        (status = 200, description = "Results in query order", body = BatchResponse),
        (status = 400, description = "`malformed_json`", body = ErrorBody),
        (status = 413, description = "`payload_too_large`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 422, description = "`batch_too_large`, `too_expensive`, or a schema error (`unknown_field`, `missing_field`, `invalid_type`, `non_finite`)", body = ErrorBody),
        (status = 503, description = "`not_ready`, `overloaded`, `request_timeout` or `shutting_down`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn post_accuracy(
    State(state): State<AppState>,
    JsonBytes(body): JsonBytes,
) -> Result<Response, ApiError> {
    let service = service(&state)?;
    let results = state
        .pool
        .run_cancellable(move |cancel| -> Result<Vec<BatchItem>, ApiError> {
            // Parsed on the pool: a 10 000-query body is a few megabytes.
            let request: BatchRequest = parse_json(&body)?;
            let queries = request.queries.iter().map(batch_query).collect();
            let answers = service.predict_batch(queries, cancel)?;
            Ok(answers
                .into_iter()
                .map(|answer| match answer {
                    Ok(r) => BatchItem::Ok(Box::new(AccuracyResult::from(&*r))),
                    Err(e) => {
                        let api = ApiError::from(e);
                        BatchItem::Err {
                            error: ErrorDetail {
                                code: api.code.to_string(),
                                message: api.message,
                            },
                        }
                    }
                })
                .collect())
        })
        .await??;
    json_response(&BatchResponse { results })
}

/// The RMS field over a box (paper Fig. 9): colour scale, black where unobservable.
#[utoipa::path(
    get,
    path = "/accuracy/map",
    params(MapParams, PredictionParams),
    responses(
        (status = 200, description = "PNG image (`image/png`: a title with the distribution, local time and estimator, the map north up with its edge coordinates, a scale bar and a colour legend in metres) or GeoJSON FeatureCollection (`application/geo+json`)",
         content(("image/png"), ("application/geo+json"))),
        (status = 400, description = "`invalid_time`, `invalid_bbox`, `invalid_latitude`, `invalid_longitude`, `invalid_format`, `invalid_parameter`, `unknown_parameter`, `duplicate_parameter`", body = ErrorBody),
        (status = 422, description = "`bbox_too_large`, `outside_coverage`, `k_too_large`, `too_expensive`", body = ErrorBody),
        (status = 503, description = "`not_ready`, `overloaded`, `request_timeout` or `shutting_down`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn get_map(
    State(state): State<AppState>,
    ApiQuery((p, prediction)): ApiQuery<(MapParams, PredictionParams)>,
) -> Result<Response, ApiError> {
    let service = service(&state)?;
    let (query, format) = map_query(&p, &prediction)?;
    let scale_m: Option<f64> = parse_num("scale_m", &p.scale_m)?;
    if let Some(scale_m) = scale_m {
        ColourScale::check_top(scale_m)?;
    }
    let px_per_cell: Option<u32> = parse_num("px_per_cell", &p.px_per_cell)?;
    if let Some(px) = px_per_cell {
        check_px_per_cell(px, 1, 1)?;
    }
    let (bytes, distribution) = state
        .pool
        .run_cancellable(move |cancel| -> Result<(Vec<u8>, String), ApiError> {
            let map = service.map(&query, cancel)?;
            let scale = match scale_m {
                Some(scale_m) => ColourScale::fixed(scale_m, &map)?,
                None => ColourScale::auto(&map),
            };
            let bytes = match format {
                MapFormat::Png => map_png(
                    &map,
                    &MapPngOptions {
                        px_per_cell,
                        scale,
                        estimator: Some(map.params.estimator.name().to_string()),
                    },
                )?,
                MapFormat::Geojson => encode(&geojson::feature_collection(&map, &scale))?,
            };
            Ok((bytes, map.distribution))
        })
        .await??;
    let content_type = match format {
        MapFormat::Png => "image/png",
        MapFormat::Geojson => "application/geo+json",
    };
    let name = HeaderValue::from_str(&distribution).unwrap_or(HeaderValue::from_static("unnamed"));
    Ok((
        [
            (header::HeaderName::from_static("x-distribution"), name),
            (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
        ],
        bytes,
    )
        .into_response())
}

/// Result-cache counters.
#[utoipa::path(
    get,
    path = "/accuracy/cache",
    responses(
        (status = 200, description = "Cache counters", body = CacheStats),
        (status = 503, description = "`not_ready`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn get_cache(State(state): State<AppState>) -> Result<Response, ApiError> {
    json_response(&CacheStats::from(service(&state)?.cache_stats()))
}
