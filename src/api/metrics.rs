//! `GET /metrics`: the service's numbers in the Prometheus text exposition format.
//!
//! Recorded through the `metrics` facade into a `metrics-exporter-prometheus` recorder that
//! belongs to one [`AppState`] (built with `PrometheusBuilder::build_recorder`, never
//! installed as the process-global recorder). Every recording runs inside
//! [`metrics::with_local_recorder`], so several apps in one process (the tests build dozens)
//! each count only their own requests.
//!
//! Two kinds of numbers:
//! - per request, recorded by the [`track`] middleware: `cmm_http_requests_total` by route
//!   (the matched route template, `unmatched` for the 404 fallback, so the label set stays
//!   bounded whatever URIs clients send), method and status, and the latency histogram
//!   `cmm_http_request_duration_seconds` by route;
//! - at scrape time, copied from the state the service already keeps (the same numbers as
//!   `/stats` and `/accuracy/cache`): pool gauges, the operational counters, the result
//!   cache, the distribution's info metric and the build info.
//!
//! The README's "Metrics" section lists every metric.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{header, HeaderValue};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use metrics::{counter, describe_counter, describe_gauge, describe_histogram, gauge, Unit};
use metrics_exporter_prometheus::{
    Matcher, PrometheusBuilder, PrometheusHandle, PrometheusRecorder,
};

use super::state::AppState;

/// Requests served, by route, method and status.
pub const REQUESTS: &str = "cmm_http_requests_total";
/// Request latency, seconds, by route.
pub const DURATION: &str = "cmm_http_request_duration_seconds";

/// Upper bounds of the latency histogram's buckets, seconds: from a cached `/accuracy` answer
/// (well under 1 ms) to the default request timeout (30 s).
pub const LATENCY_BUCKETS_S: [f64; 14] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0, 30.0,
];

/// Requests between two drains of the latency samples into their buckets. The exporter keeps
/// each sample until a drain (a scrape drains too), so this bounds its memory when nobody
/// scrapes: at most this many samples per route.
const UPKEEP_EVERY: u64 = 1024;

/// The `Content-Type` of the text exposition format, version 0.0.4.
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// One app's recorder and its handle.
#[derive(Debug)]
pub struct Metrics {
    recorder: PrometheusRecorder,
    handle: PrometheusHandle,
    recorded: AtomicU64,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    /// A fresh recorder with the latency buckets and every metric's description.
    pub fn new() -> Self {
        let recorder = PrometheusBuilder::new()
            .set_buckets_for_metric(Matcher::Full(DURATION.into()), &LATENCY_BUCKETS_S)
            // A non-empty constant list: the builder cannot refuse it.
            .expect("latency buckets")
            .build_recorder();
        let handle = recorder.handle();
        let metrics = Self {
            recorder,
            handle,
            recorded: AtomicU64::new(0),
        };
        metrics.with(describe_all);
        metrics
    }

    /// Runs `f` with this app's recorder as the `metrics` macros' target.
    fn with<T>(&self, f: impl FnOnce() -> T) -> T {
        metrics::with_local_recorder(&self.recorder, f)
    }

    /// Counts one answered request.
    pub fn record_request(&self, route: &str, method: &str, status: u16, seconds: f64) {
        self.with(|| {
            let route = route.to_owned();
            counter!(REQUESTS, "route" => route.clone(), "method" => method.to_owned(), "status" => status.to_string())
                .increment(1);
            metrics::histogram!(DURATION, "route" => route).record(seconds);
        });
        if self.recorded.fetch_add(1, Ordering::Relaxed) % UPKEEP_EVERY == UPKEEP_EVERY - 1 {
            self.handle.run_upkeep();
        }
    }

    /// The exposition text, after copying the state's current numbers into the recorder.
    pub fn render(&self, state: &AppState) -> String {
        self.with(|| publish_state(state));
        self.handle.render()
    }
}

