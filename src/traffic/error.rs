//! The traffic layer's two error types: [`DistributionError`] for a distribution that cannot
//! be read, written or built (the server's fault when serving), and [`QueryError`] for a
//! query that cannot be answered (the caller's fault, or a cancellation). Each variant has a
//! stable `code()`; `api::error` maps both to HTTP, variant by variant.

use super::distribution::BoundingBox;

/// A distribution file or build that failed. Each variant has a stable
/// [`DistributionError::code`].
#[derive(Debug, thiserror::Error)]
pub enum DistributionError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "not a traffic distribution file (bad magic line; expected {:?})",
        super::distribution::MAGIC
    )]
    BadMagic,
    #[error(
        "distribution format version {found} is not supported (this build reads versions 2 to {supported}): {}",
        version_hint(*found, *supported)
    )]
    UnsupportedVersion { found: u64, supported: u32 },
    #[error("distribution file is truncated: {detail}")]
    Truncated { detail: String },
    #[error(
        "distribution payload checksum mismatch: header says {expected}, payload hashes to {found}"
    )]
    ChecksumMismatch { expected: String, found: String },
    #[error("malformed distribution: {0}")]
    Malformed(String),
}

/// A query (`/accuracy`, a map, the appendix report) that cannot be answered. Each variant
/// has a stable [`QueryError::code`].
#[derive(Debug, thiserror::Error)]
pub enum QueryError {
    #[error("latitude must be a finite number in [-90, 90], got {0}")]
    InvalidLatitude(f64),
    #[error("longitude must be a finite number in [-180, 180], got {0}")]
    InvalidLongitude(f64),
    #[error("({lat}, {lon}) is outside the distribution's coverage ({coverage})")]
    OutsideCoverage {
        lat: f64,
        lon: f64,
        coverage: BoundingBox,
    },
    #[error("time must be RFC 3339 with an offset, e.g. 2013-04-15T08:30:00-04:00: {0}")]
    InvalidTime(String),
    #[error("n = {n} exceeds the limit of {limit} vehicles")]
    NTooLarge { n: u64, limit: u64 },
    #[error("k = {k} exceeds the limit of {limit} draws")]
    KTooLarge { k: u64, limit: u64 },
    #[error("the bbox would need {cells} map cells, more than the limit of {limit}; shrink it or coarsen the map")]
    BboxTooLarge { cells: u64, limit: u64 },
    #[error("invalid bbox: {0}")]
    InvalidBbox(String),
    #[error("invalid parameter {name}: {message}")]
    InvalidParameter { name: &'static str, message: String },
    #[error("a batch may hold at most {limit} queries, got {count}")]
    BatchTooLarge { count: usize, limit: usize },
    /// Admission control: the request's estimated cost (see [`super::cost`]) is over the
    /// configured budget. `fits` says what would fit.
    #[error("the request would cost about {cost} vehicle-draws, over the budget of {budget} (serve --accuracy-max-cost); {fits}")]
    TooExpensive {
        cost: u64,
        budget: u64,
        fits: String,
    },
    /// The computation's [`crate::cancel::CancelToken`] was cancelled (time limit, client
    /// gone, or shutdown) before it finished.
    #[error("the computation was cancelled before it finished (time limit reached, client gone or server stopping)")]
    Cancelled,
}

impl From<crate::cancel::Cancelled> for QueryError {
    fn from(_: crate::cancel::Cancelled) -> Self {
        QueryError::Cancelled
    }
}

/// What to do about a file of another format version.
fn version_hint(found: u64, supported: u32) -> &'static str {
    if found < u64::from(supported) {
        "its header is not covered by a checksum. Rebuild it from its sources with \
         `cmm-accuracy ingest` (and `cmm-accuracy merge` for files built in pieces)"
    } else {
        "the file was written by a newer cmm-accuracy; upgrade to read it"
    }
}

impl DistributionError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            DistributionError::Io { .. } => "io_error",
            DistributionError::BadMagic => "bad_magic",
            DistributionError::UnsupportedVersion { .. } => "unsupported_version",
            DistributionError::Truncated { .. } => "truncated",
            DistributionError::ChecksumMismatch { .. } => "checksum_mismatch",
            DistributionError::Malformed(_) => "malformed_distribution",
        }
    }
}

impl QueryError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            QueryError::InvalidLatitude(_) => "invalid_latitude",
            QueryError::InvalidLongitude(_) => "invalid_longitude",
            QueryError::OutsideCoverage { .. } => "outside_coverage",
            QueryError::InvalidTime(_) => "invalid_time",
            QueryError::NTooLarge { .. } => "n_too_large",
            QueryError::KTooLarge { .. } => "k_too_large",
            QueryError::BboxTooLarge { .. } => "bbox_too_large",
            QueryError::InvalidBbox(_) => "invalid_bbox",
            QueryError::InvalidParameter { .. } => "invalid_parameter",
            QueryError::BatchTooLarge { .. } => "batch_too_large",
            QueryError::TooExpensive { .. } => "too_expensive",
            QueryError::Cancelled => "request_timeout",
        }
    }
}
