//! `/accuracy`: predicted CMM accuracy by place and time from the loaded traffic distribution.
//!
//! Handlers only parse and validate, then run [`crate::traffic::AccuracyService`] on the
//! compute pool. Every answer names the distribution that produced it.

use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::error::{ApiError, ErrorBody};
use super::json::{parse_json, JsonBytes};
use super::query::ApiQuery;
use super::state::AppState;
use crate::render::png::{check_px_per_cell, map_png, MapPngOptions};
use crate::render::{geojson, ColourScale};
use crate::traffic::map::{default_map_params, parse_bbox, MapQuery, DEFAULT_MAP_CELL_M};
use crate::traffic::predict::{PredictParams, Unobservable};
use crate::traffic::realised::Estimator;
use crate::traffic::service::encode;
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
        Estimator,
        Unobservable,
        MapFormat,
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

/// Query string of `GET /accuracy` (with [`PredictionParams`]). Values are read as text and
/// parsed with stable error codes.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct AccuracyParams {
    /// Latitude, degrees north (WGS84), in [-90, 90]; must lie in the distribution's coverage.
    #[param(value_type = f64, required = true, minimum = -90, maximum = 90)]
    pub lat: Option<String>,
    /// Longitude, degrees east (WGS84), in [-180, 180]; must lie in the distribution's
    /// coverage.
    #[param(value_type = f64, required = true, minimum = -180, maximum = 180)]
    pub lon: Option<String>,
    /// RFC 3339 time with offset, e.g. `2013-04-15T08:30:00-04:00`; picks the local
    /// hour-of-week bin. In a URL, write a `+` offset as `%2B` (a bare `+` means a space).
    #[param(value_type = String, format = DateTime, required = true)]
    pub time: Option<String>,
    /// Connected vehicles within range, 0 to `--accuracy-max-n` (default 20 000); default:
    /// derived from the distribution as `round(equipped in range / penetration)`.
    #[param(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 20000)]
    pub n: Option<String>,
}

/// The prediction parameters shared by `GET /accuracy` and `/accuracy/map` (query strings).
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PredictionParams {
    /// Radio range, metres, in (0, 20 000] (default 1609.344, one mile).
    #[param(value_type = Option<f64>, exclusive_minimum = 0, maximum = 20000)]
    pub radius_m: Option<String>,
    /// Variance σ² of each vehicle's non-common error along its lane normal, m², in [0, 10⁴]
    /// (default 0.5).
    #[param(value_type = Option<f64>, minimum = 0, maximum = 10000)]
    pub sigma2_m2: Option<String>,
    /// Lane half-width w, metres, in (0, 100] (default 2).
    #[param(value_type = Option<f64>, exclusive_minimum = 0, maximum = 100)]
    pub half_width_m: Option<String>,
    /// Share of all vehicles that the distribution's fleet represents, in (0, 1] (default
    /// 0.03).
    #[param(value_type = Option<f64>, exclusive_minimum = 0, maximum = 1)]
    pub penetration: Option<String>,
    /// Draws K, 1 to `--accuracy-max-k` (default 5 000); default 200 for `/accuracy`, 64 per
    /// cell for `/accuracy/map`.
    #[param(value_type = Option<u32>, minimum = 1, maximum = 5000)]
    pub k: Option<String>,
    /// A draw whose RMS error is above this, metres, > 0, counts as unobservable (default 3).
    #[param(value_type = Option<f64>, exclusive_minimum = 0)]
    pub cap_m: Option<String>,
    /// Seed of the draws, 0 to 2⁶⁴ − 1 (default 0); equal seeds give equal answers.
    #[param(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub seed: Option<String>,
    /// The estimator whose error is predicted: `weighted` (default of `/accuracy`; the weighted posterior of
    /// `POST /cmm/estimate`, run on every draw), `centroid` (the exact centroid, run on every
    /// draw; empty-Ω draws are counted in `infeasible_fraction`) or `linearized` (the paper's
    /// eq. 24 on the noise-free polygon; reproduces the paper's tables, describes no
    /// estimator that runs; the default of `/accuracy/map`, where a realised whole-city map
    /// is over the cost budget).
    #[param(value_type = Option<Estimator>)]
    pub estimator: Option<String>,
    /// Standard deviation of each vehicle's lateral offset from its lane centre, metres, in
    /// [0, 100], truncated to the lane (default 0: vehicles on their lane centres).
    /// `weighted` and `centroid` only.
    #[param(value_type = Option<f64>, minimum = 0, maximum = 100)]
    pub lateral_std_m: Option<String>,
    /// Adaptive K: draws stop once `rms_stderr_m ≤ target_rel_stderr · rms_m` (checked every
    /// 32 draws, after at least 64 observable ones), in [0, 1]; 0 runs all `k` draws.
    /// Default 0.05 for `/accuracy`, 0.1 for `/accuracy/map`.
    #[param(value_type = Option<f64>, minimum = 0, maximum = 1)]
    pub target_rel_stderr: Option<String>,
}

