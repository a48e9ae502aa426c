//! Shared state of the HTTP service.

use std::sync::Arc;

use super::pool::ComputePool;

/// Request limits. Each is configurable by flag or environment variable (see `serve --help`).
#[derive(Debug, Clone)]
pub struct Limits {
    /// Most vehicles accepted in one `/cmm/estimate` request.
    pub max_vehicles: usize,
    /// Largest accepted request body, bytes.
    pub max_body_bytes: usize,
    /// Per-request timeout, milliseconds.
    pub request_timeout_ms: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_vehicles: 100_000,
            max_body_bytes: 32 * 1024 * 1024,
            request_timeout_ms: 30_000,
        }
    }
}

/// Everything a handler may need; cheap to clone.
#[derive(Clone)]
pub struct AppState {
    pub limits: Arc<Limits>,
    pub pool: ComputePool,
    /// The loaded traffic distribution and its accuracy predictor; `None` until loaded
    /// (`/readyz` answers 503 meanwhile).
    pub traffic: Option<Arc<crate::traffic::AccuracyService>>,
}

impl AppState {
    /// State with the given limits, a pool admitting `pool_capacity` jobs at once and the
    /// given traffic service.
    pub fn new(
        limits: Limits,
        pool_capacity: usize,
        traffic: Option<Arc<crate::traffic::AccuracyService>>,
    ) -> Self {
        Self {
            limits: Arc::new(limits),
            pool: ComputePool::new(pool_capacity, DEFAULT_RETRY_AFTER_S),
            traffic,
        }
    }
}

/// `Retry-After` sent with 503 `overloaded`, seconds.
pub const DEFAULT_RETRY_AFTER_S: u64 = 1;
