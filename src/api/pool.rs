//! A bounded pool for compute-heavy work.
//!
//! Work runs on tokio's blocking threads, but at most `capacity` jobs are admitted at once
//! (running or waiting for a thread). When all permits are taken the request is shed at once
//! with 503 and `Retry-After`, so the service never queues without bound.

use std::sync::Arc;

use tokio::sync::Semaphore;

use super::error::ApiError;

/// Admission-controlled access to the blocking pool.
#[derive(Clone, Debug)]
pub struct ComputePool {
    permits: Arc<Semaphore>,
    retry_after_s: u64,
}

impl ComputePool {
    /// `capacity`: jobs admitted at once (running plus waiting for a blocking thread).
    pub fn new(capacity: usize, retry_after_s: u64) -> Self {
        Self {
            permits: Arc::new(Semaphore::new(capacity.max(1))),
            retry_after_s,
        }
    }

    /// Jobs that may still be admitted right now.
    pub fn available(&self) -> usize {
        self.permits.available_permits()
    }

    /// Runs `job` on the blocking pool, or fails fast with 503 when the pool is saturated.
    /// A panic inside `job` becomes a 500 and leaves the service running.
    pub async fn run<T, F>(&self, job: F) -> Result<T, ApiError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        let permit = self
            .permits
            .clone()
            .try_acquire_owned()
            .map_err(|_| ApiError::overloaded(self.retry_after_s))?;
        let handle = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            job()
        });
        handle
            .await
            .map_err(|err| ApiError::internal(format!("computation failed: {err}")))
    }
}
