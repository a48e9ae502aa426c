//! Shared state of the HTTP service.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::watch;

use super::accuracy::encoded::EncodedAnswers;
use super::metrics::Metrics;
use super::pool::ComputePool;
use super::stats::Counters;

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

/// The shutdown sequence as the router sees it: *draining* from the signal (readiness says
/// 503 `shutting_down`, so load balancers stop sending), then *cut* at the end of the grace
/// period (every request still in flight is answered 503 `shutting_down` and its pool work
/// is cancelled).
#[derive(Debug, Clone)]
pub struct Shutdown {
    draining: Arc<AtomicBool>,
    cut: watch::Sender<bool>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self {
            draining: Arc::new(AtomicBool::new(false)),
            cut: watch::Sender::new(false),
        }
    }
}

impl Shutdown {
    /// The signal arrived: stop reporting ready.
    pub fn start_draining(&self) {
        self.draining.store(true, Ordering::Relaxed);
    }

    pub fn is_draining(&self) -> bool {
        self.draining.load(Ordering::Relaxed)
    }

    /// The grace period is over: cut every request in flight.
    pub fn cut(&self) {
        self.start_draining();
        self.cut.send_replace(true);
    }

    /// Resolves once [`Shutdown::cut`] was called (at once if it already was).
    pub async fn wait_for_cut(&self) {
        let mut receiver = self.cut.subscribe();
        // An error means the sender is gone, which cannot happen while `self` lives.
        let _ = receiver.wait_for(|cut| *cut).await;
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
    /// Operational counters (`/stats`).
    pub counters: Arc<Counters>,
    pub shutdown: Shutdown,
    /// A running pool job older than this counts as stuck (`/readyz`).
    pub stuck_after: Duration,
    /// This app's own Prometheus recorder (`/metrics`).
    pub metrics: Arc<Metrics>,
    /// Threads one pool job may use (see [`crate::parallelism`]); set at start-up.
    pub job_threads: usize,
    /// The JSON of cached `/accuracy` answers, as large as the traffic service's cache.
    pub accuracy_json: Arc<EncodedAnswers>,
}

impl AppState {
    /// State with the given limits, a pool admitting `pool_capacity` jobs at once and the
    /// given traffic service.
    pub fn new(
        limits: Limits,
        pool_capacity: usize,
        traffic: Option<Arc<crate::traffic::AccuracyService>>,
    ) -> Self {
        Self::with_pool(
            limits,
            ComputePool::new(pool_capacity, DEFAULT_RETRY_AFTER_S),
            traffic,
        )
    }

    /// State around a configured pool (its counters are replaced by the state's).
    pub fn with_pool(
        limits: Limits,
        pool: ComputePool,
        traffic: Option<Arc<crate::traffic::AccuracyService>>,
    ) -> Self {
        let counters = Arc::new(Counters::default());
        let stuck_after = default_stuck_after(limits.request_timeout_ms);
        let answers = traffic
            .as_ref()
            .map_or(1, |t| t.cache_stats().capacity as usize);
        Self {
            accuracy_json: Arc::new(EncodedAnswers::new(answers)),
            job_threads: traffic
                .as_ref()
                .map_or_else(crate::parallelism::available, |t| t.threads()),
            limits: Arc::new(limits),
            pool: pool.with_counters(Arc::clone(&counters)),
            traffic,
            counters,
            shutdown: Shutdown::default(),
            stuck_after,
            metrics: Arc::new(Metrics::new()),
        }
    }
}

/// `Retry-After` sent with 503 `overloaded`, seconds.
pub const DEFAULT_RETRY_AFTER_S: u64 = 1;

/// Default stuck threshold: the request timeout plus 5 s. Cancelled work stops within one
/// unit of work (milliseconds) after its request times out, so a job still running 5 s after
/// the longest a request may take is work that does not check its token.
pub fn default_stuck_after(request_timeout_ms: u64) -> Duration {
    Duration::from_millis(request_timeout_ms.saturating_add(5_000))
}
