//! Command-line front end: `serve`, `simulate`, `ingest`, `merge`, `report` (and `openapi`).

pub mod estimators_table;
pub mod ingest;
pub mod merge;
pub mod osm;
pub mod report;
pub mod serve;
pub mod simulate;

use clap::{Parser, Subcommand};

/// Errors of the command-line layer.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Distribution(#[from] crate::traffic::DistributionError),
    #[error(transparent)]
    Query(#[from] crate::traffic::QueryError),
    #[error(transparent)]
    Theory(#[from] crate::theory::TheoryError),
    #[error(transparent)]
    Osm(#[from] crate::osm::OsmError),
    #[error("{0}")]
    Failed(String),
}

/// Cooperative map matching (CMM) of connected vehicles: exact common-error estimation and
/// accuracy prediction.
#[derive(Debug, Parser)]
#[command(name = "cmm-accuracy", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve(serve::ServeArgs),
    /// Monte Carlo simulation of the CMM error against the paper's formulas.
    Simulate(simulate::SimulateArgs),
    /// Ingest BSM records or an OpenStreetMap extract into a traffic distribution file.
    Ingest(ingest::IngestArgs),
    /// Merge distribution files ingested in pieces (days, months) into one.
    Merge(merge::MergeArgs),
    /// Write the paper's appendix table (markdown, CSV, SVG plots) and two PNG maps.
    Report(report::ReportArgs),
    /// Print the OpenAPI document (the checked-in openapi/openapi.json) to stdout.
    Openapi,
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<(), CliError> {
    match cli.command {
        Command::Serve(args) => serve::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Ingest(args) => ingest::run(args),
        Command::Merge(args) => merge::run(args),
        Command::Report(args) => report::run(args),
        Command::Openapi => {
            use std::io::Write;
            std::io::stdout().write_all(crate::api::openapi::openapi_json().as_bytes())?;
            Ok(())
        }
    }
}
