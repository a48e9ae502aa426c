//! Traffic distributions from BSM records and accuracy prediction (issue 5). STUB.

use std::path::Path;

/// Errors of the traffic layer.
#[derive(Debug, thiserror::Error)]
pub enum TrafficError {
    #[error("{0}")]
    Invalid(String),
}

/// A loaded traffic distribution plus its accuracy predictor and cache. STUB.
#[derive(Debug)]
pub struct AccuracyService;

impl AccuracyService {
    /// The embedded default distribution (synthetic Ann Arbor-like city). STUB.
    pub fn embedded_default() -> Result<Self, TrafficError> {
        Ok(AccuracyService)
    }
    /// Loads a distribution file written by `cmm-accuracy ingest`. STUB.
    pub fn load(_path: &Path) -> Result<Self, TrafficError> {
        Ok(AccuracyService)
    }
}
