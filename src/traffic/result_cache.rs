//! The bounded result cache behind [`super::AccuracyService`]: `quick_cache` with
//! single-flight misses and hit, miss and eviction counters (`/accuracy/cache`, `/metrics`).

use std::hash::Hash;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use quick_cache::sync::GuardResult;

use super::service::CacheStats;
use super::QueryError;
use crate::cancel::CancelToken;

/// Longest a prediction waits for a concurrent computation of the same key before it
/// computes the answer itself, uncached (the other computation is stuck or very slow).
const SINGLE_FLIGHT_WAIT: Duration = Duration::from_secs(600);
/// How often a waiting prediction checks its own cancellation token.
const SINGLE_FLIGHT_POLL: Duration = Duration::from_millis(20);

/// Counts the entries the cache evicts to stay within its bound.
#[derive(Debug, Clone, Default)]
pub struct CountEvictions(Arc<AtomicU64>);

impl<K, V> quick_cache::Lifecycle<K, V> for CountEvictions {
    type RequestState = ();

    fn begin_request(&self) -> Self::RequestState {}

    fn on_evict(&self, _: &mut Self::RequestState, _: K, _: V) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
}

type Store<K, V> = quick_cache::sync::Cache<
    K,
    V,
    quick_cache::UnitWeighter,
    quick_cache::DefaultHashBuilder,
    CountEvictions,
>;

/// A bounded concurrent cache (`quick_cache`: sharded, CLOCK-Pro eviction, which keeps
/// entries that are used again and lets one-off entries go first; no scan of the entries on
/// any request). Bound: `capacity` entries. Concurrent misses on one key compute once
/// ([`Self::get_or_compute`]); the others wait for that answer.
#[derive(Debug)]
pub struct ResultCache<K, V> {
    store: Store<K, V>,
    capacity: usize,
    hits: AtomicU64,
    misses: AtomicU64,
    evictions: Arc<AtomicU64>,
}

impl<K: Eq + Hash + Clone, V: Clone> ResultCache<K, V> {
    /// A cache of at most `capacity` entries (at least 1).
    pub fn new(capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let evictions = Arc::new(AtomicU64::new(0));
        let store = Store::with(
            capacity,
            capacity as u64,
            quick_cache::UnitWeighter,
            quick_cache::DefaultHashBuilder::default(),
            CountEvictions(Arc::clone(&evictions)),
        );
        Self {
            store,
            capacity,
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            evictions,
        }
    }

    fn hit(&self, answer: V) -> V {
        self.hits.fetch_add(1, Ordering::Relaxed);
        answer
    }

    /// The entry, marked as used; counts a hit when found.
    pub fn lookup(&self, key: &K) -> Option<V> {
        self.store.get(key).map(|answer| self.hit(answer))
    }

    /// Whether the key is cached (counts nothing, does not mark the entry as used).
    pub fn contains(&self, key: &K) -> bool {
        self.store.contains_key(key)
    }

    /// The cached answer (a hit), or `compute`'s, inserted (a miss). While one caller
    /// computes a key, other callers of the same key wait for its answer (a hit each) and
    /// check `cancel` every [`SINGLE_FLIGHT_POLL`]; when the computation fails (cancelled,
    /// error), one waiter computes in its place. After [`SINGLE_FLIGHT_WAIT`] a waiter
    /// computes without the cache.
    pub fn get_or_compute(
        &self,
        key: &K,
        cancel: &CancelToken,
        compute: impl FnOnce() -> Result<V, QueryError>,
    ) -> Result<V, QueryError> {
        let rounds = SINGLE_FLIGHT_WAIT.as_millis() / SINGLE_FLIGHT_POLL.as_millis();
        for _ in 0..rounds {
            match self.store.get_value_or_guard(key, Some(SINGLE_FLIGHT_POLL)) {
                GuardResult::Value(answer) => return Ok(self.hit(answer)),
                GuardResult::Guard(guard) => {
                    self.misses.fetch_add(1, Ordering::Relaxed);
                    // On an error the guard is dropped unfilled and a waiter takes over.
                    let answer = compute()?;
                    let _ = guard.insert(answer.clone());
                    return Ok(answer);
                }
                GuardResult::Timeout => cancel.check()?,
            }
        }
        self.misses.fetch_add(1, Ordering::Relaxed);
        compute()
    }

