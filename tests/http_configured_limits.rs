//! The `/accuracy` limits set through `serve` flags are the ones the service enforces.

mod http_support;

use axum::http::{Method, StatusCode};
use clap::Parser;
use cmm_accuracy::api::router;
use cmm_accuracy::cli::serve::{build_state, ServeArgs};

#[derive(Parser)]
struct Command {
    #[command(flatten)]
    serve: ServeArgs,
}

#[tokio::test]
async fn accuracy_limits_come_from_the_serve_flags() {
    let args = Command::try_parse_from([
        "serve",
        "--accuracy-max-batch",
        "1",
        "--accuracy-max-k",
        "10",
        "--accuracy-max-n",
        "30",
        "--accuracy-max-map-cells",
        "4",
        "--accuracy-cache-entries",
        "8",
    ])
    .expect("flags parse");
    let app = router(build_state(&args.serve).expect("state builds"));
    let at = "lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00-04:00";

    let reply =
        http_support::send(&app, Method::GET, &format!("/accuracy?{at}&k=11"), None, "").await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "k_too_large");
    let reply = http_support::send(
        &app,
        Method::GET,
        &format!("/accuracy?{at}&n=31&k=10"),
        None,
        "",
    )
    .await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "n_too_large");
    let reply = http_support::send(
        &app,
        Method::GET,
        "/accuracy/map?time=2013-04-15T08:30:00-04:00&format=geojson&k=8",
        None,
        "",
    )
    .await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "bbox_too_large");
    let query =
        r#"{"lat":42.2808,"lon":-83.7430,"time":"2013-04-13T14:00:00-04:00","n":20,"k":10}"#;
    let reply = http_support::send(
        &app,
        Method::POST,
        "/accuracy",
        Some("application/json"),
        format!(r#"{{"queries":[{query},{query}]}}"#),
    )
    .await;
    reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "batch_too_large");
    // Within every limit the same service answers, and the distribution's N is capped at 30.
    let reply =
        http_support::send(&app, Method::GET, &format!("/accuracy?{at}&k=10"), None, "").await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.text);
    assert_eq!(reply.json["n_vehicles"], 30, "{}", reply.text);
    assert_eq!(reply.json["n_source"], "distribution_capped");
}
