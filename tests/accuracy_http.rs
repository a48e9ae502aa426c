//! `/accuracy` over HTTP (via `tower::ServiceExt::oneshot`): answers, caching, batch, maps and
//! every error code.

use std::sync::{Arc, OnceLock};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use axum::Router;
use cmm_accuracy::api::accuracy;
use cmm_accuracy::api::pool::ComputePool;
use cmm_accuracy::api::state::{AppState, Limits};
use cmm_accuracy::traffic::AccuracyService;
use http_body_util::BodyExt;
use tower::ServiceExt;

fn service() -> Arc<AccuracyService> {
    static SERVICE: OnceLock<Arc<AccuracyService>> = OnceLock::new();
    SERVICE
        .get_or_init(|| Arc::new(AccuracyService::embedded_default().unwrap()))
        .clone()
}

fn app_with(traffic: Option<Arc<AccuracyService>>) -> Router {
    let state = AppState::with_pool(Limits::default(), ComputePool::new(8, 1), traffic);
    accuracy::routes().with_state(state)
}

fn app() -> Router {
    app_with(Some(service()))
}

async fn send(app: Router, req: Request<Body>) -> (StatusCode, String, Vec<u8>) {
    let resp = app.oneshot(req).await.unwrap();
    let status = resp.status();
    let ctype = resp
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let body = resp
        .into_body()
        .collect()
        .await
        .unwrap()
        .to_bytes()
        .to_vec();
    (status, ctype, body)
}

async fn get(uri: &str) -> (StatusCode, serde_json::Value) {
    let (status, _, body) = send(app(), Request::get(uri).body(Body::empty()).unwrap()).await;
    (status, serde_json::from_slice(&body).unwrap())
}

fn code(v: &serde_json::Value) -> &str {
    v["error"]["code"].as_str().unwrap_or("<none>")
}

const DOWNTOWN: &str = "lat=42.2808&lon=-83.7430";
const MONDAY_8AM: &str = "time=2013-04-15T08:30:00-04:00";

#[tokio::test]
async fn downtown_prediction_names_its_distribution() {
    let (status, v) = get(&format!("/accuracy?{DOWNTOWN}&{MONDAY_8AM}&k=40&seed=3")).await;
    assert_eq!(status, StatusCode::OK, "{v}");
    assert_eq!(v["distribution"], "synthetic-ann-arbor-v1");
    assert_eq!(v["time_bin"]["hour_of_week"], 8);
    assert_eq!(v["time_bin"]["weekday"], "Monday");
    assert_eq!(v["params"]["k"], 40);
    assert_eq!(v["params"]["radius_m"], 1609.344);
    assert_eq!(v["n_source"], "distribution");
    let n = v["n_vehicles"].as_u64().unwrap();
    let equipped = v["equipped_in_range"].as_f64().unwrap();
    assert_eq!(n, (equipped / 0.03).round() as u64);
    assert!(n > 100, "{v}");
    let rms = v["rms_m"].as_f64().unwrap();
    assert!(rms > 0.0 && rms < 3.0);
    assert!(v["p50_m"].as_f64().unwrap() <= v["p95_m"].as_f64().unwrap());
}

#[tokio::test]
async fn same_bin_is_served_from_cache() {
    let svc = Arc::new(AccuracyService::embedded_default().unwrap());
    let uri = format!("/accuracy?{DOWNTOWN}&n=50&k=20&seed=9&time=2013-04-16T14:10:00-04:00");
    let first = send(
        app_with(Some(svc.clone())),
        Request::get(&uri).body(Body::empty()).unwrap(),
    )
    .await;
    // Same hour bin, written in UTC: a hit.
    let uri2 = format!("/accuracy?{DOWNTOWN}&n=50&k=20&seed=9&time=2013-04-16T18:50:00Z");
    let second = send(
        app_with(Some(svc.clone())),
        Request::get(&uri2).body(Body::empty()).unwrap(),
    )
    .await;
    assert_eq!(first.0, StatusCode::OK);
    assert_eq!(first.2, second.2);
    let (_, _, stats) = send(
        app_with(Some(svc)),
        Request::get("/accuracy/cache").body(Body::empty()).unwrap(),
    )
    .await;
    let stats: serde_json::Value = serde_json::from_slice(&stats).unwrap();
    assert_eq!(stats["hits"], 1);
    assert_eq!(stats["misses"], 1);
    assert_eq!(stats["entries"], 1);
}

