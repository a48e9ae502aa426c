//! `GET /metrics` (issue 11): the app is driven in-process with a known list of requests,
//! then scraped; the Prometheus text is parsed line by line and every count is compared with
//! the number of requests of each kind that the test sent.

mod http_support;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::http::StatusCode;
use axum::Router;
use cmm_accuracy::api::state::{AppState, Limits};
use cmm_accuracy::traffic::AccuracyService;
use http_support::*;

/// One sample line: metric name and labels (sorted) → value.
type Samples = BTreeMap<(String, Vec<(String, String)>), f64>;

/// Parses the text exposition format (the subset the exporter writes: no escaped quotes in
/// our label values, no timestamps).
fn parse(text: &str) -> Samples {
    let mut samples = Samples::new();
    for line in text.lines() {
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (series, value) = line.rsplit_once(' ').expect("`series value`");
        let value: f64 = match value {
            "+Inf" => f64::INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("value of {line:?}")),
        };
        let (name, labels) = match series.split_once('{') {
            None => (series.to_string(), Vec::new()),
            Some((name, rest)) => {
                let body = rest.strip_suffix('}').expect("closing brace");
                let mut labels: Vec<(String, String)> = body
                    .split("\",")
                    .map(|pair| {
                        let (k, v) = pair.split_once("=\"").expect("label=\"value\"");
                        (k.to_string(), v.trim_end_matches('"').to_string())
                    })
                    .collect();
                labels.sort();
                (name.to_string(), labels)
            }
        };
        assert!(
            samples.insert((name, labels), value).is_none(),
            "duplicate series: {line}"
        );
    }
    samples
}

/// The value of one series, `None` when absent.
fn value(samples: &Samples, name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    let mut labels: Vec<(String, String)> = labels
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    labels.sort();
    samples.get(&(name.to_string(), labels)).copied()
}

fn requests(samples: &Samples, route: &str, method: &str, status: &str) -> Option<f64> {
    value(
        samples,
        "cmm_http_requests_total",
        &[("route", route), ("method", method), ("status", status)],
    )
}

/// Scrapes `app`, checks the content type, parses the body.
async fn scrape(app: &Router) -> Samples {
    let reply = get(app, "/metrics").await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(
        reply.headers.get("content-type").unwrap(),
        "text/plain; version=0.0.4; charset=utf-8"
    );
    parse(&reply.text)
}

/// The checksum line of a distribution file, read as text: the hex after `fnv1a64 ` on the
/// last line.
fn checksum_line(bytes: &[u8]) -> String {
    let text = std::str::from_utf8(&bytes[bytes.len() - 25..]).unwrap();
    text.strip_prefix("fnv1a64 ")
        .unwrap()
        .trim_end()
        .to_string()
}

const LIGHT: &str =
    "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T03:30:00-04:00&n=12&k=50&seed=7&estimator=linearized";
/// Runs for seconds when not stopped (see `http_cancellation`).
const HEAVY: &str =
    "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00Z&n=20000&k=5000&target_rel_stderr=0";