/// Parses a number; an integer parameter may be written with a zero fraction (`7.0`), as
/// JSON Schema's `integer` allows.
fn parse_num<T: std::str::FromStr>(
    name: &'static str,
    value: &Option<String>,
) -> Result<Option<T>, TrafficError> {
    let integral = |text: &str| {
        let x: f64 = text.parse().ok()?;
        (x.is_finite() && x.fract() == 0.0 && x.abs() < 1.8e19)
            .then(|| format!("{x:.0}").parse::<T>().ok())
            .flatten()
    };
    match value {
        None => Ok(None),
        Some(text) => text
            .trim()
            .parse::<T>()
            .ok()
            .or_else(|| integral(text.trim()))
            .ok_or(())
            .map(Some)
            .map_err(|_| TrafficError::InvalidParameter {
                name,
                message: if text.trim().is_empty() {
                    "is empty; give a number or leave the parameter out".to_string()
                } else {
                    format!("{text:?} is not a valid number")
                },
            }),
    }
}

/// A required coordinate: missing is `invalid_parameter`; empty or unparseable is `code`
/// (`invalid_latitude`, `invalid_longitude`) with the text that was sent.
fn required_coordinate(
    name: &'static str,
    value: &Option<String>,
    code: &'static str,
    range: &str,
) -> Result<f64, ApiError> {
    let text = value.as_ref().ok_or(TrafficError::InvalidParameter {
        name,
        message: "is required".into(),
    })?;
    text.trim().parse().map_err(|_| {
        let got = if text.trim().is_empty() {
            "it is empty".to_string()
        } else {
            format!("got {text:?}")
        };
        ApiError::bad_request(
            code,
            format!("{name} must be a number of degrees in {range}; {got}"),
        )
    })
}

/// The required `time`: missing is `invalid_time`; a space where an offset's sign belongs
/// (`…08:30:00 02:00`, what an unencoded `+02:00` becomes in a query string) gets a hint to
/// encode the `+` as `%2B`.
fn required_time(value: &Option<String>) -> Result<String, TrafficError> {
    let text = value
        .clone()
        .ok_or_else(|| TrafficError::InvalidTime("time is required".into()))?;
    if let Some((head, offset)) = text.trim_end().rsplit_once(' ') {
        let b = offset.as_bytes();
        let looks_like_offset = b.len() == 5
            && b[2] == b':'
            && [0, 1, 3, 4].iter().all(|&i| b[i].is_ascii_digit())
            && head.ends_with(|c: char| c.is_ascii_digit());
        if looks_like_offset {
            return Err(TrafficError::InvalidTime(format!(
                "{text:?} has a space where the offset's sign belongs: in a URL query a `+` \
                 means a space, so send `+{offset}` as `%2B{offset}`"
            )));
        }
    }
    Ok(text)
}

/// The estimator named in a query.
fn parse_estimator(value: Option<&str>) -> Result<Option<Estimator>, TrafficError> {
    value
        .map(|text| {
            Estimator::parse(text.trim()).ok_or_else(|| TrafficError::InvalidParameter {
                name: "estimator",
                message: format!("must be weighted, centroid or linearized, got {text:?}"),
            })
        })
        .transpose()
}

/// The prediction parameters of one query, each optional (the defaults fill the rest).
#[derive(Debug, Default, Clone, Copy)]
struct PredictionInput {
    radius_m: Option<f64>,
    sigma2_m2: Option<f64>,
    half_width_m: Option<f64>,
    penetration: Option<f64>,
    k: Option<u64>,
    cap_m: Option<f64>,
    seed: Option<u64>,
    estimator: Option<Estimator>,
    lateral_std_m: Option<f64>,
    target_rel_stderr: Option<f64>,
}

