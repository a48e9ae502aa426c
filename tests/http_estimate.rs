//! Successful `POST /cmm/estimate` requests against closed forms, the WGS84 round trip, the
//! probes, the docs, and load shedding.

mod http_support;

use axum::body::Body;
use axum::http::{Method, StatusCode};
use cmm_accuracy::geodesy::{Geodetic, LocalTangentPlane};
use http_support::*;
use nalgebra::Vector3;
use proptest::prelude::*;

mod proptest_support;
use proptest_support::deterministic;
use serde_json::{json, Value};

/// The square of `square_request`: centroid, area, Jacobians, covariance and eq. 24 in closed
/// form (see that function's docs).
#[tokio::test]
async fn square_matches_its_closed_form() {
    let (w, d, sigma) = (1.5, [0.4, -0.2, 0.3, 0.9], 0.25);
    let reply = estimate(&app(), square_request(w, d, sigma).to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    let r = &reply.json;
    assert_eq!(r["status"], "ok");
    assert_eq!(r["method"], "centroid");
    assert_eq!(r["frame"], "enu");
    assert_eq!(r["vehicles"], 4);
    assert_eq!(r["feasible"], true);
    let tau = [(d[0] - d[1]) / 2.0, (d[2] - d[3]) / 2.0];
    approx(&r["common_error"][0], tau[0], 1e-12);
    approx(&r["common_error"][1], tau[1], 1e-12);
    approx(
        &r["area_m2"],
        (2.0 * w - d[0] - d[1]) * (2.0 * w - d[2] - d[3]),
        1e-12,
    );
    // J = ±(1/2) along each axis, so the covariance is diag(σ²/2, σ²/2).
    let s2 = sigma * sigma;
    approx(&r["covariance"][0][0], s2 / 2.0, 1e-12);
    approx(&r["covariance"][1][1], s2 / 2.0, 1e-12);
    approx(&r["covariance"][0][1], 0.0, 1e-12);
    approx(&r["covariance"][1][0], 0.0, 1e-12);
    // Ω₀ is the centred square: bias 0, noise Σ σ² |J|² = 4 σ² / 4.
    approx(&r["predicted_rms_m"], sigma, 1e-12);
    let expected_j = [[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]];
    let normals = [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]];
    for i in 0..4 {
        let v = &r["per_vehicle"][i];
        assert_eq!(v["index"], i);
        assert_eq!(v["id"], format!("v{i}"));
        assert_eq!(v["active"], true);
        assert_eq!(v["outlier_probability"], Value::Null);
        approx(&v["jacobian"][0], expected_j[i][0], 1e-12);
        approx(&v["jacobian"][1], expected_j[i][1], 1e-12);
        let fix = [normals[i][0] * d[i], normals[i][1] * d[i]];
        approx(&r["corrected"][i][0], fix[0] - tau[0], 1e-12);
        approx(&r["corrected"][i][1], fix[1] - tau[1], 1e-12);
    }
}

