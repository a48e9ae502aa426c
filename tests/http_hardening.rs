//! Hostile and expensive requests (issue 10, items 2, 8 and 9): admission control, readiness
//! under stuck work, rate-limited logs, and the protocol details (repeated and unknown
//! parameters, misleading messages, `Connection: close` on early errors). Cancellation is
//! timed in `http_cancellation.rs`.

mod http_support;

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use axum::http::{Method, StatusCode};
use cmm_accuracy::api::state::AppState;
use cmm_accuracy::traffic::cost::DEFAULT_MAX_COST;
use cmm_accuracy::traffic::map::{default_map_params, MapQuery, DEFAULT_MAP_CELL_M};
use cmm_accuracy::traffic::predict::PredictParams;
use cmm_accuracy::traffic::realised::Estimator;
use cmm_accuracy::traffic::service::WEEKDAYS;
use cmm_accuracy::traffic::AccuracyService;
use http_support::*;
use serde_json::json;

/// The request of issue 10 that held both cores for about 65 CPU-hours.
const HOSTILE_MAP: &str =
    "/accuracy/map?penetration=1e-12&time=2013-04-15T08:30:00Z&cell_m=100&k=5000&format=geojson";

/// State with the embedded distribution, `pool_capacity` permits, the given request timeout
/// and admission budget.
fn hardened(timeout_ms: u64, pool_capacity: usize, max_cost: u64) -> AppState {
    budgeted_state(timeout_ms, 32 * 1024 * 1024, pool_capacity, max_cost)
}

/// Before: the hostile map passed every limit. Now it is refused before any draw, and the
/// message's suggestions fit.
#[tokio::test]
async fn the_hostile_map_is_refused_with_what_would_fit() {
    let state = hardened(30_000, 2, DEFAULT_MAX_COST);
    let app = cmm_accuracy::api::router(state.clone());
    let started = Instant::now();
    let reply = get(&app, HOSTILE_MAP).await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "too_expensive");
    assert!(started.elapsed() < Duration::from_secs(2));
    // With the default (weighted) estimator no k or cell_m at that bbox fits: the message
    // says a smaller bbox would. The same map with eq. 24 gets a k and a cell_m that fit.
    let message = reply.json["error"]["message"].as_str().unwrap().to_string();
    assert!(message.contains("a smaller bbox would fit"), "{message}");
    let reply = get(&app, &format!("{HOSTILE_MAP}&estimator=linearized")).await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "too_expensive");
    let message = reply.json["error"]["message"].as_str().unwrap().to_string();
    let number_after = |key: &str| -> u64 {
        let rest = &message[message
            .find(key)
            .unwrap_or_else(|| panic!("{key}: {message}"))
            + key.len()..];
        rest.chars()
            .take_while(|c| c.is_ascii_digit())
            .collect::<String>()
            .parse()
            .unwrap()
    };
    let (k_max, cell_m_min) = (number_after("k <= "), number_after("cell_m >= "));
    let service = state.traffic.clone().unwrap();
    let plan = |k: u64, cell_m: f64| {
        service
            .plan_map(&MapQuery {
                time: "2013-04-15T08:30:00Z".into(),
                bbox: None,
                cell_m,
                params: PredictParams {
                    k: k as u32,
                    penetration: 1e-12,
                    estimator: Estimator::Linearized,
                    ..default_map_params()
                },
            })
            .unwrap()
            .cost
    };
    assert!(plan(5000, 100.0) > 1000 * DEFAULT_MAX_COST);
    assert!(plan(k_max, 100.0) <= DEFAULT_MAX_COST);
    assert!(plan(k_max + 1, 100.0) > DEFAULT_MAX_COST);
    assert!(plan(5000, cell_m_min as f64) <= DEFAULT_MAX_COST);
    assert!(plan(5000, cell_m_min as f64 - 1.0) > DEFAULT_MAX_COST);
    assert_eq!(state.counters.snapshot().too_expensive, 2);
    // Batches are priced as a whole.
    let heavy = json!({"lat": 42.2808, "lon": -83.7430, "time": "2013-04-15T08:30:00Z",
                       "n": 20000, "k": 5000, "estimator": "linearized"});
    let batch = json!({"queries": vec![heavy; 200]}).to_string();
    let reply = estimate_like(&app, "/accuracy", batch).await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "too_expensive");
    assert!(reply.text.contains("split the batch"), "{}", reply.text);
}

