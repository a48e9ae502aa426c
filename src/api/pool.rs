//! A bounded pool for compute-heavy work, with cancellation.
//!
//! Work runs on tokio's blocking threads, but at most `capacity` jobs are admitted at once
//! (running or waiting for a thread). When all permits are taken the request is shed at once
//! with 503 and `Retry-After`, so the service never queues without bound.
//!
//! [`ComputePool::run_cancellable`] hands the job a [`CancelToken`]. The token is cancelled
//! when the request future that awaits the job is dropped (the request timed out, the client
//! disconnected, or the shutdown grace period ended and the request was cut) and by
//! [`ComputePool::cancel_all`]. Domain code checks it between units of work, so the thread and
//! the job's permit are released within one unit of work (one draw, one cell, one query).
//!
//! The pool also keeps a registry of live jobs with their start times, so `/readyz` can tell
//! a pool that is merely busy from one whose threads are all held by stuck work
//! ([`ComputePool::saturated_by_stuck_work`]).

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;

use super::error::ApiError;
use super::stats::{bump, Counters};
use crate::cancel::CancelToken;

/// Admission-controlled access to the blocking pool.
#[derive(Clone, Debug)]
pub struct ComputePool {
    permits: Arc<Semaphore>,
    capacity: usize,
    threads: usize,
    retry_after_s: u64,
    jobs: Arc<Jobs>,
    counters: Arc<Counters>,
}

#[derive(Debug, Default)]
struct Jobs {
    next_id: AtomicU64,
    live: Mutex<HashMap<u64, Job>>,
    /// Set at the end of the shutdown grace period: no new job is admitted.
    closed: AtomicBool,
}

#[derive(Debug)]
struct Job {
    token: CancelToken,
    /// When the job got a blocking thread (`None` while it waits for one).
    running_since: Option<Instant>,
}

impl Jobs {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Job>> {
        // A panic while holding this lock cannot leave the map inconsistent (single inserts
        // and removes), so a poisoned lock is still usable.
        self.live
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// Removes its job from the registry when dropped: when the job returns, panics, or is
/// dropped unrun (runtime shutdown).
struct Registration {
    jobs: Arc<Jobs>,
    id: u64,
}

impl Registration {
    fn started(&self) {
        if let Some(job) = self.jobs.lock().get_mut(&self.id) {
            job.running_since = Some(Instant::now());
        }
    }
}

impl Drop for Registration {
    fn drop(&mut self) {
        self.jobs.lock().remove(&self.id);
    }
}

/// What the pool is doing right now (also the `pool` object of `/stats`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, utoipa::ToSchema)]
pub struct PoolSnapshot {
    /// Jobs admitted at once at most (threads plus queue).
    pub capacity: usize,
    /// Blocking threads.
    pub threads: usize,
    /// Jobs that may still be admitted right now.
    pub available: usize,
    /// Jobs running on a thread.
    pub running: usize,
    /// Jobs admitted and waiting for a thread.
    pub queued: usize,
    /// Running jobs older than the threshold given to [`ComputePool::snapshot`].
    pub stuck: usize,
}

impl ComputePool {
    /// `capacity`: jobs admitted at once (running plus waiting for a blocking thread); the
    /// pool assumes as many threads as permits (see [`ComputePool::with_threads`]).
    pub fn new(capacity: usize, retry_after_s: u64) -> Self {
        let capacity = capacity.max(1);
        Self {
            permits: Arc::new(Semaphore::new(capacity)),
            capacity,
            threads: capacity,
            retry_after_s,
            jobs: Arc::default(),
            counters: Arc::default(),
        }
    }

    /// The number of blocking threads behind the permits (used by
    /// [`ComputePool::saturated_by_stuck_work`]).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.clamp(1, self.capacity);
        self
    }

    /// Counts sheds, cancellations and panics in `counters`.
    pub fn with_counters(mut self, counters: Arc<Counters>) -> Self {
        self.counters = counters;
        self
    }

    /// Jobs that may still be admitted right now.
    pub fn available(&self) -> usize {
        self.permits.available_permits()
    }

    /// Running and queued jobs; a running job older than `stuck_after` counts as stuck.
    pub fn snapshot(&self, stuck_after: Duration) -> PoolSnapshot {
        let jobs = self.jobs.lock();
        let now = Instant::now();
        let mut snapshot = PoolSnapshot {
            capacity: self.capacity,
            threads: self.threads,
            available: self.available(),
            running: 0,
            queued: 0,
            stuck: 0,
        };
        for job in jobs.values() {
            match job.running_since {
                Some(since) => {
                    snapshot.running += 1;
                    if now.duration_since(since) >= stuck_after {
                        snapshot.stuck += 1;
                    }
                }
                None => snapshot.queued += 1,
            }
        }
        snapshot
    }

    /// True when every blocking thread runs a job that has run for `stuck_after` or longer:
    /// new work can only queue behind work that does not stop.
    pub fn saturated_by_stuck_work(&self, stuck_after: Duration) -> bool {
        self.snapshot(stuck_after).stuck >= self.threads
    }

    /// Cancels the token of every live job (shutdown).
    pub fn cancel_all(&self) {
        for job in self.jobs.lock().values() {
            job.token.cancel();
        }
    }

    /// Refuses new jobs from now on (503 `shutting_down`) and cancels the live ones.
    pub fn close(&self) {
        self.jobs.closed.store(true, Ordering::Relaxed);
        self.cancel_all();
    }

