//! The query strings of `GET /accuracy` and `GET /accuracy/map` and the batch body's
//! queries, translated into the domain's [`AccuracyQuery`] and [`MapQuery`]. Values arrive as
//! text and are parsed here with stable error codes; ranges are the domain's to check
//! (`AccuracyService::validate`, `PredictParams::validate`).
//!
//! The three parameter sets share their prediction parameters in two ways. The two query
//! strings share one struct, [`PredictionParams`], documented once and extracted beside the
//! endpoint's own struct (`ApiQuery<(AccuracyParams, PredictionParams)>`). All three meet in
//! one typed `PredictionInput` and one conversion into the domain's [`PredictParams`] (its
//! `resolve`). They are not one `#[serde(flatten)]` struct, because with utoipa 5.5 that
//! would change what clients see:
//! - `IntoParams` does not expand a flattened field. It documents one parameter named after
//!   the field (utoipa issue 841), and that would also become the only name `ApiQuery`
//!   accepts.
//! - On the batch body, `ToSchema` turns a flattened field into an `allOf` and drops
//!   `additionalProperties: false`.
//! - serde with `flatten` and `deny_unknown_fields` reports an unknown field without the
//!   list of valid fields, and at the end of the object instead of at the field, so the
//!   `unknown_field` message would change.
//! - The batch body is typed JSON (`invalid_type` from serde), while the query strings are
//!   text parsed with this module's `invalid_parameter` messages, so one struct cannot be
//!   both.

use serde::Deserialize;
use utoipa::IntoParams;

use super::schema::{BatchQuery, Estimator as EstimatorSchema, MapFormat};
use crate::api::error::ApiError;
use crate::traffic::map::{default_map_params, parse_bbox, MapQuery, DEFAULT_MAP_CELL_M};
use crate::traffic::predict::PredictParams;
use crate::traffic::realised::Estimator;
use crate::traffic::{AccuracyQuery, QueryError};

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
    /// The estimator whose error is predicted: `weighted` (the default; the weighted
    /// posterior of `POST /cmm/estimate`, run on every draw), `centroid` (the exact centroid,
    /// run on every draw; empty-Ω draws are counted in `infeasible_fraction`) or `linearized`
    /// (the paper's eq. 24 on the noise-free polygon; reproduces the paper's tables,
    /// describes no estimator that runs, and is the cheapest: a whole-city map in well under
    /// a second).
    #[param(value_type = Option<EstimatorSchema>)]
    pub estimator: Option<String>,
    /// Standard deviation of each vehicle's lateral offset from its lane centre, metres, in
    /// [0, 100], truncated to the lane (default 0: vehicles on their lane centres).
    /// `weighted` and `centroid` only.
    #[param(value_type = Option<f64>, minimum = 0, maximum = 100)]
    pub lateral_std_m: Option<String>,
    /// Adaptive K: draws stop once `rms_stderr_m ≤ target_rel_stderr · rms_m` (checked every
    /// 32 draws, after at least `clamp(k/2, 32, 64)` observable ones), in [0, 1]; 0 runs all
    /// `k` draws.
    /// Default 0.05 for `/accuracy`, 0.1 for `/accuracy/map`.
    #[param(value_type = Option<f64>, minimum = 0, maximum = 1)]
    pub target_rel_stderr: Option<String>,
}

/// Parses a number; an integer parameter may be written with a zero fraction (`7.0`), as
/// JSON Schema's `integer` allows.
pub fn parse_num<T: std::str::FromStr>(
    name: &'static str,
    value: &Option<String>,
) -> Result<Option<T>, QueryError> {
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
            .map_err(|_| QueryError::InvalidParameter {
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
    let text = value.as_ref().ok_or(QueryError::InvalidParameter {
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
fn required_time(value: &Option<String>) -> Result<String, QueryError> {
    let text = value
        .clone()
        .ok_or_else(|| QueryError::InvalidTime("time is required".into()))?;
    if let Some((head, offset)) = text.trim_end().rsplit_once(' ') {
        let b = offset.as_bytes();
        let looks_like_offset = b.len() == 5
            && b[2] == b':'
            && [0, 1, 3, 4].iter().all(|&i| b[i].is_ascii_digit())
            && head.ends_with(|c: char| c.is_ascii_digit());
        if looks_like_offset {
            return Err(QueryError::InvalidTime(format!(
                "{text:?} has a space where the offset's sign belongs: in a URL query a `+` \
                 means a space, so send `+{offset}` as `%2B{offset}`"
            )));
        }
    }
    Ok(text)
}

/// The estimator named in a query.
fn parse_estimator(value: Option<&str>) -> Result<Option<Estimator>, QueryError> {
    value
        .map(|text| {
            Estimator::parse(text.trim()).ok_or_else(|| QueryError::InvalidParameter {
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
    /// From the shared query-string parameters (text, parsed here).
    fn from_query(p: &PredictionParams) -> Result<Self, QueryError> {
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

    /// From a batch query (typed by its JSON schema).
    fn from_batch(q: &BatchQuery) -> Self {
        Self {
            radius_m: q.radius_m,
            sigma2_m2: q.sigma2_m2,
            half_width_m: q.half_width_m,
            penetration: q.penetration,
            k: q.k,
            cap_m: q.cap_m,
            seed: q.seed,
            estimator: q.estimator.map(Estimator::from),
            lateral_std_m: q.lateral_std_m,
            target_rel_stderr: q.target_rel_stderr,
        }
    }

    /// [`PredictParams`] with `defaults` where a value is not given.
    fn resolve(self, d: PredictParams) -> Result<PredictParams, QueryError> {
        let k = match self.k {
            None => d.k,
            Some(k) => u32::try_from(k).map_err(|_| QueryError::KTooLarge {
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

/// The query of `GET /accuracy`.
pub fn query_from_params(
    p: &AccuracyParams,
    q: &PredictionParams,
) -> Result<AccuracyQuery, ApiError> {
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

/// The query of one batch item (its ranges are checked when it is answered).
pub fn batch_query(q: &BatchQuery) -> Result<AccuracyQuery, QueryError> {
    Ok(AccuracyQuery {
        lat: q.lat,
        lon: q.lon,
        time: q.time.clone(),
        n: q.n,
        params: PredictionInput::from_batch(q).resolve(PredictParams::default())?,
    })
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

/// The map query and its output format; `scale_m` and `px_per_cell` are rendering options,
/// checked by `crate::render`.
pub fn map_query(
    p: &MapParams,
    prediction: &PredictionParams,
) -> Result<(MapQuery, MapFormat), ApiError> {
    let query = MapQuery {
        time: required_time(&p.time)?,
        bbox: p.bbox.as_deref().map(parse_bbox).transpose()?,
        cell_m: parse_num("cell_m", &p.cell_m)?.unwrap_or(DEFAULT_MAP_CELL_M),
        params: PredictionInput::from_query(prediction)?.resolve(default_map_params())?,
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
    Ok((query, format))
}