#[tokio::test]
async fn every_count_matches_the_requests_made() {
    // Fresh cache (exact hit and miss counts), 2 permits, a 300 ms timeout, no budget.
    let state = budgeted_state(300, 32 * 1024 * 1024, 2, u64::MAX);
    let app = cmm_accuracy::api::router(state.clone());

    for _ in 0..3 {
        assert_eq!(get(&app, "/healthz").await.status, StatusCode::OK);
    }
    // One miss, then one hit.
    for _ in 0..2 {
        assert_eq!(get(&app, LIGHT).await.status, StatusCode::OK);
    }
    get(&app, "/no/such/route")
        .await
        .assert_error(StatusCode::NOT_FOUND, "not_found");
    get(&app, "/no/such/route?twice=1")
        .await
        .assert_error(StatusCode::NOT_FOUND, "not_found");
    // A miss that times out (and is cancelled).
    get(&app, HEAVY)
        .await
        .assert_error(StatusCode::SERVICE_UNAVAILABLE, "request_timeout");
    let since = Instant::now();
    while state.pool.available() < 2 {
        assert!(
            since.elapsed() < Duration::from_secs(10),
            "permit not freed"
        );
        tokio::time::sleep(Duration::from_millis(1)).await;
    }

    // Both permits held: the pool gauges show it, and an uncached query is shed.
    let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
    let release_rx = Arc::new(std::sync::Mutex::new(release_rx));
    let mut blockers = Vec::new();
    for _ in 0..2 {
        let (pool, rx) = (state.pool.clone(), Arc::clone(&release_rx));
        blockers.push(tokio::spawn(async move {
            pool.run(move || rx.lock().unwrap().recv()).await
        }));
    }
    while state.pool.snapshot(Duration::ZERO).running < 2 {
        assert!(
            since.elapsed() < Duration::from_secs(10),
            "blockers not running"
        );
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let busy = scrape(&app).await;
    assert_eq!(value(&busy, "cmm_pool_permits_in_use", &[]), Some(2.0));
    assert_eq!(value(&busy, "cmm_pool_running", &[]), Some(2.0));
    assert_eq!(value(&busy, "cmm_pool_queue_depth", &[]), Some(0.0));
    get(&app, &LIGHT.replace("seed=7", "seed=8"))
        .await
        .assert_error(StatusCode::SERVICE_UNAVAILABLE, "overloaded");
    for _ in 0..2 {
        release_tx.send(()).unwrap();
    }
    for blocker in blockers {
        blocker.await.unwrap().unwrap().unwrap();
    }

    let m = scrape(&app).await;
    assert_eq!(requests(&m, "/healthz", "GET", "200"), Some(3.0));
    assert_eq!(requests(&m, "/accuracy", "GET", "200"), Some(2.0));
    // The timed-out and the shed request.
    assert_eq!(requests(&m, "/accuracy", "GET", "503"), Some(2.0));
    // The 404 fallback is one label value, whatever the URI.
    assert_eq!(requests(&m, "unmatched", "GET", "404"), Some(2.0));
    // The scrape during the blocked phase; this scrape is counted after it is answered.
    assert_eq!(requests(&m, "/metrics", "GET", "200"), Some(1.0));
    let request_series = m
        .keys()
        .filter(|(name, _)| name == "cmm_http_requests_total")
        .count();
    assert_eq!(request_series, 5, "{m:#?}");

    // Latency histogram: one observation per request, cumulative buckets.
    let count = |route| {
        value(
            &m,
            "cmm_http_request_duration_seconds_count",
            &[("route", route)],
        )
    };
    assert_eq!(count("/healthz"), Some(3.0));
    assert_eq!(count("/accuracy"), Some(4.0));
    assert_eq!(count("unmatched"), Some(2.0));
    let buckets: Vec<(f64, f64)> = m
        .iter()
        .filter(|((name, labels), _)| {
            name == "cmm_http_request_duration_seconds_bucket"
                && labels.contains(&("route".into(), "/accuracy".into()))
        })
        .map(|((_, labels), v)| {
            let le = &labels.iter().find(|(k, _)| k == "le").unwrap().1;
            (
                if le == "+Inf" {
                    f64::INFINITY
                } else {
                    le.parse().unwrap()
                },
                *v,
            )
        })
        .collect();
    let mut sorted = buckets.clone();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    assert_eq!(sorted.last(), Some(&(f64::INFINITY, 4.0)));
    assert!(sorted.windows(2).all(|w| w[0].1 <= w[1].1), "{sorted:?}");
    // The timed-out request took at least the 300 ms timeout.
    let under_quarter_second = sorted.iter().find(|(le, _)| *le == 0.25).unwrap().1;
    assert!(under_quarter_second <= 3.0, "{sorted:?}");
    let sum = value(
        &m,
        "cmm_http_request_duration_seconds_sum",
        &[("route", "/accuracy")],
    );
    assert!(sum.unwrap() >= 0.3, "{sum:?}");

    assert_eq!(value(&m, "cmm_requests_timed_out_total", &[]), Some(1.0));
    assert_eq!(value(&m, "cmm_requests_shed_total", &[]), Some(1.0));
    assert_eq!(
        value(&m, "cmm_requests_too_expensive_total", &[]),
        Some(0.0)
    );
    assert_eq!(value(&m, "cmm_pool_jobs_cancelled_total", &[]), Some(1.0));
    assert_eq!(value(&m, "cmm_pool_capacity", &[]), Some(2.0));
    assert_eq!(value(&m, "cmm_pool_permits_in_use", &[]), Some(0.0));
    assert_eq!(value(&m, "cmm_pool_running", &[]), Some(0.0));

    // LIGHT: a miss then a hit; HEAVY: a miss that never completed; the shed query never
    // reached the cache.
    assert_eq!(value(&m, "cmm_cache_misses_total", &[]), Some(2.0));
    assert_eq!(value(&m, "cmm_cache_hits_total", &[]), Some(1.0));
    assert_eq!(value(&m, "cmm_cache_entries", &[]), Some(1.0));
    assert_eq!(value(&m, "cmm_cache_evictions_total", &[]), Some(0.0));
    assert_eq!(value(&m, "cmm_cache_capacity", &[]), Some(100_000.0));

    let embedded = AccuracyService::embedded_default().unwrap();
    let file = embedded.distribution().to_bytes().unwrap();
    let name = &embedded.distribution().metadata.name;
    assert_eq!(name, "synthetic-ann-arbor-v1");
    assert_eq!(
        value(
            &m,
            "cmm_distribution_info",
            &[("name", name), ("checksum", &checksum_line(&file))]
        ),
        Some(1.0),
        "{m:#?}"
    );
    assert_eq!(
        value(
            &m,
            "cmm_build_info",
            &[("version", env!("CARGO_PKG_VERSION"))]
        ),
        Some(1.0)
    );
}

/// Each app has its own recorder: two apps in one process (as in every test binary) count
/// only their own requests, whichever order they run in.
#[tokio::test]
async fn two_apps_in_one_process_count_separately() {
    let a = cmm_accuracy::api::router(state(Limits::default(), 4));
    let b = cmm_accuracy::api::router(state(Limits::default(), 4));
    for _ in 0..2 {
        get(&a, "/healthz").await;
    }
    get(&b, "/healthz").await;
    get(&b, "/readyz").await;
    let (ma, mb) = (scrape(&a).await, scrape(&b).await);
    assert_eq!(requests(&ma, "/healthz", "GET", "200"), Some(2.0));
    assert_eq!(requests(&ma, "/readyz", "GET", "200"), None);
    assert_eq!(requests(&mb, "/healthz", "GET", "200"), Some(1.0));
    assert_eq!(requests(&mb, "/readyz", "GET", "200"), Some(1.0));
}

/// A distribution loaded from a file reports the file's own checksum line.
#[tokio::test]
async fn the_info_metric_carries_the_loaded_files_checksum() {
    let bytes = AccuracyService::embedded_default()
        .unwrap()
        .distribution()
        .to_bytes()
        .unwrap();
    let path = std::env::temp_dir().join(format!("cmm-metrics-{}.ctd", std::process::id()));
    std::fs::write(&path, &bytes).unwrap();
    let loaded = AccuracyService::load(&path);
    std::fs::remove_file(&path).unwrap();
    let state = AppState::new(Limits::default(), 2, Some(Arc::new(loaded.unwrap())));
    let m = scrape(&cmm_accuracy::api::router(state)).await;
    let info: Vec<_> = m
        .iter()
        .filter(|((name, _), _)| name == "cmm_distribution_info")
        .collect();
    assert_eq!(info.len(), 1);
    let ((_, labels), v) = info[0];
    assert_eq!(*v, 1.0);
    assert!(
        labels.contains(&("checksum".into(), checksum_line(&bytes))),
        "{labels:?}"
    );
}

/// Without a distribution the cache and distribution metrics are absent, the rest is there.
#[tokio::test]
async fn without_a_distribution_only_the_service_metrics_are_reported() {
    let app = cmm_accuracy::api::router(AppState::new(Limits::default(), 3, None));
    let m = scrape(&app).await;
    assert_eq!(value(&m, "cmm_pool_capacity", &[]), Some(3.0));
    assert_eq!(value(&m, "cmm_cache_entries", &[]), None);
    assert!(!m.keys().any(|(name, _)| name == "cmm_distribution_info"));
}