#[tokio::test]
async fn dst_picks_the_local_hour() {
    // 2013-11-03 05:30Z is 01:30 EDT, 06:30Z is 01:30 EST: both Sunday 01:00 (bin 145).
    for t in ["2013-11-03T05:30:00Z", "2013-11-03T06:30:00Z"] {
        let (status, v) = get(&format!("/accuracy?{DOWNTOWN}&n=10&k=5&time={t}")).await;
        assert_eq!(status, StatusCode::OK);
        assert_eq!(v["time_bin"]["hour_of_week"], 145, "{t}");
    }
}

#[tokio::test]
async fn every_error_code() {
    let cases = [
        (
            format!("/accuracy?lat=95&lon=-83.74&{MONDAY_8AM}"),
            400,
            "invalid_latitude",
        ),
        (
            format!("/accuracy?lat=abc&lon=-83.74&{MONDAY_8AM}"),
            400,
            "invalid_latitude",
        ),
        (
            format!("/accuracy?lat=42.28&lon=-200&{MONDAY_8AM}"),
            400,
            "invalid_longitude",
        ),
        (
            format!("/accuracy?lat=40.0&lon=-80.0&{MONDAY_8AM}"),
            422,
            "outside_coverage",
        ),
        (
            format!("/accuracy?{DOWNTOWN}&time=2013-04-15T08:30:00"),
            400,
            "invalid_time",
        ),
        (
            format!("/accuracy?{DOWNTOWN}&time=yesterday"),
            400,
            "invalid_time",
        ),
        (format!("/accuracy?{DOWNTOWN}"), 400, "invalid_time"),
        (
            format!("/accuracy?{DOWNTOWN}&{MONDAY_8AM}&n=1000000000"),
            422,
            "n_too_large",
        ),
        (
            format!("/accuracy?{DOWNTOWN}&{MONDAY_8AM}&k=100000"),
            422,
            "k_too_large",
        ),
        (
            format!("/accuracy?{DOWNTOWN}&{MONDAY_8AM}&radius_m=-1"),
            400,
            "invalid_parameter",
        ),
        (
            format!("/accuracy?{DOWNTOWN}&{MONDAY_8AM}&n=ten"),
            400,
            "invalid_parameter",
        ),
        (
            format!("/accuracy/map?{MONDAY_8AM}&cell_m=50"),
            422,
            "bbox_too_large",
        ),
        (
            format!("/accuracy/map?{MONDAY_8AM}&bbox=1,2,3"),
            400,
            "invalid_bbox",
        ),
        (
            format!("/accuracy/map?{MONDAY_8AM}&bbox=-80,40,-79,41"),
            422,
            "outside_coverage",
        ),
        (
            format!("/accuracy/map?{MONDAY_8AM}&format=tiff"),
            400,
            "invalid_format",
        ),
        (
            "/accuracy/map?time=2013-04-15".to_string(),
            400,
            "invalid_time",
        ),
    ];
    for (uri, status, expected) in cases {
        let (s, v) = get(&uri).await;
        assert_eq!((s.as_u16(), code(&v)), (status, expected), "{uri}: {v}");
        assert!(v["error"]["message"].as_str().unwrap().len() > 10);
    }
    let (_, v) = get(&format!("/accuracy?lat=40.0&lon=-80.0&{MONDAY_8AM}")).await;
    let message = v["error"]["message"].as_str().unwrap();
    assert!(
        message.contains("42.2197") && message.contains("-83.6701"),
        "{message}"
    );
}

#[tokio::test]
async fn not_ready_without_distribution() {
    for uri in [
        format!("/accuracy?{DOWNTOWN}&{MONDAY_8AM}"),
        format!("/accuracy/map?{MONDAY_8AM}"),
        "/accuracy/cache".to_string(),
    ] {
        let (status, _, body) = send(
            app_with(None),
            Request::get(&uri).body(Body::empty()).unwrap(),
        )
        .await;
        let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        assert_eq!(
            (status, code(&v)),
            (StatusCode::SERVICE_UNAVAILABLE, "not_ready")
        );
    }
}

