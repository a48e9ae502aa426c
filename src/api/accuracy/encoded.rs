//! The JSON bytes of cached `/accuracy` answers, kept in the API layer.
//!
//! The domain cache (`traffic::AccuracyService`) holds results; serialising one on every
//! hit cost about as much again as the rest of a cached request (measured with
//! `cargo bench --bench ingest -- ratios-only`: docs/benchmarks.md), over the target of 2×
//! `GET /healthz`. So the bytes of each result are kept here, keyed by the identity of the
//! domain's `Arc`: a hit in the domain cache returns the same `Arc`, so its bytes are found
//! without hashing the query again. Each entry holds a `Weak` to its result, which keeps the
//! allocation (not the result) alive, so its address cannot be reused by another result
//! while the entry exists; an entry whose result the domain cache has dropped is never
//! looked up again and is evicted like any other.

use std::sync::{Arc, Weak};

use axum::body::Bytes;
use quick_cache::sync::Cache;

use super::schema::AccuracyResult as AccuracyResultBody;
use crate::api::error::ApiError;
use crate::api::json::encode;
use crate::traffic::AccuracyResult;

/// Bytes of serialised results, bounded to `capacity` entries.
pub struct EncodedAnswers {
    entries: Cache<usize, (Weak<AccuracyResult>, Bytes)>,
}

impl std::fmt::Debug for EncodedAnswers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EncodedAnswers")
            .field("entries", &self.entries.len())
            .finish()
    }
}

impl EncodedAnswers {
    /// At most `capacity` entries (at least 1).
    pub fn new(capacity: usize) -> Self {
        Self {
            entries: Cache::new(capacity.max(1)),
        }
    }

    /// The JSON of `result`, serialised once per result.
    pub fn json(&self, result: &Arc<AccuracyResult>) -> Result<Bytes, ApiError> {
        let key = Arc::as_ptr(result) as usize;
        if let Some((weak, bytes)) = self.entries.get(&key) {
            // The `Weak` pins the allocation, so an entry under this address is this result.
            debug_assert!(std::ptr::eq(weak.as_ptr(), Arc::as_ptr(result)));
            return Ok(bytes);
        }
        let bytes = Bytes::from(encode(&AccuracyResultBody::from(&**result))?);
        self.entries
            .insert(key, (Arc::downgrade(result), bytes.clone()));
        Ok(bytes)
    }

    /// Entries held.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cancel::CancelToken;
    use crate::traffic::predict::PredictParams;
    use crate::traffic::{AccuracyQuery, AccuracyService};

    fn result(service: &AccuracyService, seed: u64) -> Arc<AccuracyResult> {
        let query = AccuracyQuery {
            lat: 42.2808,
            lon: -83.7430,
            time: "2013-04-15T08:30:00-04:00".into(),
            n: Some(10),
            params: PredictParams {
                k: 8,
                seed,
                ..PredictParams::default()
            },
        };
        service.predict(&query, &CancelToken::never()).unwrap()
    }

    #[test]
    fn bytes_are_those_of_the_result_they_were_made_from() {
        let service = AccuracyService::embedded_default()
            .unwrap()
            .with_cache_capacity(1);
        let cache = EncodedAnswers::new(4);
        let first = result(&service, 1);
        let bytes = cache.json(&first).unwrap();
        let parsed: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(parsed["params"]["seed"], 1);
        assert_eq!(parsed["n_vehicles"], 10);
        // The same Arc: the same bytes, one entry.
        assert_eq!(cache.json(&first).unwrap(), bytes);
        assert_eq!(cache.len(), 1);
        // The domain cache (capacity 1) drops `first` for other results: their bytes are
        // their own, never `first`'s, even though `first` is gone.
        drop(first);
        for seed in 2..10 {
            let other = result(&service, seed);
            let parsed: serde_json::Value =
                serde_json::from_slice(&cache.json(&other).unwrap()).unwrap();
            assert_eq!(parsed["params"]["seed"], seed);
        }
        assert!(cache.len() <= 4);
    }
}