    /// Runs `job` on the blocking pool, or fails fast with 503 when the pool is saturated.
    /// A panic inside `job` becomes a 500 (logged) and leaves the service running.
    pub async fn run<T, F>(&self, job: F) -> Result<T, ApiError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        self.run_cancellable(move |_| job()).await
    }

    /// Like [`ComputePool::run`], with a [`CancelToken`] for the job to check between units
    /// of work. The token is cancelled when this future is dropped before the job ends, and
    /// at shutdown; a job that returns after its token was cancelled at shutdown is answered
    /// 503 `shutting_down` whatever it returned.
    pub async fn run_cancellable<T, F>(&self, job: F) -> Result<T, ApiError>
    where
        F: FnOnce(&CancelToken) -> T + Send + 'static,
        T: Send + 'static,
    {
        if self.jobs.closed.load(Ordering::Relaxed) {
            return Err(ApiError::shutting_down());
        }
        let permit = self.permits.clone().try_acquire_owned().map_err(|_| {
            self.counters.shed.note();
            ApiError::overloaded(self.retry_after_s)
        })?;
        let token = CancelToken::new();
        // Dropping this future (timeout, disconnect, cut at shutdown) cancels the job.
        let cancel_on_drop = token.cancel_on_drop();
        let id = self.jobs.next_id.fetch_add(1, Ordering::Relaxed);
        self.jobs.lock().insert(
            id,
            Job {
                token: token.clone(),
                running_since: None,
            },
        );
        let registration = Registration {
            jobs: Arc::clone(&self.jobs),
            id,
        };
        let job_token = token.clone();
        let counters = Arc::clone(&self.counters);
        let handle = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            registration.started();
            let _registration = registration;
            let output = job(&job_token);
            // Counted here: when the request future was dropped nobody awaits the handle.
            if job_token.is_cancelled() {
                bump(&counters.cancelled_jobs);
            }
            output
        });
        let joined = handle.await;
        cancel_on_drop.disarm();
        match joined {
            Ok(_) if token.is_cancelled() && self.jobs.closed.load(Ordering::Relaxed) => {
                Err(ApiError::shutting_down())
            }
            Ok(value) => Ok(value),
            Err(err) => {
                bump(&self.counters.panicked_jobs);
                Err(ApiError::internal(format!("a computation failed: {err}")))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn dropping_the_request_future_cancels_the_job_and_frees_its_permit() {
        let pool = ComputePool::new(1, 1);
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        let job = pool.run_cancellable(move |token| {
            started_tx.send(()).unwrap();
            // A loop that only ends when cancelled (bounded so a failing test ends).
            let deadline = Instant::now() + Duration::from_secs(20);
            while !token.is_cancelled() && Instant::now() < deadline {
                std::thread::yield_now();
            }
            token.is_cancelled()
        });
        let timed_out = tokio::time::timeout(Duration::from_millis(50), async {
            let handle = job;
            handle.await
        })
        .await;
        assert!(timed_out.is_err(), "the job should still be running");
        started_rx.recv().unwrap();
        let dropped_at = Instant::now();
        while pool.available() == 0 {
            assert!(
                dropped_at.elapsed() < Duration::from_secs(5),
                "permit never freed"
            );
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        assert!(dropped_at.elapsed() < Duration::from_millis(100));
        assert_eq!(pool.snapshot(Duration::ZERO).running, 0);
        assert_eq!(pool.run(|| 7).await.unwrap(), 7);
    }

    /// Before: the panic text ("task N panicked with message ...") was sent to the client.
    #[tokio::test]
    async fn a_panicking_job_is_a_generic_500_and_the_pool_survives() {
        let pool = ComputePool::new(1, 1);
        let err = pool
            .run(|| -> u8 { panic!("secret detail of the bug") })
            .await
            .unwrap_err();
        assert_eq!((err.status.as_u16(), err.code), (500, "internal"));
        assert_eq!(err.message, super::super::error::INTERNAL_MESSAGE);
        assert!(!err.message.contains("secret"));
        assert_eq!(pool.counters.panicked_jobs.load(Ordering::Relaxed), 1);
        assert_eq!(pool.run(|| 1).await.unwrap(), 1);
    }

    #[tokio::test]
    async fn close_refuses_new_jobs_and_cancels_live_ones() {
        let pool = ComputePool::new(2, 1);
        let runner = pool.clone();
        let long = tokio::spawn(async move {
            runner
                .run_cancellable(|token| {
                    let deadline = Instant::now() + Duration::from_secs(20);
                    while !token.is_cancelled() && Instant::now() < deadline {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                })
                .await
        });
        while pool.snapshot(Duration::ZERO).running == 0 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        pool.close();
        let cut = long.await.unwrap().unwrap_err();
        assert_eq!(cut.code, "shutting_down");
        assert_eq!(pool.run(|| ()).await.unwrap_err().code, "shutting_down");
    }

    #[tokio::test]
    async fn stuck_jobs_on_every_thread_saturate_the_pool() {
        let pool = ComputePool::new(3, 1).with_threads(1);
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let runner = pool.clone();
        let stuck = tokio::spawn(async move { runner.run(move || release_rx.recv()).await });
        while pool.snapshot(Duration::ZERO).running == 0 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        assert!(pool.saturated_by_stuck_work(Duration::ZERO));
        assert!(!pool.saturated_by_stuck_work(Duration::from_secs(3600)));
        release_tx.send(()).unwrap();
        stuck.await.unwrap().unwrap().unwrap();
        assert!(!pool.saturated_by_stuck_work(Duration::ZERO));
    }
}
