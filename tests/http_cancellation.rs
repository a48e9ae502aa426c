//! Cancellation (issue 10, item 2): work whose request timed out, or whose client went
//! away, stops within 100 ms and frees its pool permit, so the next request is served.
//!
//! The tests here measure latency, so they run one at a time (a shared lock): each
//! expensive request then has the two cores to itself, as in production, instead of
//! competing with another one.

mod http_support;

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use cmm_accuracy::api::state::AppState;
use http_support::*;
use serde_json::json;

/// The request of issue 10 that held both cores for about 65 CPU-hours.
const HOSTILE_MAP: &str =
    "/accuracy/map?penetration=1e-12&time=2013-04-15T08:30:00Z&cell_m=100&k=5000&format=geojson";

static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// State with `pool_capacity` permits, the given request timeout and no admission budget
/// (so the hostile requests run until they are cancelled).
fn unbudgeted(timeout_ms: u64, pool_capacity: usize) -> AppState {
    budgeted_state(timeout_ms, 32 * 1024 * 1024, pool_capacity, u64::MAX)
}

/// Waits until every pool permit is free again; returns how long that took.
async fn permits_freed(state: &AppState, capacity: usize) -> Duration {
    let since = Instant::now();
    while state.pool.available() < capacity {
        assert!(
            since.elapsed() < Duration::from_secs(10),
            "permit never freed"
        );
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    since.elapsed()
}

/// Every expensive endpoint, with a request that runs for seconds (tens of seconds in a test
/// build) when it is not stopped.
fn expensive_requests() -> Vec<(Method, String, Option<String>)> {
    // `target_rel_stderr = 0`: all 5 000 draws, so that the adaptive K cannot finish the
    // request early (with the default 0.05 the weighted draws at N = 20 000 stop after
    // about 128 draws, under a second).
    let heavy_query = json!({"lat": 42.2808, "lon": -83.7430, "time": "2013-04-15T08:30:00-04:00",
                             "n": 20000, "k": 5000, "target_rel_stderr": 0});
    vec![
        (Method::GET, HOSTILE_MAP.to_string(), None),
        (
            Method::GET,
            "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00Z&n=20000&k=5000&target_rel_stderr=0"
                .into(),
            None,
        ),
        (
            Method::POST,
            "/accuracy".into(),
            Some(json!({"queries": [heavy_query, heavy_query]}).to_string()),
        ),
        (
            Method::POST,
            "/theory/expected-error".into(),
            Some(
                json!({"roads": {"kind": "uniform"}, "n": 10000, "sigma": 0.5, "samples": 2000})
                    .to_string(),
            ),
        ),
    ]
}

fn request(method: &Method, uri: &str, body: &Option<String>) -> Request<Body> {
    let builder = Request::builder().method(method.clone()).uri(uri);
    match body {
        Some(body) => builder
            .header("content-type", "application/json")
            .body(Body::from(body.clone()))
            .unwrap(),
        None => builder.body(Body::empty()).unwrap(),
    }
}

/// Before: the 503 came at the deadline but the work ran on, holding its permit (the
/// hostile map for about 65 CPU-hours), so the next request got 503 `overloaded`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn timed_out_work_stops_within_100_ms_and_frees_its_permit() {
    for (method, uri, body) in expensive_requests() {
        let _one = ONE_AT_A_TIME.lock().await;
        let state = unbudgeted(300, 1);
        let app = cmm_accuracy::api::router(state.clone());
        let started = Instant::now();
        let reply = send_request(&app, request(&method, &uri, &body)).await;
        reply.assert_error(StatusCode::SERVICE_UNAVAILABLE, "request_timeout");
        assert!(started.elapsed() < Duration::from_secs(5), "{uri}");
        let freed = permits_freed(&state, 1).await;
        eprintln!("timeout: {method} {uri}: permit freed {freed:?} after the 503");
        assert!(
            freed < Duration::from_millis(100),
            "{uri}: freed after {freed:?}"
        );
        // The next request is admitted and answered.
        let next = get(
            &app,
            "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00Z&k=8",
        )
        .await;
        assert_eq!(next.status, StatusCode::OK, "{uri}: {}", next.text);
        assert_eq!(state.counters.snapshot().cancelled_jobs, 1, "{uri}");
        assert_eq!(state.counters.snapshot().timed_out, 1, "{uri}");
    }
}

/// A client that disconnects drops the request future; its work stops the same way.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn work_of_a_disconnected_client_stops_within_100_ms() {
    for (method, uri, body) in expensive_requests() {
        let _one = ONE_AT_A_TIME.lock().await;
        let state = unbudgeted(60_000, 1);
        let app = cmm_accuracy::api::router(state.clone());
        let call = send_request(&app, request(&method, &uri, &body));
        assert!(
            tokio::time::timeout(Duration::from_millis(300), call)
                .await
                .is_err(),
            "{uri} should still be running"
        );
        let freed = permits_freed(&state, 1).await;
        eprintln!("disconnect: {method} {uri}: permit freed {freed:?} after the drop");
        assert!(
            freed < Duration::from_millis(100),
            "{uri}: freed after {freed:?}"
        );
        assert_eq!(state.counters.snapshot().cancelled_jobs, 1, "{uri}");
    }
}
