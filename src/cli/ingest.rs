//! `cmm-accuracy ingest`. STUB.

use super::CliError;

/// Arguments of `cmm-accuracy ingest`.
#[derive(Debug, clap::Args)]
pub struct IngestArgs {}

/// Runs `cmm-accuracy ingest`.
pub fn run(_args: IngestArgs) -> Result<(), CliError> {
    Err(CliError::Failed("not implemented yet".into()))
}
