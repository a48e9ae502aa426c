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
pub mod metrics;
pub mod openapi;
pub mod pool;
pub mod query;
pub mod server;
pub mod state;
pub mod stats;
pub mod theory;

use std::pin::Pin;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::body::{Body, Bytes, HttpBody};
use axum::extract::{DefaultBodyLimit, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::Router;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::{DefaultOnResponse, TraceLayer};

use error::{ApiError, ErrorCode};
use json::payload_too_large;
use state::AppState;
use stats::bump;

/// Largest non-JSON error body read by the fallback converter, bytes.
const MAX_FOREIGN_ERROR_BODY: usize = 64 * 1024;

/// The complete service. Other modules add their routes with one `.merge(module::routes())`
/// line each, where `routes() -> Router<AppState>`.
pub fn router(state: AppState) -> Router {
    let limits = state.limits.clone();
    Router::new()
        .merge(health::routes())
        .merge(estimate::routes())
        .merge(openapi::routes())
        .merge(theory::routes())
        .merge(accuracy::routes())
        .merge(metrics::routes())
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(DefaultBodyLimit::max(limits.max_body_bytes))
        .layer(middleware::from_fn(json_error_bodies))
        .layer(middleware::from_fn_with_state(state.clone(), deadline))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            connection_hygiene,
        ))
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
                )
                // No ERROR line per 5xx: under overload that is one line per shed request.
                // Shed and timed-out requests are counted and logged at a limited rate
                // (`stats`); 500s are logged where they arise (`ApiError::internal`).
                .on_failure(()),
        )
        .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            metrics::track,
        ))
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

/// Answers 503 `request_timeout` when the request takes longer than `--request-timeout-ms`,
/// and 503 `shutting_down` when the shutdown grace period ends first. Either way the inner
/// future is dropped, which cancels its pool work (see [`pool::ComputePool::run_cancellable`]).
async fn deadline(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let timeout = Duration::from_millis(state.limits.request_timeout_ms.max(1));
    tokio::select! {
        response = next.run(req) => response,
        _ = tokio::time::sleep(timeout) => {
            state.counters.timed_out.note();
            ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "request_timeout",
                format!(
                    "the request took longer than {} ms (serve --request-timeout-ms); its work was cancelled",
                    timeout.as_millis()
                ),
            )
            .into_response()
        }
        _ = state.shutdown.wait_for_cut() => {
            bump(&state.counters.cut_at_shutdown);
            let mut response = ApiError::shutting_down().into_response();
            response.headers_mut().insert(header::CONNECTION, HeaderValue::from_static("close"));
            response
        }
    }
}

/// A request body that records when it has been read to the end.
struct TrackedBody {
    inner: Body,
    finished: Arc<AtomicBool>,
}

impl HttpBody for TrackedBody {
    type Data = Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, axum::Error>>> {
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        if let Poll::Ready(None) = polled {
            self.finished.store(true, Ordering::Relaxed);
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// Adds `Connection: close` to a response sent before the request body was read to the end
/// (an early 413 or 415, a timeout during upload): the server closes such a connection
/// rather than drain an unbounded body, and the header tells the client so. Also counts the
/// responses whose code the counters track (`too_expensive`).
async fn connection_hygiene(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let declared = req
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    if declared.is_some_and(|length| length > state.limits.max_body_bytes as u64) {
        // Refused before a byte of the body is read, not after the limit has been read.
        let mut response = payload_too_large().into_response();
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        return response;
    }
    let (parts, body) = req.into_parts();
    let finished = Arc::new(AtomicBool::new(body.is_end_stream()));
    let tracked = Body::new(TrackedBody {
        inner: body,
        finished: Arc::clone(&finished),
    });
    let mut response = next.run(Request::from_parts(parts, tracked)).await;
    if !finished.load(Ordering::Relaxed) {
        response
            .headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
    }
    if let Some(ErrorCode("too_expensive")) = response.extensions().get::<ErrorCode>() {
        bump(&state.counters.too_expensive);
    }
    response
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
    let error = if status == StatusCode::INTERNAL_SERVER_ERROR {
        // Logged, and answered with the generic message.
        ApiError::internal(text)
    } else {
        ApiError::new(status, code, text)
    };
    let mut rewritten = error.into_response();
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
