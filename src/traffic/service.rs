//! [`AccuracyService`]: a loaded distribution, query validation and a bounded result cache.

use std::path::Path;
use std::sync::{Arc, OnceLock};

use super::cost::{admit, derived_n, n_bound, prediction_cost, RequestShape};
use super::distribution::file::file_seal;
use super::distribution::{hour_of_week_bin, TimeBin, TrafficDistribution};
use super::predict::{draw_errors, neighbourhood, PredictLimits, PredictParams, Unobservable};
use super::realised::Estimator;
use super::result_cache::ResultCache;
use super::{synthetic, DistributionError, QueryError};
use crate::cancel::CancelToken;
use chrono::{DateTime, FixedOffset, Timelike};

/// One accuracy query. `time` must be RFC 3339 with an offset.
#[derive(Debug, Clone, PartialEq)]
pub struct AccuracyQuery {
    pub lat: f64,
    pub lon: f64,
    pub time: String,
    /// Connected vehicles within range; `None` derives it from the distribution.
    pub n: Option<u64>,
    pub params: PredictParams,
}

/// The time bin a query fell in.
#[derive(Debug, Clone, PartialEq, Eq)]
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

/// A prediction.
#[derive(Debug, Clone, PartialEq)]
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

/// Hit and miss counters of the result cache.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CacheStats {
    pub entries: u64,
    pub capacity: u64,
    pub hits: u64,
    pub misses: u64,
    pub evictions: u64,
}

/// Quantised inputs: lat/lon to 1e-5° (≈ 1 m), the time bin, n and every parameter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct CacheKey {
    lat_e5: i64,
    lon_e5: i64,
    hour_of_week: u16,
    n: Option<u64>,
    radius_mm: i64,
    sigma2_um2: i64,
    half_width_mm: i64,
    penetration_e6: i64,
    k: u32,
    cap_mm: i64,
    seed: u64,
    estimator: Estimator,
    lateral_mm: i64,
    target_e6: i64,
}

fn quantise(value: f64, scale: f64) -> i64 {
    (value * scale).round() as i64
}

/// A loaded traffic distribution plus its accuracy predictor and cache.
#[derive(Debug)]
pub struct AccuracyService {
    distribution: TrafficDistribution,
    limits: PredictLimits,
    cache: ResultCache<CacheKey, Arc<AccuracyResult>>,
    threads: usize,
    /// FNV-1a 64 (16 hex digits) of the distribution file: its checksum line when loaded
    /// from a file, else of [`TrafficDistribution::to_bytes`], computed on first use.
    checksum: OnceLock<String>,
}

/// Default number of cached results.
pub const DEFAULT_CACHE_CAPACITY: usize = 100_000;

impl AccuracyService {
    /// The embedded default distribution, `synthetic-ann-arbor-v1`.
    pub fn embedded_default() -> Result<Self, DistributionError> {
        Ok(Self::new(synthetic::ann_arbor_v1()?))
    }

    /// Loads a distribution file written by `cmm-accuracy ingest`.
    pub fn load(path: &Path) -> Result<Self, DistributionError> {
        let bytes = std::fs::read(path).map_err(|source| DistributionError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let service = Self::new(TrafficDistribution::from_bytes(&bytes)?);
        // `from_bytes` verified the checksum line against the bytes it covers.
        if let Some((seal, _)) = file_seal(&bytes) {
            let _ = service.checksum.set(format!("{seal:016x}"));
        }
        Ok(service)
    }

    /// Wraps a distribution with default limits and cache size.
    pub fn new(distribution: TrafficDistribution) -> Self {
        Self {
            distribution,
            limits: PredictLimits::default(),
            cache: ResultCache::new(DEFAULT_CACHE_CAPACITY),
            threads: crate::parallelism::available(),
            checksum: OnceLock::new(),
        }
    }

    /// Replaces the cache capacity (clears the cache).
    pub fn with_cache_capacity(mut self, capacity: usize) -> Self {
        self.cache = ResultCache::new(capacity);
        self
    }

    /// Replaces the request limits.
    pub fn with_limits(mut self, limits: PredictLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Threads used per prediction (results do not depend on it).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    /// Threads used per prediction or map.
    pub fn threads(&self) -> usize {
        self.threads
    }

    pub fn distribution(&self) -> &TrafficDistribution {
        &self.distribution
    }

    /// FNV-1a 64 of the distribution file (16 lowercase hex digits), as its checksum line
    /// states it; for a distribution not loaded from a file, of the file it would be written
    /// as (serialised once, on the first call). `unknown` if it cannot be serialised.
    pub fn checksum(&self) -> &str {
        self.checksum.get_or_init(|| {
            let bytes = self.distribution.to_bytes().unwrap_or_default();
            file_seal(&bytes).map_or_else(|| "unknown".into(), |(seal, _)| format!("{seal:016x}"))
        })
    }

    pub fn limits(&self) -> &PredictLimits {
        &self.limits
    }

    /// Current cache counters.
    pub fn cache_stats(&self) -> CacheStats {
        self.cache.stats()
    }

    /// Validates latitude, longitude and coverage.
    pub fn check_location(&self, lat: f64, lon: f64) -> Result<(), QueryError> {
        if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
            return Err(QueryError::InvalidLatitude(lat));
        }
        if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
            return Err(QueryError::InvalidLongitude(lon));
        }
        let coverage = self.distribution.metadata.coverage;
        if !coverage.contains(lat, lon) {
            return Err(QueryError::OutsideCoverage { lat, lon, coverage });
        }
        Ok(())
    }