/// Defaults: sigma √0.5 m (the paper's σ² = 0.5 m²), two_sided false, method centroid,
/// id null; normals of any length are normalised.
#[tokio::test]
async fn defaults_and_normalisation() {
    let mut body = square_request(1.0, [0.0; 4], 0.0);
    for (i, v) in body["vehicles"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .enumerate()
    {
        let o = v.as_object_mut().unwrap();
        o.remove("sigma");
        o.remove("id");
        let n = o["normal"].clone();
        let scale = [3.0, 1e-3, 250.0, 7.5][i];
        o.insert(
            "normal".into(),
            json!([
                n[0].as_f64().unwrap() * scale,
                n[1].as_f64().unwrap() * scale
            ]),
        );
    }
    let reply = estimate(&app(), body.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    approx(&reply.json["predicted_rms_m"], 0.5_f64.sqrt(), 1e-12);
    approx(&reply.json["covariance"][0][0], 0.5 / 2.0, 1e-12);
    approx(&reply.json["area_m2"], 4.0, 1e-12);
    assert_eq!(reply.json["per_vehicle"][0]["id"], Value::Null);
}

/// A single one-sided lane (the example) is a half-plane: unbounded.
#[tokio::test]
async fn single_vehicle_is_unbounded() {
    let body = json!({"method": "centroid", "vehicles": [{"id": "a", "fix": [12.1, -3.0],
        "lane_point": [10.0, -5.0], "normal": [0.0, 1.0], "half_width": 2.0, "sigma": 0.3,
        "two_sided": false}]});
    let reply = estimate(&app(), body.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    let r = &reply.json;
    assert_eq!(r["status"], "unbounded");
    assert_eq!(r["feasible"], true);
    for field in [
        "common_error",
        "covariance",
        "area_m2",
        "predicted_rms_m",
        "corrected",
    ] {
        assert_eq!(r[field], Value::Null, "{field}: {}", reply.text);
    }
    assert_eq!(r["per_vehicle"][0]["id"], "a");
    assert_eq!(r["per_vehicle"][0]["jacobian"], Value::Null);
}

/// A two-sided lane and a two-sided crossing lane bound a rectangle
/// (−w₁ + d₁ < τ_e < w₁ + d₁ etc.), centred on the offsets.
#[tokio::test]
async fn two_sided_crossing_lanes_are_a_rectangle() {
    let body = json!({"vehicles": [
        {"fix": [3.5, 100.0], "lane_point": [3.0, 0.0], "normal": [1.0, 0.0], "half_width": 1.0, "two_sided": true},
        {"fix": [-50.0, -1.25], "lane_point": [0.0, -1.0], "normal": [0.0, 2.0], "half_width": 2.0, "two_sided": true}
    ]});
    let reply = estimate(&app(), body.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    approx(&reply.json["common_error"][0], 0.5, 1e-12);
    approx(&reply.json["common_error"][1], -0.25, 1e-12);
    approx(&reply.json["area_m2"], 2.0 * 4.0, 1e-12);
    // Ω₀ is centred: eq. 24 reduces to the noise term; each J has |J| = 1 (both sides move).
    approx(
        &reply.json["predicted_rms_m"],
        (2.0 * 0.5_f64).sqrt(),
        1e-12,
    );
}

/// Offsets that leave no common error for the east pair: τ_e > 0.5 and τ_e < −0.5.
#[tokio::test]
async fn contradictory_lanes_are_infeasible() {
    let reply = estimate(
        &app(),
        square_request(1.0, [1.5, 1.5, 0.0, 0.0], 0.3).to_string(),
    )
    .await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(reply.json["status"], "infeasible");
    assert_eq!(reply.json["feasible"], false);
    assert_eq!(reply.json["common_error"], Value::Null);
    assert_eq!(reply.json["corrected"], Value::Null);
    // Ω₀ (offsets ignored) is the centred square, so the prediction still exists.
    approx(&reply.json["predicted_rms_m"], 0.3, 1e-12);
}

/// Server-Timing reports the four stages.
#[tokio::test]
async fn server_timing_header_lists_the_stages() {
    let reply = estimate(&app(), square_request(1.0, [0.0; 4], 0.3).to_string()).await;
    let timing = reply.headers["server-timing"].to_str().unwrap();
    for stage in [
        "parse;dur=",
        "validate;dur=",
        "estimate;dur=",
        "serialise;dur=",
    ] {
        assert!(timing.contains(stage), "{timing}");
    }
}

/// The square example sent as WGS84 positions around Ann Arbor: the common error must be the
/// ENU closed form, and the corrected positions must map back to the corrected ENU points.
#[tokio::test]
async fn wgs84_round_trip() {
    let origin = Geodetic::new(42.2808, -83.7430, 250.0, "origin").unwrap();
    let plane = LocalTangentPlane::new(origin);
    let (w, d) = (1.5, [0.4, -0.2, 0.3, 0.9]);
    let enu_body = square_request(w, d, 0.3);
    // Move the whole group 300 m east and 200 m north of the origin: τ is unchanged.
    let shift = [300.0, 200.0];
    let to_lat_lon = |p: &Value| {
        let g = plane.to_geodetic(&Vector3::new(
            p[0].as_f64().unwrap() + shift[0],
            p[1].as_f64().unwrap() + shift[1],
            0.0,
        ));
        json!([g.lat_deg, g.lon_deg])
    };
    let mut body = enu_body.clone();
    body["frame"] = json!("wgs84");
    body["origin"] = json!({"lat": origin.lat_deg, "lon": origin.lon_deg, "height_m": 250.0});
    for v in body["vehicles"].as_array_mut().unwrap() {
        v["fix"] = to_lat_lon(&v["fix"]);
        v["lane_point"] = to_lat_lon(&v["lane_point"]);
    }
    let reply = estimate(&app(), body.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(reply.json["frame"], "wgs84");
    let tau = [(d[0] - d[1]) / 2.0, (d[2] - d[3]) / 2.0];
    // The positions were made on the tangent plane (up = 0) and are read back at the origin's
    // height, a difference of |p|²/2R ≈ 0.01 m in height that tilts east/north by < 1e-6 m.
    approx(&reply.json["common_error"][0], tau[0], 1e-6);
    approx(&reply.json["common_error"][1], tau[1], 1e-6);
    for (i, v) in enu_body["vehicles"].as_array().unwrap().iter().enumerate() {
        let corrected = &reply.json["corrected"][i];
        let lat = corrected[0].as_f64().unwrap();
        let lon = corrected[1].as_f64().unwrap();
        let back = plane.to_enu(&Geodetic::new(lat, lon, 250.0, "c").unwrap());
        let expected = [
            v["fix"][0].as_f64().unwrap() + shift[0] - tau[0],
            v["fix"][1].as_f64().unwrap() + shift[1] - tau[1],
        ];
        assert!(
            (back.x - expected[0]).abs() < 1e-6 && (back.y - expected[1]).abs() < 1e-6,
            "vehicle {i}: {back:?} vs {expected:?}"
        );
    }
}

/// With a zero common error (a centred square), the corrected WGS84 fixes are the input
/// fixes to 1e-9 degrees.
#[tokio::test]
async fn wgs84_zero_correction_returns_the_input() {
    let body = json!({"frame": "wgs84", "origin": {"lat": -33.8688, "lon": 151.2093},
    "vehicles": [
        {"fix": [-33.8688, 151.2093], "lane_point": [-33.8688, 151.2093], "normal": [1.0, 0.0], "half_width": 1.0},
        {"fix": [-33.8688, 151.2093], "lane_point": [-33.8688, 151.2093], "normal": [-1.0, 0.0], "half_width": 1.0},
        {"fix": [-33.8688, 151.2093], "lane_point": [-33.8688, 151.2093], "normal": [0.0, 1.0], "half_width": 1.0},
        {"fix": [-33.8688, 151.2093], "lane_point": [-33.8688, 151.2093], "normal": [0.0, -1.0], "half_width": 1.0}
    ]});
    let reply = estimate(&app(), body.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    for i in 0..4 {
        approx(&reply.json["corrected"][i][0], -33.8688, 1e-9);
        approx(&reply.json["corrected"][i][1], 151.2093, 1e-9);
    }
}

/// `weighted` passes validation and reaches the estimator (its numbers are tested by the
/// weighted estimator's own tests; here only the response shape).
#[tokio::test]
async fn weighted_request_gets_the_weighted_response_shape() {
    let app = app();
    let mut body = square_request(1.0, [0.0; 4], 0.3);
    body["method"] = json!("weighted");
    body["prior"] = json!({"mean": [0.5, 0.0], "std_m": 3.0});
    body["outlier_probability"] = json!(0.05);
    body["vehicles"][0]["outlier_probability"] = json!(0.2);
    let reply = estimate(&app, body.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    let r = &reply.json;
    assert_eq!(r["method"], "weighted");
    assert_eq!(r["status"], "ok");
    assert_eq!(r["feasible"], true);
    assert!(r["common_error"][0].is_number() && r["covariance"][1][1].is_number());
    assert_eq!(r["area_m2"], Value::Null);
    assert_eq!(r["corrected"].as_array().unwrap().len(), 4);
    for v in r["per_vehicle"].as_array().unwrap() {
        let p = v["outlier_probability"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&p), "{p}");
        assert_eq!(v["jacobian"], Value::Null);
    }
    assert_still_fine(&app).await;
}

#[tokio::test]
async fn probes() {
    let app = app();
    let reply = send(&app, Method::GET, "/healthz", None, Body::empty()).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.json["status"], "ok");
    let reply = send(&app, Method::GET, "/readyz", None, Body::empty()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(reply.json["status"], "ready");
    // Without a traffic distribution: alive but not ready.
    let unready = cmm_accuracy::api::router(cmm_accuracy::api::state::AppState::new(
        Default::default(),
        4,
        None,
    ));
    let reply = send(&unready, Method::GET, "/readyz", None, Body::empty()).await;
    reply.assert_error(StatusCode::SERVICE_UNAVAILABLE, "not_ready");
    let reply = send(&unready, Method::GET, "/healthz", None, Body::empty()).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_still_fine(&unready).await;
}

#[tokio::test]
async fn openapi_and_offline_docs_are_served() {
    let app = app();
    let reply = send(&app, Method::GET, "/openapi.json", None, Body::empty()).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert!(reply.json["paths"]["/cmm/estimate"]["post"].is_object());
    let reply = send(&app, Method::GET, "/docs/", None, Body::empty()).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert!(
        reply.text.contains("swagger"),
        "{}",
        &reply.text[..200.min(reply.text.len())]
    );
    let reply = send(
        &app,
        Method::GET,
        "/docs/swagger-ui-bundle.js",
        None,
        Body::empty(),
    )
    .await;
    assert_eq!(
        reply.status,
        StatusCode::OK,
        "vendored assets are in the binary"
    );
    assert!(reply.text.len() > 100_000);
}

/// With capacity 1 and a job holding the only permit, a request is shed at once with 503
/// overloaded + Retry-After; after the job ends the service answers again.
#[tokio::test]
async fn saturated_pool_sheds_load_with_503_and_retry_after() {
    let state = state(Default::default(), 1);
    let app = cmm_accuracy::api::router(state.clone());
    let (release, wait) = std::sync::mpsc::channel::<()>();
    let pool = state.pool.clone();
    let busy = tokio::spawn(async move { pool.run(move || wait.recv().is_ok()).await });
    while state.pool.available() > 0 {
        tokio::task::yield_now().await;
    }
    let reply = estimate(&app, square_request(1.0, [0.0; 4], 0.3).to_string()).await;
    reply.assert_error(StatusCode::SERVICE_UNAVAILABLE, "overloaded");
    assert_eq!(reply.headers["retry-after"], "1");
    // Probes do not need the pool.
    let health = send(&app, Method::GET, "/healthz", None, Body::empty()).await;
    assert_eq!(health.status, StatusCode::OK);
    release.send(()).unwrap();
    assert!(busy.await.unwrap().unwrap());
    assert_still_fine(&app).await;
}

/// Arbitrary vehicles (any finite numbers, any flags) never give a 5xx: either 200 with a
/// valid status or a 422 with a code.
fn arbitrary_number() -> impl Strategy<Value = f64> {
    prop_oneof![
        -20.0f64..20.0,
        Just(0.0),
        Just(-0.0),
        Just(1e-300),
        Just(1e300),
        Just(-1e7),
        Just(9.99e6),
        -1e6f64..1e6,
    ]
}

proptest! {
    #![proptest_config(deterministic(64, 21))]
    #[test]
    fn arbitrary_requests_never_fail_the_server(
        vehicles in prop::collection::vec(
            (
                [arbitrary_number(), arbitrary_number()],
                [arbitrary_number(), arbitrary_number()],
                [arbitrary_number(), arbitrary_number()],
                arbitrary_number(),
                arbitrary_number(),
                any::<bool>(),
            ),
            0..12,
        )
    ) {
        let body: Vec<Value> = vehicles
            .iter()
            .map(|(fix, lane, normal, w, s, two)| json!({
                "fix": fix, "lane_point": lane, "normal": normal,
                "half_width": w, "sigma": s, "two_sided": two
            }))
            .collect();
        let body = json!({ "vehicles": body }).to_string();
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let reply = runtime.block_on(async { estimate(&app(), body).await });
        prop_assert!(
            reply.status == StatusCode::OK || reply.status == StatusCode::UNPROCESSABLE_ENTITY,
            "{}", reply.text
        );
        if reply.status == StatusCode::OK {
            let status = reply.json["status"].as_str().unwrap();
            prop_assert!(["ok", "unbounded", "infeasible"].contains(&status));
            if status == "ok" {
                prop_assert!(reply.json["common_error"][0].is_number(), "{}", reply.text);
                prop_assert!(reply.json["area_m2"].as_f64().unwrap() > 0.0);
            }
        } else {
            prop_assert!(reply.json["error"]["code"].is_string());
        }
    }
}

/// The particle baseline on the square with a tiny sigma: weights are 1 inside Ω and vanish
/// within a few sigma outside. Ω = (−0.6, 1.2) × (−0.7, 0.1) lies inside the box centred on
/// its centroid (0.3, −0.3), so the weighted mean is that centroid up to Monte Carlo error
/// (≈ 0.5 m / sqrt(25 000 particles inside) ≈ 0.003 m); equal seeds give equal answers.
#[tokio::test]
async fn particle_method_approaches_the_centroid_and_is_reproducible() {
    let app = app();
    let mut body = square_request(1.0, [0.4, -0.2, 0.3, 0.9], 0.01);
    body["method"] = json!("particle");
    body["particle"] =
        json!({"particles": 100_000, "center": [0.3, -0.3], "half_width_m": 1.2, "seed": 3});
    let first = estimate(&app, body.to_string()).await;
    assert_eq!(first.status, StatusCode::OK, "{}", first.text);
    assert_eq!(first.json["method"], "particle");
    assert_eq!(first.json["feasible"], true);
    approx(&first.json["common_error"][0], 0.3, 0.02);
    approx(&first.json["common_error"][1], -0.3, 0.02);
    let ess = first.json["effective_sample_size"].as_f64().unwrap();
    assert!(ess > 15_000.0 && ess < 40_000.0, "{ess}");
    let second = estimate(&app, body.to_string()).await;
    assert_eq!(first.json["common_error"], second.json["common_error"]);
    body["particle"]["seed"] = json!(4);
    let other = estimate(&app, body.to_string()).await;
    assert_ne!(first.json["common_error"], other.json["common_error"]);
}

/// Issue 10 item 7 over HTTP: four lanes of half-width 5e-324 m answer `infeasible` (200,
/// `feasible: false`, no estimate), not `ok` with `area_m2: 0`.
#[tokio::test]
async fn a_zero_area_square_is_infeasible() {
    let app = app();
    let reply = estimate(&app, square_request(5e-324, [0.0; 4], 0.0).to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(reply.json["status"], "infeasible", "{}", reply.text);
    assert_eq!(reply.json["feasible"], false, "{}", reply.text);
    assert!(reply.json["area_m2"].is_null() && reply.json["common_error"].is_null());
}