async fn estimate_like(app: &axum::Router, uri: &str, body: String) -> Reply {
    send(app, Method::POST, uri, Some("application/json"), body).await
}

/// The default budget admits every default query and the default whole-coverage map in
/// every hour of the week.
#[test]
fn the_default_budget_admits_every_default_query_and_map() {
    let service = AccuracyService::embedded_default().unwrap();
    let mut largest = (0, String::new());
    for hour in 0..168u32 {
        let time = format!("2013-04-{:02}T{:02}:30:00-04:00", 15 + hour / 24, hour % 24);
        let plan = service
            .plan_map(&MapQuery {
                time: time.clone(),
                bbox: None,
                cell_m: DEFAULT_MAP_CELL_M,
                params: default_map_params(),
            })
            .unwrap();
        assert_eq!(plan.time_bin.weekday, WEEKDAYS[(hour / 24) as usize]);
        assert!(plan.cost <= DEFAULT_MAX_COST, "{time}: {}", plan.cost);
        if plan.cost > largest.0 {
            largest = (plan.cost, time.clone());
        }
        let query = cmm_accuracy::traffic::AccuracyQuery {
            lat: 42.2808,
            lon: -83.7430,
            time,
            n: None,
            params: PredictParams::default(),
        };
        service.admit(&query).unwrap();
    }
    eprintln!(
        "largest default-map cost: {} vehicle-draws at {} (budget {DEFAULT_MAX_COST})",
        largest.0, largest.1
    );
    // When N is capped everywhere (penetration far below the fleet's: 20 000 vehicles in
    // every cell, denser than any real hour), the eq. 24 map still fits, and the default
    // (weighted) one, 6 vehicle-draws per vehicle, is refused at once rather than run for
    // minutes.
    let capped = |estimator| {
        service
            .plan_map(&MapQuery {
                time: "2013-04-15T08:30:00Z".into(),
                bbox: None,
                cell_m: DEFAULT_MAP_CELL_M,
                params: PredictParams {
                    penetration: 1e-9,
                    estimator,
                    ..default_map_params()
                },
            })
            .unwrap()
            .cost
    };
    assert!(capped(Estimator::Linearized) <= DEFAULT_MAX_COST);
    assert!(capped(Estimator::Weighted) > DEFAULT_MAX_COST);
}

/// A map is priced with each cell's own N: the N its prediction then uses, and the sum of
/// `K × draw_cost(N)` over its cells. Before, every cell was priced with the whole time
/// bin's N (about 5× too many vehicles downtown), and the weighted posterior's draw at the
/// adaptive cubature's cost, so no weighted whole-coverage map fitted the default budget.
#[test]
fn a_map_is_priced_with_each_cells_own_vehicle_count() {
    use cmm_accuracy::cancel::CancelToken;
    use cmm_accuracy::traffic::cost::{draw_cost, VehicleCount};
    let service = AccuracyService::embedded_default().unwrap();
    let query = |time: &str, cell_m: f64, estimator: Estimator| MapQuery {
        time: time.into(),
        bbox: None,
        cell_m,
        params: PredictParams {
            estimator,
            ..default_map_params()
        },
    };
    let rush = query("2013-04-15T08:30:00-04:00", 800.0, Estimator::Linearized);
    let plan = service.plan_map(&rush).unwrap();
    let map = service.map(&rush, &CancelToken::never()).unwrap();
    assert_eq!(plan.vehicles.len(), map.cells.len());
    let used: Vec<u64> = map.cells.iter().map(|c| c.n_vehicles).collect();
    assert_eq!(plan.vehicles, used);
    assert!(used.iter().any(|&n| n > 1_000) && used.iter().any(|&n| n < 100));
    let sum: u64 = used
        .iter()
        .map(|&n| u64::from(rush.params.k) * draw_cost(&rush.params, n))
        .sum();
    assert_eq!(plan.cost, sum);
    assert_eq!(
        cmm_accuracy::traffic::cost::prediction_cost(&rush.params, VehicleCount::Exact(2_000)),
        u64::from(rush.params.k) * 2_000
    );
    // The weighted whole-coverage map: admitted at every hour. At night most cells hold 3
    // to 50 vehicles and every draw takes the adaptive cubature, so the night map is priced
    // above the rush hour's, but within the budget (the draws' prediction tolerances, about
    // 0.9 ms per draw at N = 3 to 12).
    let weighted = |time: &str| {
        service
            .plan_map(&query(time, DEFAULT_MAP_CELL_M, Estimator::Weighted))
            .unwrap()
            .cost
    };
    let (morning, evening, night) = (
        weighted("2013-04-15T08:30:00-04:00"),
        weighted("2013-04-15T16:30:00-04:00"),
        weighted("2013-04-15T03:30:00-04:00"),
    );
    assert!(morning <= DEFAULT_MAX_COST && evening <= DEFAULT_MAX_COST);
    assert!(
        night <= DEFAULT_MAX_COST && night > morning,
        "{night} vs {morning}"
    );
}