    /// Parses an RFC 3339 time with offset into the distribution's hour-of-week bin.
    pub fn time_bin(&self, time: &str) -> Result<TimeBinInfo, QueryError> {
        let t: DateTime<FixedOffset> = DateTime::parse_from_rfc3339(time.trim())
            .map_err(|e| QueryError::InvalidTime(format!("{time:?}: {e}")))?;
        let local = t.with_timezone(&self.distribution.time_zone);
        let bin = hour_of_week_bin(&local);
        Ok(TimeBinInfo {
            hour_of_week: bin as u16,
            weekday: WEEKDAYS[bin / 24].to_string(),
            local_hour: local.hour() as u8,
            time_zone: self.distribution.metadata.time_zone.clone(),
        })
    }

    /// Validates a whole query without computing; returns its time bin.
    pub fn validate(&self, query: &AccuracyQuery) -> Result<TimeBinInfo, QueryError> {
        self.check_location(query.lat, query.lon)?;
        let bin = self.time_bin(&query.time)?;
        query.params.validate(&self.limits)?;
        if let Some(n) = query.n {
            if n > self.limits.max_n {
                return Err(QueryError::NTooLarge {
                    n,
                    limit: self.limits.max_n,
                });
            }
        }
        Ok(bin)
    }

    fn cache_key(&self, query: &AccuracyQuery) -> Result<(CacheKey, TimeBinInfo), QueryError> {
        let bin = self.validate(query)?;
        let p = &query.params;
        let key = CacheKey {
            lat_e5: quantise(query.lat, 1e5),
            lon_e5: quantise(query.lon, 1e5),
            hour_of_week: bin.hour_of_week,
            n: query.n,
            radius_mm: quantise(p.radius_m, 1e3),
            sigma2_um2: quantise(p.sigma2_m2, 1e6),
            half_width_mm: quantise(p.half_width_m, 1e3),
            penetration_e6: quantise(p.penetration, 1e6),
            k: p.k,
            cap_mm: quantise(p.cap_m, 1e3),
            seed: p.seed,
            estimator: p.estimator,
            lateral_mm: quantise(p.lateral_std_m, 1e3),
            target_e6: quantise(p.target_rel_stderr, 1e6),
        };
        Ok((key, bin))
    }

    /// The cached answer, if any (validates the query; counts a hit only when found, so a
    /// following [`AccuracyService::predict`] counts the miss). Cheap: no computation.
    pub fn cached(&self, query: &AccuracyQuery) -> Result<Option<Arc<AccuracyResult>>, QueryError> {
        let (key, _) = self.cache_key(query)?;
        Ok(self.cache.lookup(&key))
    }

    /// The admission cost of an uncached query, vehicle-draws (see [`super::cost`]).
    fn query_cost(&self, query: &AccuracyQuery, bin: &TimeBinInfo) -> u64 {
        let table = &self.distribution.hour_of_week[usize::from(bin.hour_of_week)];
        let n = n_bound(table, query.n, query.params.penetration, self.limits.max_n);
        prediction_cost(&query.params, n)
    }

    /// Validates a query and refuses it with [`QueryError::TooExpensive`] when its cost is
    /// over the budget. Cheap: one pass over the time bin's cells, no draw.
    pub fn admit(&self, query: &AccuracyQuery) -> Result<(), QueryError> {
        let bin = self.validate(query)?;
        let cost = self.query_cost(query, &bin);
        admit(
            RequestShape::Single,
            cost,
            cost,
            query.params.k,
            self.limits.max_cost,
        )
    }