    /// Entries, capacity and the counters since creation.
    pub fn stats(&self) -> CacheStats {
        CacheStats {
            entries: self.store.len() as u64,
            capacity: self.capacity as u64,
            hits: self.hits.load(Ordering::Relaxed),
            misses: self.misses.load(Ordering::Relaxed),
            evictions: self.evictions.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn never() -> CancelToken {
        CancelToken::never()
    }

    #[test]
    fn concurrent_misses_on_one_key_compute_once() {
        const THREADS: usize = 8;
        let cache: ResultCache<u64, Arc<u32>> = ResultCache::new(16);
        let answer = Arc::new(42u32);
        let key = 7u64;
        let computed = std::sync::atomic::AtomicUsize::new(0);
        let start = std::sync::Barrier::new(THREADS);
        let results: Vec<Arc<u32>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..THREADS)
                .map(|_| {
                    scope.spawn(|| {
                        start.wait();
                        cache
                            .get_or_compute(&key, &never(), || {
                                computed.fetch_add(1, Ordering::SeqCst);
                                // Long enough for every other thread to arrive meanwhile.
                                std::thread::sleep(Duration::from_millis(200));
                                Ok(Arc::clone(&answer))
                            })
                            .unwrap()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        assert_eq!(computed.load(Ordering::SeqCst), 1);
        assert!(results.iter().all(|r| Arc::ptr_eq(r, &answer)));
        let stats = cache.stats();
        assert_eq!(
            (stats.misses, stats.hits, stats.entries),
            (1, THREADS as u64 - 1, 1)
        );
    }

    #[test]
    fn a_failed_computation_leaves_the_key_to_the_next_caller() {
        let cache: ResultCache<u64, Arc<u32>> = ResultCache::new(16);
        let answer = Arc::new(42u32);
        let key = 7u64;
        let failed = cache.get_or_compute(&key, &never(), || Err(QueryError::Cancelled));
        assert!(matches!(failed, Err(QueryError::Cancelled)));
        assert_eq!(cache.stats().entries, 0);
        let second = cache
            .get_or_compute(&key, &never(), || Ok(Arc::clone(&answer)))
            .unwrap();
        assert!(Arc::ptr_eq(&second, &answer));
        assert_eq!((cache.stats().misses, cache.stats().entries), (2, 1));
    }

    #[test]
    fn a_waiter_stops_when_its_own_request_is_cancelled() {
        let cache: ResultCache<u64, Arc<u32>> = ResultCache::new(16);
        let answer = Arc::new(42u32);
        let key = 7u64;
        let (computing_tx, computing_rx) = std::sync::mpsc::channel();
        let (release_tx, release_rx) = std::sync::mpsc::channel::<()>();
        let (cache, key, answer) = (&cache, &key, &answer);
        std::thread::scope(|scope| {
            let computer = scope.spawn(move || {
                cache.get_or_compute(key, &never(), || {
                    computing_tx.send(()).unwrap();
                    release_rx.recv().unwrap();
                    Ok(Arc::clone(answer))
                })
            });
            computing_rx.recv().unwrap();
            let cancelled = CancelToken::new();
            cancelled.cancel();
            let waited = std::time::Instant::now();
            let err = cache.get_or_compute(key, &cancelled, || unreachable!("single flight"));
            assert!(matches!(err, Err(QueryError::Cancelled)), "{err:?}");
            // One poll interval, not the other computation's duration.
            assert!(waited.elapsed() < Duration::from_secs(2));
            release_tx.send(()).unwrap();
            assert!(Arc::ptr_eq(&computer.join().unwrap().unwrap(), answer));
        });
    }
}
