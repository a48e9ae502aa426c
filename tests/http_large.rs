//! What a 100 000-vehicle `/cmm/estimate` request costs and where the time goes.
//!
//! Ignored (it is a measurement, not a check of speed); run it with
//! `cargo test --release --test http_large -- --ignored --nocapture`.

mod http_support;

use axum::http::StatusCode;
use cmm_accuracy::api::estimate::estimate_json;
use cmm_accuracy::api::state::Limits;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

/// `count` vehicles on lanes with random directions in a 2 km square; each true position is
/// inside its lane, and every fix carries the same common error `tau`, so Ω contains `tau`.
fn request_body(count: usize, tau: [f64; 2], seed: u64) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let vehicles: Vec<_> = (0..count)
        .map(|i| {
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let normal = [angle.cos(), angle.sin()];
            let half_width = 1.75;
            let lane = [
                rng.random_range(-1000.0..1000.0),
                rng.random_range(-1000.0..1000.0),
            ];
            let across: f64 = rng.random_range(-half_width..half_width);
            let along: f64 = rng.random_range(-50.0..50.0);
            let fix = [
                lane[0] + across * normal[0] - along * normal[1] + tau[0],
                lane[1] + across * normal[1] + along * normal[0] + tau[1],
            ];
            json!({"id": format!("veh-{i}"), "fix": fix, "lane_point": lane, "normal": normal,
                   "half_width": half_width, "sigma": 0.5})
        })
        .collect();
    json!({ "vehicles": vehicles }).to_string()
}

#[test]
#[ignore = "measurement: cargo test --release --test http_large -- --ignored --nocapture"]
fn cost_of_a_100k_vehicle_request() {
    let count = 100_000;
    let tau = [1.0, -0.5];
    let body = request_body(count, tau, 7);
    let limits = Limits::default();
    println!(
        "request: {count} vehicles, {:.1} MB of JSON",
        body.len() as f64 / 1e6
    );
    let mut best = None::<cmm_accuracy::api::estimate::StageTimings>;
    let mut response_len = 0;
    for _ in 0..5 {
        let (bytes, t) = estimate_json(body.as_bytes(), &limits).expect("valid request");
        response_len = bytes.len();
        let total = |t: &cmm_accuracy::api::estimate::StageTimings| {
            t.parse_ms + t.validate_ms + t.estimate_ms + t.serialise_ms
        };
        if best.as_ref().is_none_or(|b| total(&t) < total(b)) {
            best = Some(t);
        }
        let response: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(response["status"], "ok");
        let e = response["common_error"][0].as_f64().unwrap() - tau[0];
        let n = response["common_error"][1].as_f64().unwrap() - tau[1];
        assert!(e.hypot(n) < 0.05, "estimate far from the true common error");
    }
    let t = best.unwrap();
    let total = t.parse_ms + t.validate_ms + t.estimate_ms + t.serialise_ms;
    println!(
        "best of 5: total {total:.1} ms = parse {:.1} ms ({:.0}%) + validate {:.1} ms ({:.0}%) \
         + estimate (geometry + covariance) {:.1} ms ({:.0}%) + serialise {:.1} ms ({:.0}%); \
         response {:.1} MB",
        t.parse_ms,
        100.0 * t.parse_ms / total,
        t.validate_ms,
        100.0 * t.validate_ms / total,
        t.estimate_ms,
        100.0 * t.estimate_ms / total,
        t.serialise_ms,
        100.0 * t.serialise_ms / total,
        response_len as f64 / 1e6
    );
    // And through the router, with the default limits.
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let reply = runtime.block_on(http_support::estimate(&http_support::app(), body));
    assert_eq!(reply.status, StatusCode::OK, "{}", &reply.text[..200]);
    println!(
        "through the router: Server-Timing {}",
        reply.headers["server-timing"].to_str().unwrap()
    );
}

/// The same request shape at N = 2 000 in the normal suite: it stays valid, ok and accurate.
#[test]
fn moderate_random_request_is_ok_and_near_the_true_common_error() {
    let tau = [1.0, -0.5];
    let body = request_body(2_000, tau, 11);
    let (bytes, _) = estimate_json(body.as_bytes(), &Limits::default()).unwrap();
    let response: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    assert_eq!(response["status"], "ok");
    let e = response["common_error"][0].as_f64().unwrap() - tau[0];
    let n = response["common_error"][1].as_f64().unwrap() - tau[1];
    assert!(e.hypot(n) < 0.1, "error {}", e.hypot(n));
}