    /// Answers a query, from the cache when the quantised inputs were seen before. `cancel`
    /// is checked between draws. Admission ([`AccuracyService::admit`]) is the caller's.
    pub fn predict(
        &self,
        query: &AccuracyQuery,
        cancel: &CancelToken,
    ) -> Result<Arc<AccuracyResult>, QueryError> {
        let (key, bin) = self.cache_key(query)?;
        self.cache.get_or_compute(&key, cancel, || {
            let table = &self.distribution.hour_of_week[usize::from(bin.hour_of_week)];
            Ok(Arc::new(self.compute(
                table,
                query.lat,
                query.lon,
                query.n,
                &query.params,
                bin,
                self.threads,
                cancel,
            )?))
        })
    }

    /// A batch: every query is validated and its cost estimated first (cached ones cost
    /// nothing); a batch over the budget is refused whole with
    /// [`QueryError::TooExpensive`]. Then each query is answered in order, or gets its
    /// own error. Cancellation stops the whole batch with `Err(Cancelled)`.
    pub fn predict_batch(
        &self,
        queries: Vec<Result<AccuracyQuery, QueryError>>,
        cancel: &CancelToken,
    ) -> Result<Vec<Result<Arc<AccuracyResult>, QueryError>>, QueryError> {
        if queries.len() > self.limits.max_batch {
            return Err(QueryError::BatchTooLarge {
                count: queries.len(),
                limit: self.limits.max_batch,
            });
        }
        let (mut cost, mut uncached, mut max_k, mut per_query) = (0u64, 0u64, 1u32, 0u64);
        for query in queries.iter().flatten() {
            if let Ok((key, bin)) = self.cache_key(query) {
                if self.cache.contains(&key) {
                    continue;
                }
                let c = self.query_cost(query, &bin);
                cost = cost.saturating_add(c);
                uncached += 1;
                if c > per_query {
                    (per_query, max_k) = (c, query.params.k);
                }
            }
        }
        admit(
            RequestShape::Batch { queries: uncached },
            cost,
            per_query,
            max_k,
            self.limits.max_cost,
        )?;
        let mut answers = Vec::with_capacity(queries.len());
        for query in queries {
            cancel.check()?;
            let answer = match query {
                Ok(query) => self.predict(&query, cancel),
                Err(err) => Err(err),
            };
            if let Err(QueryError::Cancelled) = answer {
                return Err(QueryError::Cancelled);
            }
            answers.push(answer);
        }
        Ok(answers)
    }

    /// Uncached prediction in any time bin (hour-of-week or month-hour table).
    #[allow(clippy::too_many_arguments)]
    pub fn compute(
        &self,
        table: &TimeBin,
        lat: f64,
        lon: f64,
        n: Option<u64>,
        params: &PredictParams,
        time_bin: TimeBinInfo,
        threads: usize,
        cancel: &CancelToken,
    ) -> Result<AccuracyResult, QueryError> {
        let (east, north) = self.distribution.grid.to_local(lat, lon);
        let hood = neighbourhood(&self.distribution, table, east, north, params.radius_m);
        let (n_vehicles, n_source) = match n {
            Some(n) => (n, "query"),
            None => match derived_n(
                hood.equipped_in_range,
                params.penetration,
                self.limits.max_n,
            ) {
                (n, true) => (n, "distribution_capped"),
                (n, false) => (n, "distribution"),
            },
        };
        let stats = draw_errors(
            &hood.heading_pmf,
            n_vehicles as usize,
            params,
            threads,
            cancel,
        )?;
        Ok(AccuracyResult {
            rms_m: stats.rms_m,
            std_m: stats.std_m,
            p50_m: stats.p50_m,
            p95_m: stats.p95_m,
            rms_stderr_m: stats.rms_stderr_m,
            unobservable_fraction: stats.unobservable_fraction,
            infeasible_fraction: stats.infeasible_fraction,
            unobservable: stats.unobservable,
            estimator: params.estimator,
            draws: stats.draws,
            observable_draws: stats.observable_draws,
            n_vehicles,
            n_source,
            equipped_in_range: hood.equipped_in_range,
            params: *params,
            time_bin,
            distribution: self.distribution.metadata.name.clone(),
        })
    }
}

/// Weekday names, Monday first.
pub const WEEKDAYS: [&str; 7] = [
    "Monday",
    "Tuesday",
    "Wednesday",
    "Thursday",
    "Friday",
    "Saturday",
    "Sunday",
];

#[cfg(test)]
mod tests {
    use super::*;

    fn never() -> CancelToken {
        CancelToken::never()
    }

    fn query(n: Option<u64>, seed: u64, k: u32) -> AccuracyQuery {
        AccuracyQuery {
            lat: 42.2808,
            lon: -83.7430,
            time: "2013-04-15T03:30:00-04:00".into(),
            n,
            params: PredictParams {
                k,
                seed,
                ..PredictParams::default()
            },
        }
    }