impl PredictionInput {
    /// From the shared query parameters.
    fn from_query(p: &PredictionParams) -> Result<Self, TrafficError> {
        Ok(Self {
            radius_m: parse_num("radius_m", &p.radius_m)?,
            sigma2_m2: parse_num("sigma2_m2", &p.sigma2_m2)?,
            half_width_m: parse_num("half_width_m", &p.half_width_m)?,
            penetration: parse_num("penetration", &p.penetration)?,
            k: parse_num("k", &p.k)?,
            cap_m: parse_num("cap_m", &p.cap_m)?,
            seed: parse_num("seed", &p.seed)?,
            estimator: parse_estimator(p.estimator.as_deref())?,
            lateral_std_m: parse_num("lateral_std_m", &p.lateral_std_m)?,
            target_rel_stderr: parse_num("target_rel_stderr", &p.target_rel_stderr)?,
        })
    }

    /// [`PredictParams`] with `defaults` where a value is not given.
    fn resolve(self, d: PredictParams) -> Result<PredictParams, TrafficError> {
        let k = match self.k {
            None => d.k,
            Some(k) => u32::try_from(k).map_err(|_| TrafficError::KTooLarge {
                k,
                limit: u64::from(u32::MAX),
            })?,
        };
        Ok(PredictParams {
            radius_m: self.radius_m.unwrap_or(d.radius_m),
            sigma2_m2: self.sigma2_m2.unwrap_or(d.sigma2_m2),
            half_width_m: self.half_width_m.unwrap_or(d.half_width_m),
            penetration: self.penetration.unwrap_or(d.penetration),
            k,
            cap_m: self.cap_m.unwrap_or(d.cap_m),
            seed: self.seed.unwrap_or(d.seed),
            estimator: self.estimator.unwrap_or(d.estimator),
            lateral_std_m: self.lateral_std_m.unwrap_or(d.lateral_std_m),
            target_rel_stderr: self.target_rel_stderr.unwrap_or(d.target_rel_stderr),
            within_bin: d.within_bin,
        })
    }
}

fn query_from_params(p: &AccuracyParams, q: &PredictionParams) -> Result<AccuracyQuery, ApiError> {
    let lat = required_coordinate("lat", &p.lat, "invalid_latitude", "[-90, 90]")?;
    let lon = required_coordinate("lon", &p.lon, "invalid_longitude", "[-180, 180]")?;
    let time = required_time(&p.time)?;
    let params = PredictionInput::from_query(q)?.resolve(PredictParams::default())?;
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
    Ok((
        [(header::CONTENT_TYPE, "application/json")],
        answer.json.clone(),
    )
        .into_response())
}

/// One query of a batch: the GET parameters as JSON, with their units and defaults. A value
/// out of its range is not a request error: that item's answer is its own `error` (the
/// others are answered).
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchQuery {
    /// Latitude, degrees north (WGS84), in [-90, 90] and inside the coverage.
    pub lat: f64,
    /// Longitude, degrees east (WGS84), in [-180, 180] and inside the coverage.
    pub lon: f64,
    /// RFC 3339 time with offset, e.g. `2013-04-15T08:30:00-04:00`.
    pub time: String,
    /// Connected vehicles within range (default: from the distribution).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub n: Option<u64>,
    /// Radio range, metres (default 1609.344).
    pub radius_m: Option<f64>,
    /// Non-common error variance along the lane normal, m² (default 0.5).
    pub sigma2_m2: Option<f64>,
    /// Lane half-width, metres (default 2).
    pub half_width_m: Option<f64>,
    /// Fleet penetration, a share in (0, 1] (default 0.03).
    pub penetration: Option<f64>,
    /// Draws K (default 200).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub k: Option<u64>,
    /// Unobservable above this RMS, metres (default 3).
    pub cap_m: Option<f64>,
    /// Seed, 0 to 2⁶⁴ − 1 (default 0).
    #[serde(default, deserialize_with = "super::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub seed: Option<u64>,
    /// `weighted` (default), `centroid` or `linearized` (as for `GET /accuracy`).
    pub estimator: Option<Estimator>,
    /// Lateral offset standard deviation inside the lane, metres, in [0, 100] (default 0).
    pub lateral_std_m: Option<f64>,
    /// Adaptive-K target relative standard error of `rms_m`, in [0, 1] (default 0.05).
    pub target_rel_stderr: Option<f64>,
}