fn describe_all() {
    describe_counter!(
        REQUESTS,
        "Requests answered, by route template, method and status"
    );
    describe_histogram!(
        DURATION,
        Unit::Seconds,
        "Time from the request's arrival to its response, by route template"
    );
    let gauges = [
        (
            "cmm_pool_capacity",
            "Compute jobs admitted at once at most (threads plus queue)",
        ),
        ("cmm_pool_threads", "Blocking threads of the compute pool"),
        (
            "cmm_pool_permits_in_use",
            "Compute jobs admitted now (running or queued)",
        ),
        ("cmm_pool_running", "Compute jobs running on a thread"),
        (
            "cmm_pool_queue_depth",
            "Compute jobs admitted and waiting for a thread",
        ),
        (
            "cmm_pool_stuck",
            "Running compute jobs older than the stuck threshold",
        ),
        ("cmm_connections_open", "Connections open now"),
        ("cmm_cache_entries", "Answers in the /accuracy result cache"),
        ("cmm_cache_capacity", "Most answers the result cache holds"),
        (
            "cmm_distribution_info",
            "The loaded traffic distribution (always 1; name and checksum as labels)",
        ),
        (
            "cmm_build_info",
            "The running build (always 1; version as label)",
        ),
    ];
    for (name, help) in gauges {
        describe_gauge!(name, help);
    }
    let counters = [
        (
            "cmm_requests_shed_total",
            "Requests shed with 503 overloaded (every pool permit taken)",
        ),
        (
            "cmm_requests_timed_out_total",
            "Requests answered 503 request_timeout",
        ),
        (
            "cmm_requests_too_expensive_total",
            "Requests refused with 422 too_expensive",
        ),
        (
            "cmm_requests_cut_at_shutdown_total",
            "Requests cut with 503 shutting_down at the end of the grace period",
        ),
        (
            "cmm_pool_jobs_cancelled_total",
            "Compute jobs stopped by their cancellation token",
        ),
        (
            "cmm_pool_jobs_panicked_total",
            "Compute jobs that panicked (500)",
        ),
        ("cmm_connections_accepted_total", "Connections accepted"),
        (
            "cmm_connections_refused_total",
            "Connections refused with 503 too_many_connections",
        ),
        (
            "cmm_connections_evicted_total",
            "Idle connections closed to make room at the cap",
        ),
        (
            "cmm_connections_header_timeouts_total",
            "Connections closed because a request head did not arrive in time",
        ),
        (
            "cmm_connections_idle_closed_total",
            "Keep-alive connections closed after the idle timeout",
        ),
        (
            "cmm_cache_hits_total",
            "Result-cache lookups answered from the cache",
        ),
        (
            "cmm_cache_misses_total",
            "Result-cache lookups that computed the answer",
        ),
        (
            "cmm_cache_evictions_total",
            "Answers evicted from the result cache to stay within its bound",
        ),
    ];
    for (name, help) in counters {
        describe_counter!(name, help);
    }
}

/// Copies the pool, counters, cache and distribution into the current recorder.
fn publish_state(state: &AppState) {
    let set = |name: &'static str, value: u64| gauge!(name).set(value as f64);
    let pool = state.pool.snapshot(state.stuck_after);
    set("cmm_pool_capacity", pool.capacity as u64);
    set("cmm_pool_threads", pool.threads as u64);
    set(
        "cmm_pool_permits_in_use",
        pool.capacity.saturating_sub(pool.available) as u64,
    );
    set("cmm_pool_running", pool.running as u64);
    set("cmm_pool_queue_depth", pool.queued as u64);
    set("cmm_pool_stuck", pool.stuck as u64);

    let c = state.counters.snapshot();
    set("cmm_connections_open", c.connections_open);
    let totals = [
        ("cmm_requests_shed_total", c.shed),
        ("cmm_requests_timed_out_total", c.timed_out),
        ("cmm_requests_too_expensive_total", c.too_expensive),
        ("cmm_requests_cut_at_shutdown_total", c.cut_at_shutdown),
        ("cmm_pool_jobs_cancelled_total", c.cancelled_jobs),
        ("cmm_pool_jobs_panicked_total", c.panicked_jobs),
        ("cmm_connections_accepted_total", c.connections_accepted),
        ("cmm_connections_refused_total", c.connections_refused),
        ("cmm_connections_evicted_total", c.connections_evicted),
        ("cmm_connections_header_timeouts_total", c.header_timeouts),
        ("cmm_connections_idle_closed_total", c.idle_closed),
    ];
    for (name, value) in totals {
        counter!(name).absolute(value);
    }

    if let Some(traffic) = &state.traffic {
        let cache = traffic.cache_stats();
        set("cmm_cache_entries", cache.entries);
        set("cmm_cache_capacity", cache.capacity);
        counter!("cmm_cache_hits_total").absolute(cache.hits);
        counter!("cmm_cache_misses_total").absolute(cache.misses);
        counter!("cmm_cache_evictions_total").absolute(cache.evictions);
        gauge!(
            "cmm_distribution_info",
            "name" => traffic.distribution().metadata.name.clone(),
            "checksum" => traffic.checksum().to_owned(),
        )
        .set(1.0);
    }
    gauge!("cmm_build_info", "version" => env!("CARGO_PKG_VERSION")).set(1.0);
}

/// Middleware (outermost, so it sees the final status of every response, timeouts and
/// rewritten errors included): counts the request and records its latency.
pub async fn track(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_owned(), |p| p.as_str().to_owned());
    let method = req.method().as_str().to_owned();
    let response = next.run(req).await;
    state.metrics.record_request(
        &route,
        &method,
        response.status().as_u16(),
        started.elapsed().as_secs_f64(),
    );
    response
}

/// The route of this module.
pub fn routes() -> Router<AppState> {
    Router::new().route("/metrics", get(metrics_handler))
}

/// Prometheus metrics.
///
/// The text exposition format (version 0.0.4): requests by route and status, a latency
/// histogram by route, the compute pool, shed and timed-out requests, the result cache, the
/// loaded distribution (name and checksum) and the build. The README's "Metrics" section
/// lists every metric.
#[utoipa::path(get, path = "/metrics", tag = "ops", operation_id = "metrics",
    responses((status = 200, description = "Prometheus text format, version 0.0.4",
        content_type = "text/plain; version=0.0.4; charset=utf-8", body = String)))]
pub async fn metrics_handler(State(state): State<AppState>) -> Response {
    let text = state.metrics.render(&state);
    (
        [(header::CONTENT_TYPE, HeaderValue::from_static(CONTENT_TYPE))],
        text,
    )
        .into_response()
}
