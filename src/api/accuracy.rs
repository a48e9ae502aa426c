//! `/accuracy`: predicted CMM accuracy by place and time from the loaded traffic distribution.
//!
//! Handlers only parse and validate, then run [`crate::traffic::AccuracyService`] on the
//! compute pool. Every answer names the distribution that produced it.

use std::sync::Arc;

use axum::extract::{Query, State};
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::error::{ApiError, ErrorBody};
use super::json::{parse_json, JsonBytes};
use super::state::AppState;
use crate::render::png::{check_px_per_cell, map_png, MapPngOptions};
use crate::render::{geojson, ColourScale};
use crate::traffic::map::{compute_map, parse_bbox, DEFAULT_MAP_CELL_M, DEFAULT_MAP_K};
use crate::traffic::predict::PredictParams;
use crate::traffic::{AccuracyQuery, AccuracyResult, AccuracyService, CacheStats, TrafficError};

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
        crate::traffic::TimeBinInfo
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

/// Query string of `GET /accuracy` (all values as text; parsed with stable error codes).
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct AccuracyParams {
    /// Latitude, degrees WGS84.
    pub lat: Option<String>,
    /// Longitude, degrees WGS84.
    pub lon: Option<String>,
    /// RFC 3339 time with offset, e.g. `2013-04-15T08:30:00-04:00`.
    pub time: Option<String>,
    /// Connected vehicles within range (default: from the distribution).
    pub n: Option<String>,
    /// Radio range, m (default 1609.344).
    pub radius_m: Option<String>,
    /// Non-common error variance, m² (default 0.5).
    pub sigma2_m2: Option<String>,
    /// Lane half-width, m (default 2).
    pub half_width_m: Option<String>,
    /// Fleet penetration (default 0.03).
    pub penetration: Option<String>,
    /// Draws (default 200).
    pub k: Option<String>,
    /// Unobservable above this RMS, m (default 3).
    pub cap_m: Option<String>,
    /// Seed (default 0).
    pub seed: Option<String>,
}

fn parse_num<T: std::str::FromStr>(
    name: &'static str,
    value: &Option<String>,
) -> Result<Option<T>, TrafficError> {
    match value {
        None => Ok(None),
        Some(text) => {
            text.trim()
                .parse::<T>()
                .map(Some)
                .map_err(|_| TrafficError::InvalidParameter {
                    name,
                    message: format!("{text:?} is not a valid number"),
                })
        }
    }
}

/// A required coordinate: missing is `invalid_parameter`, unparseable is `err(NaN)`.
fn required_coordinate(
    name: &'static str,
    value: &Option<String>,
    err: fn(f64) -> TrafficError,
) -> Result<f64, TrafficError> {
    let text = value.as_ref().ok_or(TrafficError::InvalidParameter {
        name,
        message: "is required".into(),
    })?;
    text.trim().parse().map_err(|_| err(f64::NAN))
}

/// Parameters shared by GET, POST items and the map, with the paper's defaults.
#[allow(clippy::too_many_arguments)]
fn params_from(
    radius_m: Option<f64>,
    sigma2_m2: Option<f64>,
    half_width_m: Option<f64>,
    penetration: Option<f64>,
    k: Option<u64>,
    cap_m: Option<f64>,
    seed: Option<u64>,
    default_k: u32,
) -> Result<PredictParams, TrafficError> {
    let d = PredictParams::default();
    let k = match k {
        None => default_k,
        Some(k) => u32::try_from(k).map_err(|_| TrafficError::KTooLarge {
            k,
            limit: u64::from(u32::MAX),
        })?,
    };
    Ok(PredictParams {
        radius_m: radius_m.unwrap_or(d.radius_m),
        sigma2_m2: sigma2_m2.unwrap_or(d.sigma2_m2),
        half_width_m: half_width_m.unwrap_or(d.half_width_m),
        penetration: penetration.unwrap_or(d.penetration),
        k,
        cap_m: cap_m.unwrap_or(d.cap_m),
        seed: seed.unwrap_or(d.seed),
        within_bin: d.within_bin,
    })
}

fn query_from_params(p: &AccuracyParams) -> Result<AccuracyQuery, TrafficError> {
    let lat = required_coordinate("lat", &p.lat, TrafficError::InvalidLatitude)?;
    let lon = required_coordinate("lon", &p.lon, TrafficError::InvalidLongitude)?;
    let time = p
        .time
        .clone()
        .ok_or_else(|| TrafficError::InvalidTime("time is required".into()))?;
    let params = params_from(
        parse_num("radius_m", &p.radius_m)?,
        parse_num("sigma2_m2", &p.sigma2_m2)?,
        parse_num("half_width_m", &p.half_width_m)?,
        parse_num("penetration", &p.penetration)?,
        parse_num("k", &p.k)?,
        parse_num("cap_m", &p.cap_m)?,
        parse_num("seed", &p.seed)?,
        crate::traffic::predict::DEFAULT_K,
    )?;
    Ok(AccuracyQuery {
        lat,
        lon,
        time,
        n: parse_num("n", &p.n)?,
        params,
    })
}