/// Before: with every pool thread stuck, `/readyz` still said ready with `pool_available: 0`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn readiness_fails_while_every_pool_thread_is_stuck() {
    let mut state = hardened(30_000, 1, DEFAULT_MAX_COST);
    state.stuck_after = Duration::from_millis(50);
    let app = cmm_accuracy::api::router(state.clone());
    assert_eq!(get(&app, "/readyz").await.status, StatusCode::OK);
    let (release, wait) = std::sync::mpsc::channel::<()>();
    let pool = state.pool.clone();
    // Work that ignores its token (as the weighted posterior's loop did).
    let stuck = tokio::spawn(async move { pool.run(move || wait.recv()).await });
    tokio::time::sleep(Duration::from_millis(150)).await;
    let reply = get(&app, "/readyz").await;
    reply.assert_error(StatusCode::SERVICE_UNAVAILABLE, "saturated");
    let stats = get(&app, "/stats").await;
    assert_eq!(stats.json["pool"]["stuck"], 1, "{}", stats.text);
    release.send(()).unwrap();
    stuck.await.unwrap().unwrap().unwrap();
    assert_eq!(get(&app, "/readyz").await.status, StatusCode::OK);
}

/// A writer that keeps every log line.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Before: every shed request wrote an ERROR line (137 000 lines in 60 s, even with
/// `RUST_LOG=warn`). Now they are counted, and logged at most once per second.
#[tokio::test]
async fn shed_requests_are_counted_not_logged_one_by_one() {
    let captured = Captured::default();
    let writer = captured.clone();
    let subscriber = tracing_subscriber::fmt()
        .with_max_level(tracing::Level::WARN)
        .with_writer(move || writer.clone())
        .finish();
    let _guard = tracing::subscriber::set_default(subscriber);
    let state = hardened(30_000, 1, DEFAULT_MAX_COST);
    let app = cmm_accuracy::api::router(state.clone());
    let (release, wait) = std::sync::mpsc::channel::<()>();
    let pool = state.pool.clone();
    let holder = tokio::spawn(async move { pool.run(move || wait.recv()).await });
    while state.pool.available() > 0 {
        tokio::task::yield_now().await;
    }
    for _ in 0..500 {
        let reply = get(
            &app,
            "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00Z&seed=9",
        )
        .await;
        reply.assert_error(StatusCode::SERVICE_UNAVAILABLE, "overloaded");
    }
    release.send(()).unwrap();
    holder.await.unwrap().unwrap().unwrap();
    let text = String::from_utf8(captured.0.lock().unwrap().clone()).unwrap();
    let lines = text.lines().count();
    assert!(
        lines <= 2,
        "{lines} log lines for 500 shed requests:\n{text}"
    );
    assert!(text.contains("shedding requests"), "{text}");
    let stats = get(&app, "/stats").await;
    assert_eq!(stats.json["counters"]["shed"], 500, "{}", stats.text);
}

