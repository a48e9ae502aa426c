//! Traffic distributions from BSM records and accuracy prediction (issue 5).
//!
//! - [`distribution`]: the per-cell, per-hour-of-week distribution and its file format.
//! - [`bsmp1`]: streaming, parallel ingest of Safety Pilot BsmP1 CSV.
//! - [`merge`]: combining distributions ingested in pieces (days, months) into one.
//! - [`synthetic`]: the embedded default `synthetic-ann-arbor-v1`.
//! - [`predict`]: K draws of road angles evaluated with eq. 24 on exact geometry.
//! - [`service`]: [`AccuracyService`], the distribution plus validation, cache and maps
//!   (the cache itself, with single-flight misses, is `result_cache`).
//! - [`cost`]: admission control, the cost of a request in vehicle-draws before it runs;
//!   [`in_range`] prices a map's cells with their own vehicle counts.

pub mod bsmp1;
pub mod cost;
mod csv_fields;
pub mod distribution;
mod error;
pub mod in_range;
pub mod map;
pub mod merge;
pub mod predict;
pub mod realised;
pub mod report;
mod result_cache;
pub mod service;
pub mod synthetic;

pub use distribution::{BoundingBox, TrafficDistribution};
pub use error::{DistributionError, QueryError};
pub use service::{AccuracyQuery, AccuracyResult, AccuracyService, CacheStats, TimeBinInfo};
