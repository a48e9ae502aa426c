//! The OpenAPI document (utoipa) and the offline Swagger UI.
//!
//! Other modules contribute their own `#[derive(OpenApi)]` struct and are merged in
//! [`openapi`]. The checked-in copy `openapi/openapi.json` is compared with the generated
//! document by `tests/openapi_drift.rs`; regenerate it with
//! `cargo run --release -- openapi > openapi/openapi.json` (or
//! `UPDATE_OPENAPI=1 cargo test --release --test openapi_drift`).

use axum::Router;
use utoipa::OpenApi;
use utoipa_swagger_ui::SwaggerUi;

use super::error::{ErrorBody, ErrorDetail};
use super::state::AppState;
use super::{estimate, health, metrics};

/// The service's own endpoints.
#[derive(OpenApi)]
#[openapi(
    info(
        title = "cmm-accuracy",
        description = "Cooperative map matching (CMM) of connected vehicles: exact common-error \
                       estimation and accuracy prediction. Positions are metres in a local \
                       east/north frame unless a request says `\"frame\": \"wgs84\"`. Every \
                       error is `{\"error\": {\"code\", \"message\"}}`."
    ),
    paths(
        estimate::estimate,
        health::healthz,
        health::readyz,
        health::stats,
        metrics::metrics_handler
    ),
    components(schemas(ErrorBody, ErrorDetail, estimate::CoordinateM)),
    tags(
        (name = "cmm", description = "Common-error estimation"),
        (name = "ops", description = "Probes, counters and Prometheus metrics"),
    )
)]
pub struct ApiDoc;

/// The complete document: [`ApiDoc`] plus every other module's paths.
pub fn openapi() -> utoipa::openapi::OpenApi {
    #[allow(unused_mut)]
    let mut doc = ApiDoc::openapi();
    doc.merge(super::theory::TheoryApi::openapi());
    doc.merge(super::accuracy::AccuracyApi::openapi());
    doc
}

/// The document as pretty-printed JSON with a trailing newline (the checked-in form).
pub fn openapi_json() -> String {
    let mut text = openapi()
        .to_pretty_json()
        .unwrap_or_else(|err| format!("{{\"error\": \"{err}\"}}"));
    text.push('\n');
    text
}

/// `/openapi.json` and the Swagger UI at `/docs` (assets vendored into the binary).
pub fn routes() -> Router<AppState> {
    Router::new().merge(SwaggerUi::new("/docs").url("/openapi.json", openapi()))
}
