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
    /// 503 `shutting_down` with `Retry-After`: the server is stopping (the request was cut
    /// at the end of the shutdown grace period, or arrived after it).
    pub fn shutting_down() -> Self {
        Self {
            retry_after_s: Some(1),
            ..Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "shutting_down",
                "the server is shutting down; retry on another instance",
            )
        }
    }
    /// 500: a bug or a panic inside a computation. The service stays up. `detail` goes to
    /// the log (ERROR, inside the request's span with its request id), never to the client,
    /// which gets [`INTERNAL_MESSAGE`].
    pub fn internal(detail: impl Into<String>) -> Self {
        let detail = detail.into();
        tracing::error!(detail = %detail, "internal error");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            INTERNAL_MESSAGE,
        )
    }
}

/// The message of every 500 response; the details are logged.
pub const INTERNAL_MESSAGE: &str =
    "internal error; the details are in the server log under this request's x-request-id";

/// The `code` of an error response, as a response extension (read by the middleware that
/// keeps the counters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorCode(pub &'static str);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let code = self.code;
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_string(),
                message: self.message,
            },
        };
        let mut response = (self.status, axum::Json(body)).into_response();
        response.extensions_mut().insert(ErrorCode(code));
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
        use crate::estimator::EstimatorError as E;
        let status = match &err {
            E::NoVehicles
            | E::TooManyVehicles { .. }
            | E::NonFinite { .. }
            | E::ZeroNormal { .. }
            | E::NonPositiveHalfWidth { .. }
            | E::NegativeSigma { .. }
            | E::OutOfRange { .. }
            | E::InvalidPrior { .. }
            | E::InvalidOutlierProbability { .. }
            | E::OutlierOverrideCount { .. }
            | E::InvalidParticleSettings { .. }
            | E::HalfWidthTooSmall { .. }
            | E::PriorOutOfRange { .. }
            // The input is valid but numerically degenerate for the estimator: the client can
            // change it (or use `centroid`), so a 4xx, with its own code.
            | E::NotConverged { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            // Like the other layers' cancellations: rarely read (the request timed out or the
            // client left); at shutdown the pool answers `shutting_down` instead.
            E::Cancelled => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError::new(status, err.code(), err.to_string())
    }
}

impl From<crate::estimator::input::InputError> for ApiError {
    /// Every invalid input is a 422 with the domain's code and message; the estimator
    /// layer's own checks keep their mapping.
    fn from(err: crate::estimator::input::InputError) -> Self {
        use crate::estimator::input::InputError as I;
        match err {
            I::Estimator { source, .. } => ApiError::from(source),
            I::UnknownMethod { .. }
            | I::UnknownFrame { .. }
            | I::NotApplicable { .. }
            | I::MissingOrigin
            | I::Position { .. }
            | I::TooFarFromOrigin { .. }
            | I::OutlierProbability { .. }
            | I::PriorMean { .. }
            | I::PriorStd { .. }
            | I::ParticleCount { .. }
            | I::ParticleEvaluations { .. }
            | I::ParticleCenter { .. }
            | I::ParticleHalfWidth { .. } => ApiError::unprocessable(err.code(), err.to_string()),
        }
    }
}

impl From<crate::geodesy::GeodesyError> for ApiError {
    fn from(err: crate::geodesy::GeodesyError) -> Self {
        ApiError::unprocessable(err.code(), err.to_string())
    }
}