/// Predicted CMM accuracy at one place and time.
#[utoipa::path(
    get,
    path = "/accuracy",
    params(AccuracyParams),
    responses(
        (status = 200, description = "Prediction", body = AccuracyResult),
        (status = 400, description = "`invalid_latitude`, `invalid_longitude`, `invalid_time`, `invalid_parameter`", body = ErrorBody),
        (status = 422, description = "`outside_coverage`, `n_too_large`, `k_too_large`", body = ErrorBody),
        (status = 503, description = "`not_ready` or `overloaded`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn get_accuracy(
    State(state): State<AppState>,
    Query(params): Query<AccuracyParams>,
) -> Result<Response, ApiError> {
    let service = service(&state)?;
    let query = query_from_params(&params)?;
    // Cache hits are answered here, without a hop to the blocking pool.
    let answer = match service.cached(&query)? {
        Some(hit) => hit,
        None => state.pool.run(move || service.predict(&query)).await??,
    };
    Ok((
        [(header::CONTENT_TYPE, "application/json")],
        answer.json.clone(),
    )
        .into_response())
}

/// One query of a batch (the GET parameters as JSON).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchQuery {
    pub lat: f64,
    pub lon: f64,
    pub time: String,
    pub n: Option<u64>,
    pub radius_m: Option<f64>,
    pub sigma2_m2: Option<f64>,
    pub half_width_m: Option<f64>,
    pub penetration: Option<f64>,
    pub k: Option<u64>,
    pub cap_m: Option<f64>,
    pub seed: Option<u64>,
}

/// Body of `POST /accuracy`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    /// At most 10 000 queries.
    pub queries: Vec<BatchQuery>,
}

/// One answer of a batch: a result, or an error for that query alone.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum BatchItem {
    Ok(AccuracyResult),
    Err { error: super::error::ErrorDetail },
}

/// Response of `POST /accuracy`, in query order.
#[derive(Debug, Serialize, ToSchema)]
pub struct BatchResponse {
    pub results: Vec<BatchItem>,
}

fn batch_query(q: &BatchQuery) -> Result<AccuracyQuery, TrafficError> {
    Ok(AccuracyQuery {
        lat: q.lat,
        lon: q.lon,
        time: q.time.clone(),
        n: q.n,
        params: params_from(
            q.radius_m,
            q.sigma2_m2,
            q.half_width_m,
            q.penetration,
            q.k,
            q.cap_m,
            q.seed,
            crate::traffic::predict::DEFAULT_K,
        )?,
    })
}

/// A batch of up to 10 000 queries; each answer is a result or that query's own error.
#[utoipa::path(
    post,
    path = "/accuracy",
    request_body = BatchRequest,
    responses(
        (status = 200, description = "Results in query order", body = BatchResponse),
        (status = 400, description = "`malformed_json`", body = ErrorBody),
        (status = 415, description = "`unsupported_media_type`", body = ErrorBody),
        (status = 422, description = "`batch_too_large`, or a schema error (`unknown_field`, `missing_field`, `invalid_type`)", body = ErrorBody),
        (status = 503, description = "`not_ready` or `overloaded`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn post_accuracy(
    State(state): State<AppState>,
    JsonBytes(body): JsonBytes,
) -> Result<Json<BatchResponse>, ApiError> {
    let service = service(&state)?;
    let results = state
        .pool
        .run(move || -> Result<Vec<BatchItem>, ApiError> {
            // Parsed on the pool: a 10 000-query body is a few megabytes.
            let request: BatchRequest = parse_json(&body)?;
            let max_batch = service.limits().max_batch;
            if request.queries.len() > max_batch {
                return Err(TrafficError::BatchTooLarge {
                    count: request.queries.len(),
                    limit: max_batch,
                }
                .into());
            }
            Ok(request
                .queries
                .iter()
                .map(|q| match batch_query(q).and_then(|q| service.predict(&q)) {
                    Ok(r) => BatchItem::Ok(r.result.clone()),
                    Err(e) => {
                        let api = ApiError::from(e);
                        BatchItem::Err {
                            error: super::error::ErrorDetail {
                                code: api.code.to_string(),
                                message: api.message,
                            },
                        }
                    }
                })
                .collect())
        })
        .await??;
    Ok(Json(BatchResponse { results }))
}

/// Query string of `GET /accuracy/map`.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct MapParams {
    /// RFC 3339 time with offset; picks the hour-of-week bin.
    pub time: Option<String>,
    /// `minlon,minlat,maxlon,maxlat` (default: the whole coverage).
    pub bbox: Option<String>,
    /// `png` (default) or `geojson`.
    pub format: Option<String>,
    /// Map cell side, m (default 400).
    pub cell_m: Option<String>,
    /// Draws per cell (default 64).
    pub k: Option<String>,
    /// Fixes the PNG colour scale to 0 (blue) .. `scale_m` m (red). Default: automatic, from
    /// the 5th to the 95th percentile of the map's observable cells, rounded outward.
    pub scale_m: Option<String>,
    /// PNG pixels per cell side, 1 to 64 (default: the map's longer side about 720 px, at
    /// most 48 px per cell).
    pub px_per_cell: Option<String>,
    pub radius_m: Option<String>,
    pub sigma2_m2: Option<String>,
    pub half_width_m: Option<String>,
    pub penetration: Option<String>,
    pub cap_m: Option<String>,
    pub seed: Option<String>,
}

