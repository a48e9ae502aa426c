//! `POST /theory/expected-error` through the router, with `tower::ServiceExt::oneshot`.

use axum::body::Body;
use axum::http::{Request, StatusCode};
use cmm_accuracy::api::pool::ComputePool;
use cmm_accuracy::api::state::{AppState, Limits};
use cmm_accuracy::api::theory;
use http_body_util::BodyExt;
use serde_json::{json, Value};
use tower::ServiceExt;

fn state() -> AppState {
    AppState::with_pool(Limits::default(), ComputePool::new(4, 1), None)
}

async fn post(body: String) -> (StatusCode, Value) {
    let app = theory::routes().with_state(state());
    let response = app
        .oneshot(
            Request::post("/theory/expected-error")
                .header("content-type", "application/json")
                .body(Body::from(body))
                .unwrap(),
        )
        .await
        .unwrap();
    let status = response.status();
    let bytes = response.into_body().collect().await.unwrap().to_bytes();
    (status, serde_json::from_slice(&bytes).unwrap())
}

#[tokio::test]
async fn uniform_request_reports_every_summary_and_is_reproducible() {
    let body = json!({"roads": {"kind": "uniform"}, "n": 50, "sigma": 0.3, "half_width": 2.0,
                      "samples": 400, "seed": 7})
    .to_string();
    let (status, first) = post(body.clone()).await;
    assert_eq!(status, StatusCode::OK, "{first}");
    let (_, second) = post(body).await;
    assert_eq!(first, second);
    // Paper eqs. 25 + 26: 2w²/(9N) + 3σ²/(2N).
    let paper = 2.0 * 4.0 / (9.0 * 50.0) + 3.0 * 0.09 / 100.0;
    assert!((first["paper_asymptotic_m2"].as_f64().unwrap() - paper).abs() < 1e-15);
    for key in ["linearized_m2", "exact_m2"] {
        for field in ["mean", "stderr", "median", "p95"] {
            assert!(first[key][field].as_f64().unwrap() > 0.0, "{key}.{field}");
        }
    }
    assert!(first["unobservable_fraction"].as_f64().unwrap() < 0.01);
    assert!(first["quadrature_m2"].is_null());
}

#[tokio::test]
async fn orthogonal_and_angles_kinds() {
    let (status, v) = post(
        json!({"roads": {"kind": "orthogonal"}, "n": 16, "sigma": 0.3, "samples": 50}).to_string(),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert!(v["quadrature_m2"].as_f64().unwrap() > 0.0);
    let (status, v) = post(
        json!({"roads": {"kind": "angles", "normals_deg": [0, 90, 180, 270]}, "sigma": 0.0,
               "samples": 5})
        .to_string(),
    )
    .await;
    assert_eq!(status, StatusCode::OK, "{v}");
    // Square, no noise: zero error; paper has no formula for explicit angles.
    assert!(v["exact_m2"]["mean"].as_f64().unwrap() < 1e-20);
    assert!(v["paper_asymptotic_m2"].is_null());
}

#[tokio::test]
async fn bad_input_gives_error_codes() {
    let cases = [
        (
            json!({"roads": {"kind": "uniform"}, "n": 0, "sigma": 0.3}),
            "invalid_n",
        ),
        (
            json!({"roads": {"kind": "uniform"}, "n": -3, "sigma": 0.3}),
            "invalid_n",
        ),
        (
            json!({"roads": {"kind": "uniform"}, "sigma": 0.3}),
            "invalid_n",
        ),
        (
            json!({"roads": {"kind": "uniform"}, "n": 10, "sigma": 0.3, "samples": 1_000_000_000}),
            "too_many_samples",
        ),
        (
            json!({"roads": {"kind": "uniform"}, "n": 10, "sigma": -0.3}),
            "invalid_sigma",
        ),
        (
            json!({"roads": {"kind": "von_mises", "mean_deg": 0, "kappa": 1e9}, "n": 10, "sigma": 0.3}),
            "invalid_roads",
        ),
        (
            json!({"roads": {"kind": "angles", "normals_deg": [0, 120]}, "n": 3, "sigma": 0.3}),
            "invalid_n",
        ),
        (
            json!({"roads": {"kind": "spiral"}, "n": 10, "sigma": 0.3}),
            "invalid_request",
        ),
        (
            json!({"roads": {"kind": "uniform"}, "n": 10}),
            "missing_field",
        ),
        (
            json!({"roads": {"kind": "uniform"}, "n": 10, "sigma": 0.3, "extra": 1}),
            "unknown_field",
        ),
    ];
    for (body, code) in cases {
        let (status, v) = post(body.to_string()).await;
        assert!(status.is_client_error(), "{body}: {status}");
        assert_eq!(v["error"]["code"], code, "{body}: {v}");
    }
    let (status, v) = post("{not json".into()).await;
    assert_eq!(status, StatusCode::BAD_REQUEST);
    assert_eq!(v["error"]["code"], "malformed_json");
}
