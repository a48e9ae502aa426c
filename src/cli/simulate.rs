//! `cmm-accuracy simulate`. STUB.

use super::CliError;

/// Arguments of `cmm-accuracy simulate`.
#[derive(Debug, clap::Args)]
pub struct SimulateArgs {}

/// Runs `cmm-accuracy simulate`.
pub fn run(_args: SimulateArgs) -> Result<(), CliError> {
    Err(CliError::Failed("not implemented yet".into()))
}