    #[test]
    fn cache_is_bounded_and_evicts() {
        let service = AccuracyService::embedded_default()
            .unwrap()
            .with_cache_capacity(8);
        for seed in 0..20 {
            service.predict(&query(Some(5), seed, 4), &never()).unwrap();
        }
        let stats = service.cache_stats();
        assert!(stats.entries <= 8, "{stats:?}");
        assert!(stats.evictions >= 12, "{stats:?}");
        assert_eq!(stats.misses, 20);
        // Quantisation: 1e-6° away is the same key.
        let mut q = query(Some(5), 19, 4);
        q.lat += 1e-6;
        let hit_before = service.cache_stats().hits;
        service.predict(&q, &never()).unwrap();
        assert_eq!(service.cache_stats().hits, hit_before + 1);
    }

    #[test]
    fn eviction_keeps_the_entries_in_use() {
        let service = AccuracyService::embedded_default()
            .unwrap()
            .with_cache_capacity(8);
        let hot: Vec<AccuracyQuery> = (0..4).map(|seed| query(Some(5), seed, 4)).collect();
        for seed in 0..8 {
            service.predict(&query(Some(5), seed, 4), &never()).unwrap();
        }
        // Twelve one-off queries, the hot four used between each: only older entries go.
        for seed in 100..112 {
            for q in &hot {
                assert!(service.cached(q).unwrap().is_some(), "hot entry evicted");
            }
            service.predict(&query(Some(5), seed, 4), &never()).unwrap();
        }
        let stats = service.cache_stats();
        assert!(stats.entries <= 8, "{stats:?}");
        assert_eq!(stats.evictions, 12, "{stats:?}");
        // Scan resistance: unused, the hot set still outlives a stream of one-off queries
        // twice the capacity (a plain LRU would have dropped it after 8).
        for seed in 200..216 {
            service.predict(&query(Some(5), seed, 4), &never()).unwrap();
        }
        assert!(hot.iter().all(|q| service.cached(q).unwrap().is_some()));
        // A new working set as large as the cache, each entry used twice, displaces the old one.
        let new_hot: Vec<AccuracyQuery> = (300..308).map(|seed| query(Some(5), seed, 4)).collect();
        for _ in 0..4 {
            for q in &new_hot {
                service.predict(q, &never()).unwrap();
                service.cached(q).unwrap();
            }
        }
        let old_left = hot
            .iter()
            .filter(|q| service.cached(q).unwrap().is_some())
            .count();
        let new_kept = new_hot
            .iter()
            .filter(|q| service.cached(q).unwrap().is_some())
            .count();
        assert_eq!((old_left, new_kept), (0, 8));
    }

    #[test]
    fn concurrent_predictions_of_one_query_count_one_miss() {
        const THREADS: u64 = 6;
        let service = AccuracyService::embedded_default().unwrap();
        let q = query(Some(40), 3, 300);
        let start = std::sync::Barrier::new(THREADS as usize);
        std::thread::scope(|scope| {
            for _ in 0..THREADS {
                scope.spawn(|| {
                    start.wait();
                    service.predict(&q, &never()).unwrap();
                });
            }
        });
        let stats = service.cache_stats();
        assert_eq!(
            (stats.misses, stats.hits, stats.entries),
            (1, THREADS - 1, 1)
        );
    }

    /// The paper's eq. 24 over all K draws.
    fn linearized(n: Option<u64>, seed: u64, k: u32) -> AccuracyQuery {
        let mut q = query(n, seed, k);
        q.params.estimator = Estimator::Linearized;
        q.params.target_rel_stderr = 0.0;
        q
    }

    #[test]
    fn heavy_tailed_regime_is_stable_across_seeds() {
        // Few vehicles: many draws are unbounded or above the cap. Capping keeps rms_m and
        // the unobservable fraction stable from seed to seed.
        let service = AccuracyService::embedded_default().unwrap();
        let runs: Vec<Arc<AccuracyResult>> = (1..=4)
            .map(|seed| {
                service
                    .predict(&linearized(Some(8), seed, 1500), &never())
                    .unwrap()
            })
            .collect();
        let rms: Vec<f64> = runs.iter().map(|a| a.rms_m.unwrap()).collect();
        let unobs: Vec<f64> = runs.iter().map(|a| a.unobservable_fraction).collect();
        let mean = rms.iter().sum::<f64>() / 4.0;
        for (r, u) in rms.iter().zip(&unobs) {
            assert!((r / mean - 1.0).abs() < 0.06, "{rms:?}");
            assert!((u - unobs[0]).abs() < 0.06, "{unobs:?}");
        }
        assert!(
            unobs[0] > 0.05,
            "the regime should be heavy-tailed: {unobs:?}"
        );
    }
}
