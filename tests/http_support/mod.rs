//! Shared helpers of the HTTP tests: build the router with chosen limits and send requests
//! through it with `tower::ServiceExt::oneshot` (no sockets).

#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use axum::body::Body;
use axum::http::{HeaderMap, Method, Request, StatusCode};
use axum::Router;
use cmm_accuracy::api::state::{AppState, Limits};
use cmm_accuracy::traffic::AccuracyService;
use http_body_util::BodyExt;
use serde_json::{json, Value};
use tower::ServiceExt;

/// The default limits with a few overrides.
pub fn limits(max_vehicles: usize, max_body_bytes: usize, request_timeout_ms: u64) -> Limits {
    Limits {
        max_vehicles,
        max_body_bytes,
        request_timeout_ms,
    }
}

/// The embedded traffic service, built once per test binary.
pub fn traffic() -> Arc<AccuracyService> {
    static TRAFFIC: OnceLock<Arc<AccuracyService>> = OnceLock::new();
    TRAFFIC
        .get_or_init(|| {
            Arc::new(AccuracyService::embedded_default().expect("embedded traffic distribution"))
        })
        .clone()
}

/// State with a loaded traffic service and a pool of the given capacity.
pub fn state(limits: Limits, pool_capacity: usize) -> AppState {
    AppState::new(limits, pool_capacity, Some(traffic()))
}

/// State with a fresh embedded traffic service whose admission budget is `max_cost`, a pool
/// of `pool_capacity` permits, the given request timeout and body limit.
pub fn budgeted_state(
    request_timeout_ms: u64,
    max_body_bytes: usize,
    pool_capacity: usize,
    max_cost: u64,
) -> AppState {
    let traffic = AccuracyService::embedded_default()
        .expect("embedded traffic distribution")
        .with_limits(cmm_accuracy::traffic::predict::PredictLimits {
            max_cost,
            ..Default::default()
        });
    AppState::new(
        limits(100_000, max_body_bytes, request_timeout_ms),
        pool_capacity,
        Some(Arc::new(traffic)),
    )
}

/// A GET through a clone of `app`.
pub async fn get(app: &Router, uri: &str) -> Reply {
    send(app, Method::GET, uri, None, Body::empty()).await
}

/// The router with default limits.
pub fn app() -> Router {
    cmm_accuracy::api::router(state(Limits::default(), 8))
}

/// A response, its body parsed as JSON (`Value::Null` when the body is not JSON).
#[derive(Debug)]
pub struct Reply {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub text: String,
    pub json: Value,
}

impl Reply {
    /// Asserts the JSON error shape with this status and code.
    pub fn assert_error(&self, status: StatusCode, code: &str) {
        assert_eq!(self.status, status, "body: {}", self.text);
        assert_eq!(
            self.headers
                .get("content-type")
                .and_then(|v| v.to_str().ok()),
            Some("application/json"),
            "error responses are JSON: {}",
            self.text
        );
        assert_eq!(self.json["error"]["code"], code, "body: {}", self.text);
        let message = self.json["error"]["message"].as_str().unwrap_or("");
        assert!(!message.is_empty(), "error message is empty: {}", self.text);
        let keys: Vec<&String> = self.json.as_object().unwrap().keys().collect();
        assert_eq!(keys, ["error"], "only the error object: {}", self.text);
    }
}

/// Sends one request through a clone of `app`.
pub async fn send(
    app: &Router,
    method: Method,
    path: &str,
    content_type: Option<&str>,
    body: impl Into<Body>,
) -> Reply {
    let mut request = Request::builder().method(method).uri(path);
    if let Some(content_type) = content_type {
        request = request.header("content-type", content_type);
    }
    send_request(app, request.body(body.into()).unwrap()).await
}

/// Sends a prepared request through a clone of `app`.
pub async fn send_request(app: &Router, request: Request<Body>) -> Reply {
    let response = app
        .clone()
        .oneshot(request)
        .await
        .expect("infallible router");
    let status = response.status();
    let headers = response.headers().clone();
    let bytes = response.into_body().collect().await.unwrap().to_bytes();
    let text = String::from_utf8_lossy(&bytes).into_owned();
    let json = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
    Reply {
        status,
        headers,
        text,
        json,
    }
}

/// POSTs a JSON value (or raw text) to `/cmm/estimate`.
pub async fn estimate(app: &Router, body: impl Into<Body>) -> Reply {
    send(
        app,
        Method::POST,
        "/cmm/estimate",
        Some("application/json"),
        body,
    )
    .await
}

/// Four vehicles whose lanes bound a square (normals ±east, ±north, lane points at the
/// origin, half-width `w`) with signed offsets `d = [d_e+, d_e-, d_n+, d_n-]`.
///
/// The constraint `n·τ > d − w` gives τ_e ∈ (d₁ − w, w − d₂), τ_n ∈ (d₃ − w, w − d₄), so the
/// centroid is `((d₁ − d₂)/2, (d₃ − d₄)/2)` and the area `(2w − d₁ − d₂)(2w − d₃ − d₄)`.
pub fn square_request(w: f64, d: [f64; 4], sigma: f64) -> Value {
    let normals = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];
    let vehicles: Vec<Value> = normals
        .iter()
        .zip(d)
        .enumerate()
        .map(|(i, (n, d))| {
            json!({
                "id": format!("v{i}"),
                "fix": [n[0] * d, n[1] * d],
                "lane_point": [0.0, 0.0],
                "normal": n,
                "half_width": w,
                "sigma": sigma,
            })
        })
        .collect();
    json!({ "vehicles": vehicles })
}

/// Asserts that a valid request still succeeds (the service survived the previous one).
pub async fn assert_still_fine(app: &Router) {
    let reply = estimate(
        app,
        square_request(1.0, [0.2, -0.1, 0.0, 0.3], 0.3).to_string(),
    )
    .await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(reply.json["status"], "ok", "{}", reply.text);
}

pub fn approx(value: &Value, expected: f64, tol: f64) {
    let got = value
        .as_f64()
        .unwrap_or_else(|| panic!("not a number: {value}"));
    assert!(
        (got - expected).abs() <= tol,
        "got {got}, expected {expected} (tol {tol})"
    );
}