/// Body of `POST /accuracy`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BatchRequest {
    /// At most `--accuracy-max-batch` queries (default 10 000).
    #[schema(max_items = 10000)]
    pub queries: Vec<BatchQuery>,
}

/// One answer of a batch: a result, or an error for that query alone.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum BatchItem {
    Ok(Box<AccuracyResult>),
    Err { error: super::error::ErrorDetail },
}

/// Response of `POST /accuracy`, in query order.
#[derive(Debug, Serialize, ToSchema)]
pub struct BatchResponse {
    pub results: Vec<BatchItem>,
}

fn batch_query(q: &BatchQuery) -> Result<AccuracyQuery, TrafficError> {
    let input = PredictionInput {
        radius_m: q.radius_m,
        sigma2_m2: q.sigma2_m2,
        half_width_m: q.half_width_m,
        penetration: q.penetration,
        k: q.k,
        cap_m: q.cap_m,
        seed: q.seed,
        estimator: q.estimator,
        lateral_std_m: q.lateral_std_m,
        target_rel_stderr: q.target_rel_stderr,
    };
    Ok(AccuracyQuery {
        lat: q.lat,
        lon: q.lon,
        time: q.time.clone(),
        n: q.n,
        params: input.resolve(PredictParams::default())?,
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
) -> Result<Json<BatchResponse>, ApiError> {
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
                    Ok(r) => BatchItem::Ok(Box::new(r.result.clone())),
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

/// Query string of `GET /accuracy/map` (with [`PredictionParams`]).
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct MapParams {
    /// RFC 3339 time with offset; picks the hour-of-week bin (`+` written as `%2B`).
    #[param(value_type = String, format = DateTime, required = true)]
    pub time: Option<String>,
    /// `minlon,minlat,maxlon,maxlat`, degrees WGS84, min below max (default: the whole
    /// coverage; clipped to it).
    #[param(pattern = r"^\s*-?[0-9]+(\.[0-9]+)?\s*(,\s*-?[0-9]+(\.[0-9]+)?\s*){3}$")]
    pub bbox: Option<String>,
    /// `png` (default) or `geojson`.
    #[param(value_type = Option<MapFormat>)]
    pub format: Option<String>,
    /// Map cell side, metres, in [50, 10 000] (default 400).
    #[param(value_type = Option<f64>, minimum = 50, maximum = 10000)]
    pub cell_m: Option<String>,
    /// Fixes the PNG colour scale to 0 (blue) .. `scale_m` metres (red), > 0. Default:
    /// automatic, from the 5th to the 95th percentile of the map's observable cells, rounded
    /// outward.
    #[param(value_type = Option<f64>, exclusive_minimum = 0)]
    pub scale_m: Option<String>,
    /// PNG pixels per cell side, 1 to 64 (default: the map's longer side about 720 px, at
    /// most 48 px per cell).
    #[param(value_type = Option<u32>, minimum = 1, maximum = 64)]
    pub px_per_cell: Option<String>,
}

/// Output format of `/accuracy/map`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum MapFormat {
    Png,
    Geojson,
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
    let query = MapQuery {
        time: required_time(&p.time)?,
        bbox: p.bbox.as_deref().map(parse_bbox).transpose()?,
        cell_m: parse_num("cell_m", &p.cell_m)?.unwrap_or(DEFAULT_MAP_CELL_M),
        params: PredictionInput::from_query(&prediction)?.resolve(default_map_params())?,
    };
    let format = match p.format.as_deref().unwrap_or("png") {
        "png" => MapFormat::Png,
        "geojson" => MapFormat::Geojson,
        other => {
            return Err(ApiError::bad_request(
                "invalid_format",
                format!("format must be png or geojson, got {other:?}"),
            ))
        }
    };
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
pub async fn get_cache(State(state): State<AppState>) -> Result<Json<CacheStats>, ApiError> {
    Ok(Json(service(&state)?.cache_stats()))
}
