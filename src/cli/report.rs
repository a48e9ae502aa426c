//! `cmm-accuracy report`. STUB.

use super::CliError;

/// Arguments of `cmm-accuracy report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {}

/// Runs `cmm-accuracy report`.
pub fn run(_args: ReportArgs) -> Result<(), CliError> {
    Err(CliError::Failed("not implemented yet".into()))
}
