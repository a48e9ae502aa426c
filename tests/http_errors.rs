//! Every error of `POST /cmm/estimate` and of the router: status, stable code, JSON shape,
//! and a successful request right after to show that the service is still fine.

mod http_support;

use axum::body::Body;
use axum::http::{Method, Request, StatusCode};
use http_support::*;
use serde_json::{json, Value};

fn one_vehicle(overrides: Value) -> Value {
    let mut vehicle = json!({
        "fix": [12.1, -3.0], "lane_point": [10.0, -5.0], "normal": [0.0, 1.0], "half_width": 2.0
    });
    for (key, value) in overrides.as_object().unwrap() {
        if value.is_null() {
            vehicle.as_object_mut().unwrap().remove(key);
        } else {
            vehicle[key] = value.clone();
        }
    }
    json!({ "vehicles": [vehicle] })
}

async fn expect(body: impl Into<Body>, status: StatusCode, code: &str) -> Reply {
    let app = app();
    let reply = estimate(&app, body).await;
    reply.assert_error(status, code);
    assert_still_fine(&app).await;
    reply
}

#[tokio::test]
async fn malformed_json_is_400() {
    for body in [
        "{\"vehicles\": [",
        "not json",
        "",
        "{\"vehicles\": []} trailing",
        "{'vehicles': []}",
    ] {
        expect(body, StatusCode::BAD_REQUEST, "malformed_json").await;
    }
}

#[tokio::test]
async fn unknown_fields_are_rejected_at_every_level() {
    let reply = expect(
        json!({"vehicles": [], "colour": "red"}).to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "unknown_field",
    )
    .await;
    assert!(reply.json["error"]["message"]
        .as_str()
        .unwrap()
        .contains("colour"));
    let reply = expect(
        one_vehicle(json!({"speed": 3.0})).to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "unknown_field",
    )
    .await;
    let message = reply.json["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("speed") && message.contains("vehicles[0]"),
        "{message}"
    );
    let body = json!({"method": "weighted", "prior": {"std": 1.0}, "vehicles": []});
    expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "unknown_field",
    )
    .await;
}

#[tokio::test]
async fn missing_fields_are_named() {
    let reply = expect(
        "{\"method\": \"centroid\"}",
        StatusCode::UNPROCESSABLE_ENTITY,
        "missing_field",
    )
    .await;
    assert!(reply.json["error"]["message"]
        .as_str()
        .unwrap()
        .contains("vehicles"));
    for field in ["fix", "lane_point", "normal", "half_width"] {
        let reply = expect(
            one_vehicle(json!({ field: null })).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "missing_field",
        )
        .await;
        assert!(reply.json["error"]["message"]
            .as_str()
            .unwrap()
            .contains(field));
    }
}

#[tokio::test]
async fn wrong_types_and_lengths_are_invalid_type() {
    for overrides in [
        json!({"fix": [1.0, 2.0, 3.0]}),
        json!({"fix": [1.0]}),
        json!({"fix": "12.1,-3.0"}),
        json!({"normal": [0.0, "1"]}),
        json!({"half_width": "2"}),
        json!({"two_sided": 1}),
        json!({"id": 7}),
    ] {
        expect(
            one_vehicle(overrides).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_type",
        )
        .await;
    }
    expect(
        "{\"vehicles\": {}}",
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_type",
    )
    .await;
}

#[tokio::test]
async fn empty_vehicle_list_is_no_vehicles() {
    expect(
        "{\"vehicles\": []}",
        StatusCode::UNPROCESSABLE_ENTITY,
        "no_vehicles",
    )
    .await;
}

/// JSON has no NaN or infinity; a literal beyond the f64 range is the only way to send one.
#[tokio::test]
async fn numbers_beyond_f64_are_non_finite() {
    // 2e308 written out in full: 309 digits.
    let long_huge = format!("2{}.0", "0".repeat(308));
    let template = one_vehicle(json!({})).to_string();
    for (from, to) in [
        ("12.1", "1e999"),
        ("-3.0", "-1e400"),
        ("2.0", "2e308"),
        ("10.0", long_huge.as_str()),
    ] {
        let body = template.replacen(from, to, 1);
        assert_ne!(body, template);
        expect(body, StatusCode::UNPROCESSABLE_ENTITY, "non_finite").await;
    }
}

#[tokio::test]
async fn absurd_magnitudes_are_out_of_range() {
    for overrides in [
        json!({"fix": [1e300, 0.0]}),
        json!({"lane_point": [0.0, -2e7]}),
        json!({"half_width": 1e6}),
        json!({"sigma": 1e5}),
    ] {
        expect(
            one_vehicle(overrides).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "out_of_range",
        )
        .await;
    }
}

