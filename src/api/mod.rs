//! The HTTP layer: routing, request parsing and validation, error mapping. Handlers are thin:
//! they parse, validate, call a domain module on the [`pool::ComputePool`] and map errors.
//!
//! [`router`] assembles every module's routes and the cross-cutting layers: request ids
//! (`x-request-id`, generated when absent and echoed back), structured request logs, the
//! request timeout (503 `request_timeout`), the body limit (413 `payload_too_large`), JSON 404
//! and 405, and a last-resort conversion of any non-JSON error response into the JSON error
//! shape.

pub mod accuracy;
pub mod error;
pub mod estimate;
pub mod health;
pub mod json;
pub mod openapi;
pub mod pool;
pub mod state;
pub mod theory;

use std::time::Duration;

use axum::body::Body;
use axum::extract::{DefaultBodyLimit, Request};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::Router;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};

use error::ApiError;
use state::AppState;

/// Largest non-JSON error body read by the fallback converter, bytes.
const MAX_FOREIGN_ERROR_BODY: usize = 64 * 1024;

/// The complete service. Other modules add their routes with one `.merge(module::routes())`
/// line each, where `routes() -> Router<AppState>`.
pub fn router(state: AppState) -> Router {
    let limits = state.limits.clone();
    let timeout = Duration::from_millis(limits.request_timeout_ms.max(1));
    Router::new()
        .merge(health::routes())
        .merge(estimate::routes())
        .merge(openapi::routes())
        .merge(theory::routes())
        .merge(accuracy::routes())
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(limits.max_body_bytes))
        .layer(middleware::from_fn(json_error_bodies))
        .layer(middleware::from_fn(move |req: Request, next: Next| {
            request_timeout(timeout, req, next)
        }))
        .layer(PropagateRequestIdLayer::x_request_id())
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request<Body>| {
                    let request_id = req
                        .headers()
                        .get("x-request-id")
                        .and_then(|v| v.to_str().ok())
                        .unwrap_or("-");
                    tracing::info_span!(
                        "request",
                        method = %req.method(),
                        path = %req.uri().path(),
                        request_id = %request_id,
                    )
                })
                .on_response(
                    DefaultOnResponse::new()
                        .level(tracing::Level::INFO)
                        .latency_unit(tower_http::LatencyUnit::Micros),
                ),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .with_state(state)
}

async fn not_found(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not_found",
        format!("no route for {} {}", req.method(), req.uri().path()),
    )
}

async fn method_not_allowed(req: Request) -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("{} is not allowed on {}", req.method(), req.uri().path()),
    )
}

/// Fails the request with 503 `request_timeout` when it takes longer than `timeout`. Work
/// already on the compute pool runs to completion (and keeps its admission permit until then).
async fn request_timeout(timeout: Duration, req: Request, next: Next) -> Response {
    match tokio::time::timeout(timeout, next.run(req)).await {
        Ok(response) => response,
        Err(_) => ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "request_timeout",
            format!(
                "the request took longer than {} ms (serve --request-timeout-ms)",
                timeout.as_millis()
            ),
        )
        .into_response(),
    }
}

/// Rewrites any 4xx/5xx response that is not already JSON (e.g. a rejection of a plain
/// axum extractor in some handler) into the `{"error": {"code", "message"}}` shape, with a
/// code derived from the status and the original text as message.
async fn json_error_bodies(req: Request, next: Next) -> Response {
    let response = next.run(req).await;
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if is_json {
        return response;
    }
    let (parts, body) = response.into_parts();
    let text = match axum::body::to_bytes(body, MAX_FOREIGN_ERROR_BODY).await {
        Ok(bytes) if !bytes.is_empty() => String::from_utf8_lossy(&bytes).into_owned(),
        _ => status
            .canonical_reason()
            .unwrap_or("request failed")
            .to_string(),
    };
    let code = match status {
        StatusCode::BAD_REQUEST => "bad_request",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::REQUEST_TIMEOUT => "request_timeout",
        StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        StatusCode::UNPROCESSABLE_ENTITY => "invalid_request",
        StatusCode::SERVICE_UNAVAILABLE => "unavailable",
        s if s.is_server_error() => "internal",
        _ => "client_error",
    };
    let mut rewritten = ApiError::new(status, code, text).into_response();
    // Keep headers such as Retry-After or Allow; the body and its type are new.
    for (name, value) in parts.headers.iter() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            rewritten.headers_mut().insert(name.clone(), value.clone());
        }
    }
    rewritten.headers_mut().insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/json"),
    );
    rewritten
}
