//! Operational counters of the service, in one place so that `/stats` and `/metrics`
//! ([`super::metrics`]) read the same numbers, plus rate-limited warnings for events that
//! can arrive by the hundred thousand (shed requests, refused connections).
//!
//! Every counter is monotonic since start-up. Events that an attacker or an overload can
//! repeat at line rate are *counted* on every occurrence but *logged* at most once per
//! [`LOG_INTERVAL`] per kind, as one WARN line that carries the count since the previous
//! line; they never write one line each.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use utoipa::ToSchema;

/// Shortest time between two warnings of the same kind.
pub const LOG_INTERVAL: Duration = Duration::from_secs(1);

/// A counter whose increments are logged at most once per [`LOG_INTERVAL`].
#[derive(Debug)]
pub struct RateLimitedCounter {
    total: AtomicU64,
    /// Increments since the last log line.
    unlogged: AtomicU64,
    /// Milliseconds after `epoch` of the last log line (`u64::MAX`: never logged).
    last_logged_ms: AtomicU64,
    epoch: Instant,
    what: &'static str,
}

impl RateLimitedCounter {
    fn new(what: &'static str) -> Self {
        Self {
            total: AtomicU64::new(0),
            unlogged: AtomicU64::new(0),
            last_logged_ms: AtomicU64::new(u64::MAX),
            epoch: Instant::now(),
            what,
        }
    }

    /// Counts one event; logs one WARN line with the count when the last one is older than
    /// [`LOG_INTERVAL`]. Returns whether this call logged.
    pub fn note(&self) -> bool {
        self.total.fetch_add(1, Ordering::Relaxed);
        self.unlogged.fetch_add(1, Ordering::Relaxed);
        let now_ms = u64::try_from(self.epoch.elapsed().as_millis()).unwrap_or(u64::MAX - 1);
        let last = self.last_logged_ms.load(Ordering::Relaxed);
        let due =
            last == u64::MAX || now_ms.saturating_sub(last) >= LOG_INTERVAL.as_millis() as u64;
        // One thread wins the right to log; the others only count.
        if !due
            || self
                .last_logged_ms
                .compare_exchange(last, now_ms, Ordering::Relaxed, Ordering::Relaxed)
                .is_err()
        {
            return false;
        }
        let since_last = self.unlogged.swap(0, Ordering::Relaxed);
        tracing::warn!(
            event = self.what,
            since_last_warning = since_last,
            total = self.total(),
            "{} (logged at most once per second)",
            self.what
        );
        true
    }

    /// Events since start-up.
    pub fn total(&self) -> u64 {
        self.total.load(Ordering::Relaxed)
    }
}

/// Every counter of the service (and one gauge, `connections_open`). Shared (`Arc`) between the router, the compute pool and the
/// connection loop.
#[derive(Debug)]
pub struct Counters {
    /// Requests shed with 503 `overloaded` because every pool permit was taken.
    pub shed: RateLimitedCounter,
    /// Requests answered 503 `request_timeout`.
    pub timed_out: RateLimitedCounter,
    /// Requests refused with 422 `too_expensive` by admission control.
    pub too_expensive: AtomicU64,
    /// Pool jobs that returned after their cancellation token was cancelled.
    pub cancelled_jobs: AtomicU64,
    /// Pool jobs that panicked (answered 500).
    pub panicked_jobs: AtomicU64,
    /// Connections accepted.
    pub connections_accepted: AtomicU64,
    /// Connections open right now (a gauge, not a counter).
    pub connections_open: AtomicU64,
    /// Connections refused at the cap (503 `too_many_connections`) because no idle one could
    /// be closed to make room.
    pub connections_refused: RateLimitedCounter,
    /// Idle or header-less connections closed to make room for a new one at the cap.
    pub connections_evicted: RateLimitedCounter,
    /// Connections closed because a request head did not arrive in time.
    pub header_timeouts: RateLimitedCounter,
    /// Keep-alive connections closed after the idle timeout.
    pub idle_closed: AtomicU64,
    /// Requests cut with 503 `shutting_down` at the end of the shutdown grace period.
    pub cut_at_shutdown: AtomicU64,
}

impl Default for Counters {
    fn default() -> Self {
        Self {
            shed: RateLimitedCounter::new("shedding requests: the compute pool is saturated"),
            timed_out: RateLimitedCounter::new("requests timed out"),
            too_expensive: AtomicU64::new(0),
            cancelled_jobs: AtomicU64::new(0),
            panicked_jobs: AtomicU64::new(0),
            connections_accepted: AtomicU64::new(0),
            connections_open: AtomicU64::new(0),
            connections_refused: RateLimitedCounter::new(
                "refusing connections: the connection cap is reached",
            ),
            connections_evicted: RateLimitedCounter::new(
                "closing idle connections to make room at the connection cap",
            ),
            header_timeouts: RateLimitedCounter::new(
                "closing connections whose request head did not arrive in time",
            ),
            idle_closed: AtomicU64::new(0),
            cut_at_shutdown: AtomicU64::new(0),
        }
    }
}

/// Adds one to a plain counter.
pub fn bump(counter: &AtomicU64) {
    counter.fetch_add(1, Ordering::Relaxed);
}

/// The counters as `/stats` reports them.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
pub struct CounterSnapshot {
    /// Requests shed with 503 `overloaded`.
    pub shed: u64,
    /// Requests answered 503 `request_timeout`.
    pub timed_out: u64,
    /// Requests refused with 422 `too_expensive`.
    pub too_expensive: u64,
    /// Pool jobs stopped by their cancellation token.
    pub cancelled_jobs: u64,
    /// Pool jobs that panicked (500).
    pub panicked_jobs: u64,
    pub connections_accepted: u64,
    /// Connections open now.
    pub connections_open: u64,
    /// Connections refused with 503 `too_many_connections`.
    pub connections_refused: u64,
    /// Idle connections closed to make room at the cap.
    pub connections_evicted: u64,
    /// Connections closed by the header-read timeout.
    pub header_timeouts: u64,
    /// Connections closed by the idle keep-alive timeout.
    pub idle_closed: u64,
    /// Requests cut with 503 `shutting_down`.
    pub cut_at_shutdown: u64,
}

impl Counters {
    /// A consistent-enough copy (each counter read once, relaxed).
    pub fn snapshot(&self) -> CounterSnapshot {
        let get = |c: &AtomicU64| c.load(Ordering::Relaxed);
        CounterSnapshot {
            shed: self.shed.total(),
            timed_out: self.timed_out.total(),
            too_expensive: get(&self.too_expensive),
            cancelled_jobs: get(&self.cancelled_jobs),
            panicked_jobs: get(&self.panicked_jobs),
            connections_accepted: get(&self.connections_accepted),
            connections_open: get(&self.connections_open),
            connections_refused: self.connections_refused.total(),
            connections_evicted: self.connections_evicted.total(),
            header_timeouts: self.header_timeouts.total(),
            idle_closed: get(&self.idle_closed),
            cut_at_shutdown: get(&self.cut_at_shutdown),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_every_event_but_logs_once_per_interval() {
        let counter = RateLimitedCounter::new("test events");
        let logged = (0..10_000).filter(|_| counter.note()).count();
        assert_eq!(counter.total(), 10_000);
        // Ten thousand events within well under a second: the first one logs, no other.
        assert_eq!(logged, 1);
    }
}