#[tokio::test]
async fn zero_or_underflowing_normal_is_rejected() {
    for normal in [json!([0.0, 0.0]), json!([-0.0, 0.0]), json!([0.0, 1e-400])] {
        expect(
            one_vehicle(json!({ "normal": normal })).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "zero_normal",
        )
        .await;
    }
}

#[tokio::test]
async fn non_positive_half_width_is_rejected() {
    for w in [0.0, -0.0, -1.5] {
        expect(
            one_vehicle(json!({ "half_width": w })).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_half_width",
        )
        .await;
    }
}

#[tokio::test]
async fn negative_sigma_is_rejected_and_zero_accepted() {
    expect(
        one_vehicle(json!({ "sigma": -0.1 })).to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "invalid_sigma",
    )
    .await;
    let reply = estimate(&app(), one_vehicle(json!({ "sigma": 0.0 })).to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
}

#[tokio::test]
async fn too_many_vehicles_for_the_configured_limit() {
    let app = cmm_accuracy::api::router(state(limits(4, 1 << 20, 10_000), 4));
    let mut body = square_request(1.0, [0.0; 4], 0.3);
    let extra = body["vehicles"][0].clone();
    body["vehicles"].as_array_mut().unwrap().push(extra);
    let reply = estimate(&app, body.to_string()).await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "too_many_vehicles");
    assert!(reply.json["error"]["message"]
        .as_str()
        .unwrap()
        .contains("limit of 4"));
    assert_still_fine(&app).await;
}

#[tokio::test]
async fn body_over_the_configured_limit_is_413() {
    let app = cmm_accuracy::api::router(state(limits(100, 600, 10_000), 4));
    let small = square_request(1.0, [0.0; 4], 0.3).to_string();
    assert!(small.len() < 600, "{}", small.len());
    let mut big = square_request(1.0, [0.0; 4], 0.3);
    big["vehicles"][0]["id"] = json!("x".repeat(1000));
    let reply = estimate(&app, big.to_string()).await;
    reply.assert_error(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large");
    assert_still_fine(&app).await;
}

#[tokio::test]
async fn unknown_method_lists_the_valid_ones() {
    let mut body = one_vehicle(json!({}));
    body["method"] = json!("kalman");
    let reply = expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "unknown_method",
    )
    .await;
    let message = reply.json["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("centroid") && message.contains("weighted"),
        "{message}"
    );
}

#[tokio::test]
async fn wrong_or_missing_content_type_is_415() {
    let body = one_vehicle(json!({})).to_string();
    for content_type in [
        Some("text/plain"),
        Some("application/x-www-form-urlencoded"),
        Some("text/json"),
        None,
    ] {
        let app = app();
        let reply = send(
            &app,
            Method::POST,
            "/cmm/estimate",
            content_type,
            body.clone(),
        )
        .await;
        reply.assert_error(StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type");
        assert_still_fine(&app).await;
    }
    // Parameters and +json subtypes are fine.
    for content_type in [
        "application/json; charset=utf-8",
        "application/vnd.cmm+json",
    ] {
        let reply = send(
            &app(),
            Method::POST,
            "/cmm/estimate",
            Some(content_type),
            body.clone(),
        )
        .await;
        assert_eq!(
            reply.status,
            StatusCode::OK,
            "{content_type}: {}",
            reply.text
        );
    }
}

#[tokio::test]
async fn frame_errors() {
    let mut body = one_vehicle(json!({}));
    body["frame"] = json!("utm");
    expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "unknown_frame",
    )
    .await;
    body["frame"] = json!("wgs84");
    expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "missing_origin",
    )
    .await;
    body["frame"] = json!("enu");
    body["origin"] = json!({"lat": 42.0, "lon": -83.0});
    expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "field_not_applicable",
    )
    .await;
}

fn wgs84_vehicle(fix: [f64; 2], origin: Value) -> Value {
    json!({
        "frame": "wgs84",
        "origin": origin,
        "vehicles": [{"fix": fix, "lane_point": [42.28, -83.74], "normal": [0.0, 1.0], "half_width": 2.0}]
    })
}

