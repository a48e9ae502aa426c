//! `cmm-accuracy merge --out all.ctd a.ctd b.ctd ...`: combines distributions ingested in
//! pieces (see [`crate::traffic::merge`] for what must agree and why the result is exact).

use std::io::Write;
use std::path::PathBuf;

use super::CliError;
use crate::traffic::distribution::file::file_seal;
use crate::traffic::merge::{merge, MergeInput};
use crate::traffic::TrafficDistribution;

/// Arguments of `cmm-accuracy merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Output distribution file.
    #[arg(long)]
    pub out: PathBuf,
    /// Name recorded in the file and echoed by `/accuracy` (default: the output file stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Distribution files from `cmm-accuracy ingest` (or earlier merges) with the same grid,
    /// time zone and input format, and no UTC hour in common.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
}

/// Runs `cmm-accuracy merge`.
pub fn run(args: MergeArgs) -> Result<(), CliError> {
    let mut inputs = Vec::with_capacity(args.inputs.len());
    for path in &args.inputs {
        let label = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| CliError::Failed(format!("{label}: {e}")))?;
        let distribution = TrafficDistribution::from_bytes(&bytes)
            .map_err(|e| CliError::Failed(format!("{label}: {e}")))?;
        inputs.push(MergeInput {
            label,
            file_fnv1a64: file_seal(&bytes).map(|(seal, _)| seal),
            distribution,
        });
    }
    let name = args.name.clone().unwrap_or_else(|| {
        args.out
            .file_stem()
            .map_or_else(|| "merged".into(), |s| s.to_string_lossy().into_owned())
    });
    let merged = merge(&inputs, &name).map_err(|e| CliError::Failed(e.to_string()))?;
    merged.write(&args.out)?;
    let cells: usize = merged.hour_of_week.iter().map(|b| b.cells.len()).sum();
    let mut stdout = std::io::stdout().lock();
    writeln!(
        stdout,
        "merged {} inputs: {} local days, {} observed UTC hours, {} non-empty (cell, hour-of-week) entries\nwrote {}",
        inputs.len(),
        merged.days_observed().unwrap_or(0),
        merged.observation.as_ref().map_or(0, |o| o.utc_hours.len()),
        cells,
        args.out.display()
    )?;
    Ok(())
}