/// The RMS field over a box (paper Fig. 9): colour scale, black where unobservable.
#[utoipa::path(
    get,
    path = "/accuracy/map",
    params(MapParams),
    responses(
        (status = 200, description = "PNG image (`image/png`: a title with the distribution and local time, the map north up with its edge coordinates, a scale bar and a colour legend in metres) or GeoJSON FeatureCollection"),
        (status = 400, description = "`invalid_time`, `invalid_bbox`, `invalid_parameter`", body = ErrorBody),
        (status = 422, description = "`bbox_too_large`, `outside_coverage`, `k_too_large`", body = ErrorBody),
        (status = 503, description = "`not_ready` or `overloaded`", body = ErrorBody),
    ),
    tag = "accuracy"
)]
pub async fn get_map(
    State(state): State<AppState>,
    Query(p): Query<MapParams>,
) -> Result<Response, ApiError> {
    let service = service(&state)?;
    let time = p
        .time
        .clone()
        .ok_or_else(|| TrafficError::InvalidTime("time is required".into()))?;
    let time_bin = service.time_bin(&time)?;
    let bbox = match &p.bbox {
        Some(text) => parse_bbox(text)?,
        None => service.distribution().metadata.coverage,
    };
    let geojson = match p.format.as_deref().unwrap_or("png") {
        "png" => false,
        "geojson" => true,
        other => {
            return Err(ApiError::bad_request(
                "invalid_format",
                format!("format must be png or geojson, got {other:?}"),
            ))
        }
    };
    let cell_m = parse_num("cell_m", &p.cell_m)?.unwrap_or(DEFAULT_MAP_CELL_M);
    let scale_m: Option<f64> = parse_num("scale_m", &p.scale_m)?;
    if let Some(scale_m) = scale_m {
        if !(scale_m.is_finite() && scale_m > 0.0) {
            return Err(TrafficError::InvalidParameter {
                name: "scale_m",
                message: format!("must be > 0 m, got {scale_m}"),
            }
            .into());
        }
    }
    let px_per_cell: Option<u32> = parse_num("px_per_cell", &p.px_per_cell)?;
    if let Some(px) = px_per_cell {
        check_px_per_cell(px, 1, 1)?;
    }
    let params = params_from(
        parse_num("radius_m", &p.radius_m)?,
        parse_num("sigma2_m2", &p.sigma2_m2)?,
        parse_num("half_width_m", &p.half_width_m)?,
        parse_num("penetration", &p.penetration)?,
        parse_num("k", &p.k)?,
        parse_num("cap_m", &p.cap_m)?,
        parse_num("seed", &p.seed)?,
        DEFAULT_MAP_K,
    )?;
    params.validate(service.limits())?;
    let body = state
        .pool
        .run(move || -> Result<Response, ApiError> {
            let table = &service.distribution().hour_of_week[usize::from(time_bin.hour_of_week)];
            let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
            let map = compute_map(
                &service,
                table,
                Some(time_bin),
                &bbox,
                cell_m,
                &params,
                threads,
            )?;
            let scale = match scale_m {
                Some(scale_m) => ColourScale::fixed(scale_m, &map)?,
                None => ColourScale::auto(&map),
            };
            let name = axum::http::HeaderValue::from_str(&map.distribution)
                .unwrap_or(axum::http::HeaderValue::from_static("unnamed"));
            let headers = [(header::HeaderName::from_static("x-distribution"), name)];
            Ok(if geojson {
                (
                    headers,
                    [(header::CONTENT_TYPE, "application/geo+json")],
                    Json(geojson::feature_collection(&map, &scale)),
                )
                    .into_response()
            } else {
                (
                    headers,
                    [(header::CONTENT_TYPE, "image/png")],
                    map_png(
                        &map,
                        &MapPngOptions {
                            px_per_cell,
                            scale,
                            estimator: None,
                        },
                    )?,
                )
                    .into_response()
            })
        })
        .await??;
    Ok(body)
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
pub async fn get_cache(State(state): State<AppState>) -> Result<Json<CacheStats>, ApiError> {
    Ok(Json(service(&state)?.cache_stats()))
}