#[tokio::test]
async fn wgs84_position_errors() {
    let origin = json!({"lat": 42.28, "lon": -83.74});
    for (fix, origin, code) in [
        ([91.0, -83.74], origin.clone(), "invalid_latitude"),
        ([42.28, -183.0], origin.clone(), "invalid_longitude"),
        (
            [42.28, -83.74],
            json!({"lat": -90.5, "lon": 0.0}),
            "invalid_latitude",
        ),
        (
            [42.28, -83.74],
            json!({"lat": 42.28, "lon": 0.0, "height_m": 1e6}),
            "invalid_height",
        ),
        // 1 degree of latitude is about 111 km, beyond the 100 km limit.
        ([43.28, -83.74], origin.clone(), "too_far_from_origin"),
    ] {
        expect(
            wgs84_vehicle(fix, origin).to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            code,
        )
        .await;
    }
}

/// Latitude and longitude exchanged in a position (or the origin) get a hint in the message.
#[tokio::test]
async fn exchanged_latitude_and_longitude_are_named() {
    let origin = json!({"lat": 42.2808, "lon": -83.7430});
    // [lon, lat] of a point 28 m from the origin: 11.8e6 m away as given.
    for (fix, origin, code) in [
        ([-83.74276, 42.28098], origin.clone(), "too_far_from_origin"),
        (
            [42.28098, -83.74276],
            json!({"lat": -83.7430, "lon": 42.2808}),
            "too_far_from_origin",
        ),
        // A longitude beyond ±90 sent as latitude is not a latitude at all.
        (
            [-122.3321, 47.6062],
            json!({"lat": 47.6062, "lon": -122.3321}),
            "invalid_latitude",
        ),
    ] {
        let body = wgs84_vehicle(fix, origin);
        let reply = estimate(&app(), body.to_string()).await;
        assert_eq!(
            reply.status,
            StatusCode::UNPROCESSABLE_ENTITY,
            "{}",
            reply.text
        );
        assert_eq!(reply.json["error"]["code"], code);
        let message = reply.json["error"]["message"].as_str().unwrap();
        assert!(
            message.contains("read as [longitude, latitude]") && message.contains("exchanged"),
            "{message}"
        );
    }
    // A position that is simply far away keeps the plain advice.
    let reply = estimate(
        &app(),
        wgs84_vehicle([43.28, -83.74], json!({"lat": 42.28, "lon": -83.74})).to_string(),
    )
    .await;
    let message = reply.json["error"]["message"].as_str().unwrap();
    assert!(
        message.ends_with("give an origin near the vehicles"),
        "{message}"
    );
}

/// WGS84 degrees sent without `"frame"` are answered in metres, with a `looks_like_wgs84`
/// warning; metric requests carry no `warnings` field.
#[tokio::test]
async fn degrees_in_the_metric_frame_get_a_warning() {
    let degrees = json!({"vehicles": [
        {"fix": [42.28080360, -83.74297697], "lane_point": [42.2808, -83.7430], "normal": [1.0, 0.0], "half_width": 1.75},
        {"fix": [42.28107008, -83.74301455], "lane_point": [42.2808, -83.74304243], "normal": [-1.0, 0.0], "half_width": 1.75},
        {"fix": [42.28081980, -83.74348493], "lane_point": [42.2808, -83.7430], "normal": [0.0, 1.0], "half_width": 1.75}
    ]});
    let reply = estimate(&app(), degrees.to_string()).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    let warnings = reply.json["warnings"].as_array().unwrap();
    assert_eq!(warnings.len(), 1);
    assert_eq!(warnings[0]["code"], "looks_like_wgs84");
    assert!(warnings[0]["message"]
        .as_str()
        .unwrap()
        .contains("\"frame\": \"wgs84\""));
    let metric = estimate(&app(), square_request(1.0, [0.0; 4], 0.3).to_string()).await;
    assert_eq!(metric.status, StatusCode::OK);
    assert!(metric.json.get("warnings").is_none(), "{}", metric.text);
}

#[tokio::test]
async fn weighted_parameters_are_validated() {
    let base = || {
        let mut body = square_request(1.0, [0.0; 4], 0.3);
        body["method"] = json!("weighted");
        body
    };
    for prior in [
        json!({"std_m": 0.0}),
        json!({"std_m": -1.0}),
        json!({"std_m": 1e300}),
        json!({"mean": [1e300, 0.0]}),
    ] {
        let mut body = base();
        body["prior"] = prior;
        expect(
            body.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_prior",
        )
        .await;
    }
    for eps in [1.0, -0.01, 1.5] {
        let mut body = base();
        body["outlier_probability"] = json!(eps);
        expect(
            body.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_outlier_probability",
        )
        .await;
        let mut body = base();
        body["vehicles"][2]["outlier_probability"] = json!(eps);
        let reply = expect(
            body.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_outlier_probability",
        )
        .await;
        assert!(reply.json["error"]["message"]
            .as_str()
            .unwrap()
            .contains("vehicles[2]"));
    }
}

