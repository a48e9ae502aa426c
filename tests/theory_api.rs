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

/// `weighted: true` adds the weighted posterior's realised error on the same draws. At
/// N = 100 uniform roads, σ² = 0.5 m², the realised medians of the estimators table (README,
/// 400 draws, independent of this request) are 0.176 m (weighted) against 0.300 m (centroid),
/// so the weighted median square error must sit well below the centroid's.
#[tokio::test]
async fn weighted_column_is_opt_in_and_bounded() {
    let body = |weighted: bool, samples: u32| {
        json!({"roads": {"kind": "uniform"}, "n": 100, "sigma": 0.5f64.sqrt(),
               "half_width": 2.0, "samples": samples, "seed": 3, "weighted": weighted})
        .to_string()
    };
    let (status, plain) = post(body(false, 20)).await;
    assert_eq!(status, StatusCode::OK, "{plain}");
    assert!(plain.get("weighted_m2").is_none());
    let (status, v) = post(body(true, 20)).await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["weighted_m2"]["count"], 20);
    let weighted = v["weighted_m2"]["median"].as_f64().unwrap();
    let exact = v["exact_m2"]["median"].as_f64().unwrap();
    assert!(weighted < 0.6 * exact, "{weighted} vs {exact}");
    assert!(
        (weighted.sqrt() - 0.176).abs() < 0.06,
        "weighted median error {} m",
        weighted.sqrt()
    );
    // The other columns are unchanged by the extra estimator.
    assert_eq!(plain["exact_m2"], v["exact_m2"]);
    // samples × n ≤ 2 000.
    let (status, err) = post(body(true, 21)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(err["error"]["code"], "too_many_samples");
}
