//! The HTTP error type: every error response is
//! `{"error": {"code": "...", "message": "..."}}` with a 4xx/5xx status.
//! Domain errors are mapped to HTTP here and nowhere else.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

/// An error as returned to HTTP clients.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{code}: {message}")]
pub struct ApiError {
    pub status: StatusCode,
    /// Stable machine-readable code, e.g. `zero_normal`.
    pub code: &'static str,
    /// Human-readable explanation.
    pub message: String,
    /// Seconds for a `Retry-After` header (503 responses).
    pub retry_after_s: Option<u64>,
}

/// Body of every error response.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

/// The error object.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorDetail {
    /// Stable machine-readable code (snake_case). Clients may switch on it.
    pub code: String,
    /// Human-readable explanation; wording may change between versions.
    pub message: String,
}

impl ApiError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
            retry_after_s: None,
        }
    }
    /// 400 Bad Request.
    pub fn bad_request(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, code, message)
    }
    /// 422 Unprocessable Entity: well-formed JSON whose values are unacceptable.
    pub fn unprocessable(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, code, message)
    }
    /// 503 with `Retry-After`: the compute pool is saturated.
    pub fn overloaded(retry_after_s: u64) -> Self {
        Self {
            retry_after_s: Some(retry_after_s),
            ..Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "overloaded",
                "the compute pool is saturated; retry later",
            )
        }
    }
    /// 500: a bug or a panic inside a computation. The service stays up.
    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_string(),
                message: self.message,
            },
        };
        let mut response = (self.status, axum::Json(body)).into_response();
        if let Some(seconds) = self.retry_after_s {
            if let Ok(value) = HeaderValue::from_str(&seconds.to_string()) {
                response.headers_mut().insert(header::RETRY_AFTER, value);
            }
        }
        response
    }
}

impl From<crate::estimator::EstimatorError> for ApiError {
    fn from(err: crate::estimator::EstimatorError) -> Self {
        ApiError::unprocessable(err.code(), err.to_string())
    }
}

impl From<crate::geodesy::GeodesyError> for ApiError {
    fn from(err: crate::geodesy::GeodesyError) -> Self {
        ApiError::unprocessable(err.code(), err.to_string())
    }
}

impl From<crate::theory::TheoryError> for ApiError {
    fn from(err: crate::theory::TheoryError) -> Self {
        ApiError::unprocessable(err.code(), err.to_string())
    }
}

impl From<crate::render::RenderError> for ApiError {
    fn from(err: crate::render::RenderError) -> Self {
        use crate::render::RenderError as R;
        match &err {
            R::InvalidOption { .. } => ApiError::bad_request(err.code(), err.to_string()),
            R::Encoding { .. } => {
                tracing::error!(error = %err, "rendering failed");
                ApiError::internal("the response could not be rendered")
            }
        }
    }
}

impl From<crate::traffic::TrafficError> for ApiError {
    fn from(err: crate::traffic::TrafficError) -> Self {
        use crate::traffic::TrafficError as T;
        let status = match &err {
            T::InvalidLatitude(_)
            | T::InvalidLongitude(_)
            | T::InvalidTime(_)
            | T::InvalidBbox(_)
            | T::InvalidParameter { .. } => StatusCode::BAD_REQUEST,
            T::OutsideCoverage { .. }
            | T::NTooLarge { .. }
            | T::KTooLarge { .. }
            | T::BboxTooLarge { .. }
            | T::BatchTooLarge { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, err.code(), err.to_string())
    }
}