fn post(body: String) -> Request<Body> {
    Request::post("/accuracy")
        .header("content-type", "application/json")
        .body(Body::from(body))
        .unwrap()
}

#[tokio::test]
async fn batch_answers_each_query_or_its_error() {
    let body = serde_json::json!({"queries": [
        {"lat": 42.2808, "lon": -83.7430, "time": "2013-04-13T14:00:00-04:00", "n": 30, "k": 10},
        {"lat": 41.0, "lon": -83.7430, "time": "2013-04-13T14:00:00-04:00"},
    ]});
    let (status, _, out) = send(app(), post(body.to_string())).await;
    assert_eq!(status, StatusCode::OK);
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 2);
    assert_eq!(results[0]["n_vehicles"], 30);
    assert_eq!(results[0]["time_bin"]["weekday"], "Saturday");
    assert_eq!(code(&results[1]), "outside_coverage");

    let many: Vec<serde_json::Value> = (0..10_001)
        .map(|_| serde_json::json!({"lat": 42.28, "lon": -83.74, "time": "2013-04-13T14:00:00Z"}))
        .collect();
    let (status, _, out) = send(
        app(),
        post(serde_json::json!({"queries": many}).to_string()),
    )
    .await;
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(
        (status, code(&v)),
        (StatusCode::UNPROCESSABLE_ENTITY, "batch_too_large")
    );

    let (status, _, out) = send(app(), post("{\"queries\": [".into())).await;
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    assert_eq!(
        (status, code(&v)),
        (StatusCode::BAD_REQUEST, "malformed_json")
    );
}

#[tokio::test]
async fn maps_render_as_png_and_geojson() {
    let bbox = "bbox=-83.76,42.27,-83.72,42.29";
    let uri = format!("/accuracy/map?{MONDAY_8AM}&{bbox}&cell_m=800&k=8");
    let (status, ctype, png) = send(app(), Request::get(&uri).body(Body::empty()).unwrap()).await;
    assert_eq!(status, StatusCode::OK, "{}", String::from_utf8_lossy(&png));
    assert_eq!(ctype, "image/png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let uri = format!("/accuracy/map?{MONDAY_8AM}&{bbox}&cell_m=800&k=8&format=geojson");
    let (status, ctype, body) = send(app(), Request::get(&uri).body(Body::empty()).unwrap()).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(ctype, "application/geo+json");
    let v: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(v["type"], "FeatureCollection");
    let cols = v["properties"]["cols"].as_u64().unwrap();
    let rows = v["properties"]["rows"].as_u64().unwrap();
    assert_eq!(v["features"].as_array().unwrap().len() as u64, cols * rows);
    // 0.04° of longitude at 42.27° N is ≈ 3.3 km: 5 cells of 800 m.
    assert_eq!(cols, 5);
    assert_eq!(v["properties"]["distribution"], "synthetic-ann-arbor-v1");
}

#[test]
fn openapi_document_lists_the_routes() {
    use utoipa::OpenApi;
    let doc = serde_json::to_value(accuracy::AccuracyApi::openapi()).unwrap();
    for path in ["/accuracy", "/accuracy/map", "/accuracy/cache"] {
        assert!(doc["paths"][path].is_object(), "{path} missing");
    }
    assert!(doc["paths"]["/accuracy"]["post"].is_object());
    assert!(doc["components"]["schemas"]["AccuracyResult"].is_object());
}

/// Found by schemathesis: serde builds a struct from an array of its fields, so `[[]]` was
/// answered 200 `{"results": []}`. A body that is not a JSON object is a schema error.
#[tokio::test]
async fn a_body_that_is_not_an_object_is_refused() {
    for body in ["[[]]", "[]", "7", "\"queries\""] {
        let (status, _, bytes) = send(app(), post(body.to_string())).await;
        let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
        assert_eq!(code(&v), "invalid_type", "{body}");
    }
}
