//! The wire types of `/accuracy` and their OpenAPI schemas. The domain (`crate::traffic`)
//! knows nothing of JSON schemas: each response type here is built from its domain
//! counterpart with `From`, field for field, so the document and the bytes on the wire are
//! defined in this file alone. The schema names (`AccuracyResult`, `PredictParams`, ...)
//! are those of the published document.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::traffic::predict as domain_predict;
use crate::traffic::realised as domain_realised;
use crate::traffic::service as domain;

/// Which estimator a prediction describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Estimator {
    /// The weighted posterior mean of `POST /cmm/estimate` (`method: weighted`), realised.
    /// Always answers, so it is the default.
    Weighted,
    /// The exact centroid of Ω (`method: centroid`, the paper's eq. 7), realised; empty Ω
    /// (infeasible) draws are counted, not scored.
    Centroid,
    /// The paper's eq. 24 with exact geometry: the linearised centroid's RMS over noise on
    /// the noise-free Ω₀. Not a realised run; kept to reproduce the paper's tables.
    Linearized,
}

impl From<domain_realised::Estimator> for Estimator {
    fn from(e: domain_realised::Estimator) -> Self {
        match e {
            domain_realised::Estimator::Weighted => Estimator::Weighted,
            domain_realised::Estimator::Centroid => Estimator::Centroid,
            domain_realised::Estimator::Linearized => Estimator::Linearized,
        }
    }
}

impl From<Estimator> for domain_realised::Estimator {
    fn from(e: Estimator) -> Self {
        match e {
            Estimator::Weighted => domain_realised::Estimator::Weighted,
            Estimator::Centroid => domain_realised::Estimator::Centroid,
            Estimator::Linearized => domain_realised::Estimator::Linearized,
        }
    }
}

/// Prediction parameters (echoed in responses).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct PredictParams {
    /// Radio range, metres.
    pub radius_m: f64,
    /// Non-common error variance σ², m².
    pub sigma2_m2: f64,
    /// Lane half-width w, metres.
    pub half_width_m: f64,
    /// Share of all vehicles that the distribution's fleet represents.
    pub penetration: f64,
    /// Most draws K (fewer run when `target_rel_stderr` is met first).
    pub k: u32,
    /// A draw with e_k above this, metres, counts as unobservable.
    pub cap_m: f64,
    pub seed: u64,
    /// The estimator the prediction describes (default `weighted`).
    pub estimator: Estimator,
    /// Standard deviation of each vehicle's lateral offset from its lane centre, metres
    /// (truncated to the lane; default 0: vehicles on their lane centres). Realised
    /// estimators only.
    pub lateral_std_m: f64,
    /// Stop drawing once `rms_stderr_m ≤ target_rel_stderr · rms_m` (0 = run all K).
    pub target_rel_stderr: f64,
}

impl From<&domain_predict::PredictParams> for PredictParams {
    /// Every field but `within_bin`, which is internal (tests with closed forms).
    fn from(p: &domain_predict::PredictParams) -> Self {
        Self {
            radius_m: p.radius_m,
            sigma2_m2: p.sigma2_m2,
            half_width_m: p.half_width_m,
            penetration: p.penetration,
            k: p.k,
            cap_m: p.cap_m,
            seed: p.seed,
            estimator: p.estimator.into(),
            lateral_std_m: p.lateral_std_m,
            target_rel_stderr: p.target_rel_stderr,
        }
    }
}

/// Shares of the draws that gave no error, by cause (they sum to `unobservable_fraction`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, ToSchema)]
pub struct Unobservable {
    /// N < 3: every draw.
    pub under_three_vehicles: f64,
    /// Ω (Ω₀ for `linearized`) had infinite area.
    pub unbounded: f64,
    /// The estimator reported an empty Ω (`centroid` only).
    pub infeasible: f64,
    /// The estimator failed (never expected).
    pub failed: f64,
    /// `e_k > cap_m`.
    pub above_cap: f64,
}

impl From<&domain_predict::Unobservable> for Unobservable {
    fn from(u: &domain_predict::Unobservable) -> Self {
        Self {
            under_three_vehicles: u.under_three_vehicles,
            unbounded: u.unbounded,
            infeasible: u.infeasible,
            failed: u.failed,
            above_cap: u.above_cap,
        }
    }
}

/// The time bin a query fell in.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, ToSchema)]
pub struct TimeBinInfo {
    /// `24·(ISO weekday − 1) + local hour`; 0 is Monday 00:00–01:00.
    pub hour_of_week: u16,
    /// `Monday` .. `Sunday`, local.
    pub weekday: String,
    /// Local hour 0..23.
    pub local_hour: u8,
    /// The distribution's time zone.
    pub time_zone: String,
}