impl From<crate::theory::TheoryError> for ApiError {
    fn from(err: crate::theory::TheoryError) -> Self {
        use crate::theory::TheoryError as T;
        let status = match &err {
            T::InvalidN { .. }
            | T::TooManySamples { .. }
            | T::InvalidSigma { .. }
            | T::InvalidHalfWidth { .. }
            | T::InvalidRoads(_)
            | T::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            T::Cancelled => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError::new(status, err.code(), err.to_string())
    }
}

impl From<crate::cancel::Cancelled> for ApiError {
    fn from(err: crate::cancel::Cancelled) -> Self {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "request_timeout",
            err.to_string(),
        )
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

impl From<crate::traffic::QueryError> for ApiError {
    fn from(err: crate::traffic::QueryError) -> Self {
        use crate::traffic::QueryError as T;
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
            | T::BatchTooLarge { .. }
            | T::TooExpensive { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            // The token is cancelled when the request timed out or the client left, so this
            // answer is rarely read; at shutdown the pool answers `shutting_down` instead.
            T::Cancelled => StatusCode::SERVICE_UNAVAILABLE,
        };
        ApiError::new(status, err.code(), err.to_string())
    }
}

impl From<crate::traffic::DistributionError> for ApiError {
    /// A distribution that cannot be read or built is the server's fault: a logged 500.
    fn from(err: crate::traffic::DistributionError) -> Self {
        use crate::traffic::DistributionError as D;
        match &err {
            D::Io { .. }
            | D::BadMagic
            | D::UnsupportedVersion { .. }
            | D::Truncated { .. }
            | D::ChecksumMismatch { .. }
            | D::Malformed(_) => ApiError::internal(err.to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traffic::{BoundingBox, DistributionError, QueryError};

    /// Every file error is the server's fault: a generic 500 whose message names no path
    /// and no detail (they go to the log).
    #[test]
    fn a_distribution_error_is_a_generic_500() {
        let errors = [
            DistributionError::Io {
                path: "/secret/path.dist".into(),
                source: std::io::Error::other("disk on fire"),
            },
            DistributionError::BadMagic,
            DistributionError::UnsupportedVersion {
                found: 9,
                supported: 2,
            },
            DistributionError::Truncated {
                detail: "secret".into(),
            },
            DistributionError::ChecksumMismatch {
                expected: "secret".into(),
                found: "secret".into(),
            },
            DistributionError::Malformed("secret".into()),
        ];
        for err in errors {
            let api = ApiError::from(err);
            assert_eq!(
                (api.status, api.code, api.message.as_str()),
                (
                    StatusCode::INTERNAL_SERVER_ERROR,
                    "internal",
                    INTERNAL_MESSAGE
                )
            );
        }
    }

    /// The status of every query error, as the README's error tables state them.
    #[test]
    fn query_errors_keep_their_codes_and_statuses() {
        let coverage = BoundingBox {
            min_lat: 0.0,
            min_lon: 0.0,
            max_lat: 1.0,
            max_lon: 1.0,
        };
        let cases = [
            (QueryError::InvalidLatitude(91.0), 400, "invalid_latitude"),
            (
                QueryError::InvalidLongitude(181.0),
                400,
                "invalid_longitude",
            ),
            (QueryError::InvalidTime("x".into()), 400, "invalid_time"),
            (QueryError::InvalidBbox("x".into()), 400, "invalid_bbox"),
            (
                QueryError::InvalidParameter {
                    name: "k",
                    message: "x".into(),
                },
                400,
                "invalid_parameter",
            ),
            (
                QueryError::OutsideCoverage {
                    lat: 2.0,
                    lon: 2.0,
                    coverage,
                },
                422,
                "outside_coverage",
            ),
            (QueryError::NTooLarge { n: 9, limit: 1 }, 422, "n_too_large"),
            (QueryError::KTooLarge { k: 9, limit: 1 }, 422, "k_too_large"),
            (
                QueryError::BboxTooLarge { cells: 9, limit: 1 },
                422,
                "bbox_too_large",
            ),
            (
                QueryError::BatchTooLarge { count: 9, limit: 1 },
                422,
                "batch_too_large",
            ),
            (
                QueryError::TooExpensive {
                    cost: 9,
                    budget: 1,
                    fits: "less".into(),
                },
                422,
                "too_expensive",
            ),
            (QueryError::Cancelled, 503, "request_timeout"),
        ];
        for (err, status, code) in cases {
            let message = err.to_string();
            let api = ApiError::from(err);
            assert_eq!((api.status.as_u16(), api.code), (status, code));
            assert_eq!(
                api.message, message,
                "4xx and 503 messages say what was wrong"
            );
        }
    }
}