/// Before: a repeated parameter gave an undocumented `bad_request`, an unknown one was
/// silently ignored (`sigma=5&samples=10` answered 200 with the defaults).
#[tokio::test]
async fn repeated_and_unknown_query_parameters_are_refused() {
    let app = app();
    let base = "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00Z";
    let reply = get(&app, &format!("{base}&lat=42.3")).await;
    reply.assert_error(StatusCode::BAD_REQUEST, "duplicate_parameter");
    let reply = get(&app, &format!("{base}&sigma=5&samples=10")).await;
    reply.assert_error(StatusCode::BAD_REQUEST, "unknown_parameter");
    let message = reply.json["error"]["message"].as_str().unwrap();
    for valid in ["lat", "lon", "time", "n", "radius_m", "k", "seed"] {
        assert!(message.contains(valid), "{message}");
    }
    let reply = get(&app, "/accuracy/map?time=2013-04-15T08:30:00Z&n=5").await;
    reply.assert_error(StatusCode::BAD_REQUEST, "unknown_parameter");
    assert!(reply.text.contains("cell_m"), "{}", reply.text);
    let reply = get(&app, "/accuracy/map?time=2013-04-15T08:30:00Z&k=4&k=5").await;
    reply.assert_error(StatusCode::BAD_REQUEST, "duplicate_parameter");
}

/// Before: an empty `lat` was reported as "got NaN", and an unencoded `+02:00` (a space
/// after decoding) as a bare parse error.
#[tokio::test]
async fn messages_say_what_was_sent() {
    let app = app();
    let reply = get(
        &app,
        "/accuracy?lat=&lon=-83.7430&time=2013-04-15T08:30:00Z",
    )
    .await;
    reply.assert_error(StatusCode::BAD_REQUEST, "invalid_latitude");
    let message = reply.json["error"]["message"].as_str().unwrap();
    assert!(
        !message.contains("NaN") && message.contains("empty"),
        "{message}"
    );
    let reply = get(
        &app,
        "/accuracy?lat=north&lon=-83.7430&time=2013-04-15T08:30:00Z",
    )
    .await;
    assert!(reply.text.contains("\\\"north\\\""), "{}", reply.text);
    let reply = get(
        &app,
        "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T14:30:00+02:00",
    )
    .await;
    reply.assert_error(StatusCode::BAD_REQUEST, "invalid_time");
    assert!(reply.text.contains("%2B02:00"), "{}", reply.text);
    let reply = get(
        &app,
        "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T14:30:00%2B02:00",
    )
    .await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    let reply = get(
        &app,
        "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00Z&k=",
    )
    .await;
    reply.assert_error(StatusCode::BAD_REQUEST, "invalid_parameter");
    assert!(reply.text.contains("empty"), "{}", reply.text);
}

/// Before: an early 413 or 415 on a large body closed the connection without saying so.
#[tokio::test]
async fn early_errors_on_an_unread_body_say_connection_close() {
    let app = cmm_accuracy::api::router(AppState::new(
        limits(100_000, 1_000, 30_000),
        4,
        Some(traffic()),
    ));
    let big = "x".repeat(5_000);
    let too_large = send(
        &app,
        Method::POST,
        "/cmm/estimate",
        Some("application/json"),
        big.clone(),
    )
    .await;
    too_large.assert_error(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large");
    assert_eq!(too_large.headers["connection"], "close");
    let not_json = send(&app, Method::POST, "/accuracy", Some("text/plain"), big).await;
    not_json.assert_error(StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type");
    assert_eq!(not_json.headers["connection"], "close");
    // A body that was read keeps the connection.
    let read = send(
        &app,
        Method::POST,
        "/cmm/estimate",
        Some("application/json"),
        "{}",
    )
    .await;
    read.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "missing_field");
    assert!(read.headers.get("connection").is_none());
    let fine = estimate(&app, square_request(1.0, [0.0; 4], 0.3).to_string()).await;
    assert_eq!(fine.status, StatusCode::OK);
    assert!(fine.headers.get("connection").is_none());
}