#[tokio::test]
async fn weighted_only_fields_are_rejected_for_centroid() {
    for (path, value) in [
        ("prior", json!({"std_m": 2.0})),
        ("outlier_probability", json!(0.1)),
    ] {
        let mut body = square_request(1.0, [0.0; 4], 0.3);
        body[path] = value;
        expect(
            body.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "field_not_applicable",
        )
        .await;
    }
    let mut body = square_request(1.0, [0.0; 4], 0.3);
    body["vehicles"][1]["outlier_probability"] = json!(0.1);
    expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "field_not_applicable",
    )
    .await;
}

#[tokio::test]
async fn unknown_route_is_json_404_and_wrong_method_json_405() {
    let app = app();
    let reply = send(&app, Method::GET, "/no/such/route", None, Body::empty()).await;
    reply.assert_error(StatusCode::NOT_FOUND, "not_found");
    let reply = send(&app, Method::GET, "/cmm/estimate", None, Body::empty()).await;
    reply.assert_error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed");
    let reply = send(&app, Method::DELETE, "/healthz", None, Body::empty()).await;
    reply.assert_error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed");
    // The Swagger UI answers a missing asset with an empty 404; the router's last-resort
    // converter turns it into the JSON error shape.
    let reply = send(
        &app,
        Method::GET,
        "/docs/no-such-asset.js",
        None,
        Body::empty(),
    )
    .await;
    reply.assert_error(StatusCode::NOT_FOUND, "not_found");
    assert_still_fine(&app).await;
}

/// A body that never arrives: the request times out with a JSON 503 and the service goes on.
#[tokio::test]
async fn slow_request_times_out_with_json_503() {
    struct NeverEnds;
    impl axum::body::HttpBody for NeverEnds {
        type Data = axum::body::Bytes;
        type Error = std::convert::Infallible;
        fn poll_frame(
            self: std::pin::Pin<&mut Self>,
            _: &mut std::task::Context<'_>,
        ) -> std::task::Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
            std::task::Poll::Pending
        }
    }
    let app = cmm_accuracy::api::router(state(limits(100, 1 << 20, 50), 4));
    let request = Request::builder()
        .method(Method::POST)
        .uri("/cmm/estimate")
        .header("content-type", "application/json")
        .body(Body::new(NeverEnds))
        .unwrap();
    let reply = send_request(&app, request).await;
    reply.assert_error(StatusCode::SERVICE_UNAVAILABLE, "request_timeout");
    assert_still_fine(&app).await;
}

#[tokio::test]
async fn request_ids_are_echoed_or_generated() {
    let app = app();
    let request = Request::builder()
        .uri("/healthz")
        .header("x-request-id", "my-id-42")
        .body(Body::empty())
        .unwrap();
    let reply = send_request(&app, request).await;
    assert_eq!(reply.headers["x-request-id"], "my-id-42");
    let first = send(&app, Method::GET, "/healthz", None, Body::empty()).await;
    let second = send(&app, Method::GET, "/healthz", None, Body::empty()).await;
    let (a, b) = (
        &first.headers["x-request-id"],
        &second.headers["x-request-id"],
    );
    assert!(a.len() >= 32 && a != b, "{a:?} {b:?}");
    // Errors carry it too.
    let reply = estimate(&app, "{").await;
    assert!(reply.headers.contains_key("x-request-id"));
}

#[tokio::test]
async fn particle_settings_are_validated() {
    for settings in [
        json!({"particles": 0}),
        json!({"particles": 1_000_000}),
        json!({"half_width_m": -1.0}),
        json!({"half_width_m": 0.0}),
        json!({"center": [1e300, 0.0]}),
    ] {
        let mut body = square_request(1.0, [0.0; 4], 0.3);
        body["method"] = json!("particle");
        body["particle"] = settings;
        expect(
            body.to_string(),
            StatusCode::UNPROCESSABLE_ENTITY,
            "invalid_particle_settings",
        )
        .await;
    }
    let mut body = square_request(1.0, [0.0; 4], 0.3);
    body["particle"] = json!({"particles": 10});
    expect(
        body.to_string(),
        StatusCode::UNPROCESSABLE_ENTITY,
        "field_not_applicable",
    )
    .await;
}
