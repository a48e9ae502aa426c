//! Command-line front end: `serve`, `simulate`, `ingest`, `report`.

pub mod ingest;
pub mod report;
pub mod simulate;

/// Errors of the command-line layer.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Traffic(#[from] crate::traffic::TrafficError),
    #[error(transparent)]
    Theory(#[from] crate::theory::TheoryError),
    #[error("{0}")]
    Failed(String),
}