impl From<&domain::TimeBinInfo> for TimeBinInfo {
    fn from(t: &domain::TimeBinInfo) -> Self {
        Self {
            hour_of_week: t.hour_of_week,
            weekday: t.weekday.clone(),
            local_hour: t.local_hour,
            time_zone: t.time_zone.clone(),
        }
    }
}

/// A prediction.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct AccuracyResult {
    /// `sqrt(mean e_k²)` over observable draws, metres; `null` when none is observable.
    pub rms_m: Option<f64>,
    /// Standard deviation of the per-draw RMS `e_k` over observable draws, metres.
    pub std_m: Option<f64>,
    pub p50_m: Option<f64>,
    pub p95_m: Option<f64>,
    /// Delta-method standard error of `rms_m` over the observable draws, metres.
    pub rms_stderr_m: Option<f64>,
    /// Share of draws with under 3 vehicles, an unbounded Ω, an empty Ω (`centroid`), a
    /// failed estimate, or `e_k > cap_m`; by cause in `unobservable`.
    pub unobservable_fraction: f64,
    /// Share of draws where the estimator reported an empty Ω (always 0 for `weighted` and
    /// `linearized`).
    pub infeasible_fraction: f64,
    /// `unobservable_fraction` by cause.
    pub unobservable: Unobservable,
    /// The estimator the prediction describes (also in `params.estimator`).
    pub estimator: Estimator,
    /// Draws that ran (at most `params.k`; fewer when `params.target_rel_stderr` was met).
    pub draws: u32,
    /// Draws that gave an error at most `cap_m`.
    pub observable_draws: u32,
    /// N used for every draw.
    pub n_vehicles: u64,
    /// `query` (given), `distribution` (derived) or `distribution_capped` (derived, above the
    /// `n` limit, so the limit was used).
    pub n_source: &'static str,
    /// Expected equipped vehicles within range (from the distribution).
    pub equipped_in_range: f64,
    pub params: PredictParams,
    pub time_bin: TimeBinInfo,
    /// Name of the distribution that produced this answer.
    pub distribution: String,
}

impl From<&domain::AccuracyResult> for AccuracyResult {
    fn from(r: &domain::AccuracyResult) -> Self {
        Self {
            rms_m: r.rms_m,
            std_m: r.std_m,
            p50_m: r.p50_m,
            p95_m: r.p95_m,
            rms_stderr_m: r.rms_stderr_m,
            unobservable_fraction: r.unobservable_fraction,
            infeasible_fraction: r.infeasible_fraction,
            unobservable: (&r.unobservable).into(),
            estimator: r.estimator.into(),
            draws: r.draws,
            observable_draws: r.observable_draws,
            n_vehicles: r.n_vehicles,
            n_source: r.n_source,
            equipped_in_range: r.equipped_in_range,
            params: (&r.params).into(),
            time_bin: (&r.time_bin).into(),
            distribution: r.distribution.clone(),
        }
    }
}

/// Hit and miss counters of the result cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
pub struct CacheStats {
    pub entries: u64,
    pub capacity: u64,
    pub hits: u64,
    pub misses: u64,
    pub evictions: u64,
}

impl From<domain::CacheStats> for CacheStats {
    fn from(s: domain::CacheStats) -> Self {
        Self {
            entries: s.entries,
            capacity: s.capacity,
            hits: s.hits,
            misses: s.misses,
            evictions: s.evictions,
        }
    }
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
    #[serde(default, deserialize_with = "crate::api::json::optional_integer")]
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
    #[serde(default, deserialize_with = "crate::api::json::optional_integer")]
    #[schema(value_type = Option<u64>, format = "uint64", minimum = 0, maximum = 18446744073709551615_u64)]
    pub k: Option<u64>,
    /// Unobservable above this RMS, metres (default 3).
    pub cap_m: Option<f64>,
    /// Seed, 0 to 2⁶⁴ − 1 (default 0).
    #[serde(default, deserialize_with = "crate::api::json::optional_integer")]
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
    Err {
        error: crate::api::error::ErrorDetail,
    },
}

/// Response of `POST /accuracy`, in query order.
#[derive(Debug, Serialize, ToSchema)]
pub struct BatchResponse {
    pub results: Vec<BatchItem>,
}

/// Output format of `/accuracy/map`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum MapFormat {
    Png,
    Geojson,
}
