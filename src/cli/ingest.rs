//! `cmm-accuracy ingest --format bsmp1 --out FILE INPUT...`: builds a traffic distribution
//! file from Safety Pilot BsmP1 CSV (see [`crate::traffic::bsmp1`]).
//!
//! An ingest that accepts no row writes nothing and fails (exit status 1) after printing its
//! summary, unless `--allow-empty` asks for the empty distribution.

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use super::CliError;
use crate::traffic::bsmp1::{ingest_files, IngestConfig, IngestOutcome, ANN_ARBOR};
use crate::traffic::distribution::DEFAULT_CELL_SIZE_M;
use crate::traffic::map::parse_bbox;

/// Input formats understood by `ingest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum InputFormat {
    /// Safety Pilot Model Deployment BsmP1 CSV (19 columns, header optional).
    Bsmp1,
    /// OpenStreetMap XML (`.osm`) or PBF (`.osm.pbf`), told apart by content (see `cli::osm`).
    Osm,
}

/// Arguments of `cmm-accuracy ingest`.
#[derive(Debug, clap::Args)]
pub struct IngestArgs {
    /// Input format.
    #[arg(long, value_enum, default_value = "bsmp1")]
    pub format: InputFormat,
    /// Output distribution file.
    #[arg(long)]
    pub out: PathBuf,
    /// Name recorded in the file and echoed by `/accuracy` (default: the output file stem).
    #[arg(long)]
    pub name: Option<String>,
    /// Coverage box `minlon,minlat,maxlon,maxlat` (default: the paper's Ann Arbor box).
    #[arg(long)]
    pub bbox: Option<String>,
    /// IANA time zone of the hour bins.
    #[arg(long, default_value = "America/Detroit")]
    pub time_zone: String,
    /// Cell side, metres.
    #[arg(long, default_value_t = DEFAULT_CELL_SIZE_M)]
    pub cell_m: f64,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Read the inputs instead of memory-mapping them (same output, ~10% slower). Mapping
    /// requires that no other process truncates an input during the ingest.
    #[arg(long, env = "CMM_INGEST_NO_MMAP")]
    pub no_mmap: bool,
    /// No progress on stderr.
    #[arg(long)]
    pub quiet: bool,
    /// Write the distribution even if no row was accepted (by default such an ingest fails
    /// and writes nothing: an empty distribution would load and answer with 0 vehicles).
    #[arg(long)]
    pub allow_empty: bool,
    /// `--format osm` only: take presence (vehicles per cell and hour) from this BSM-built
    /// distribution and headings from OSM, on its grid; without it, presence comes from the
    /// road-class model.
    #[arg(long)]
    pub presence_from: Option<PathBuf>,
    /// `--format osm` only: the share of all vehicles that the stored (equipped) counts
    /// represent in the presence model; `/accuracy`'s `penetration` should match it.
    #[arg(long, default_value_t = crate::traffic::predict::DEFAULT_PENETRATION)]
    pub penetration: f64,
    /// BsmP1 CSV files; a pipe, FIFO or `/dev/stdin` (e.g. `<(zcat part.csv.gz)`) is streamed
    /// by one thread. With `--format osm`, one `.osm` or `.osm.pbf` file.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
}

impl IngestArgs {
    /// `--name`, else the output file's stem, else `fallback`.
    pub fn output_name(&self, fallback: &str) -> String {
        self.name.clone().unwrap_or_else(|| {
            self.out
                .file_stem()
                .map_or_else(|| fallback.into(), |s| s.to_string_lossy().into_owned())
        })
    }
}

/// Human-readable summary of an ingest.
pub fn summary(outcome: &IngestOutcome, seconds: f64) -> String {
    let c = &outcome.counts;
    let mb = outcome.bytes as f64 / 1e6;
    format!(
        "ingested {mb:.1} MB in {seconds:.2} s ({:.0} MB/s; scan {:.2} s, merge {:.2} s, build {:.2} s)\n\
         lines              {}\n\
         accepted rows      {}\n\
         \x20 heading dropped (speed < 0.5 m/s) {}\n\
         skipped rows       {}\n\
         \x20 truncated           {}\n\
         \x20 malformed           {}\n\
         \x20 invalid position    {}\n\
         \x20 bad time            {}\n\
         \x20 outside coverage    {}\n\
         \x20 duplicate           {}\n\
         \x20 bad heading/speed   {}\n\
         header lines       {}\n\
         blank lines        {}\n\
         distinct vehicles  {}\n\
         local days         {}\n",
        mb / seconds.max(1e-9),
        outcome.phases.scan_s,
        outcome.phases.merge_s,
        outcome.phases.build_s,
        c.lines,
        c.accepted,
        c.heading_at_standstill,
        c.skipped(),
        c.truncated,
        c.malformed,
        c.invalid_position,
        c.bad_time,
        c.outside_coverage,
        c.duplicate,
        c.bad_heading,
        c.header_lines,
        c.blank_lines,
        outcome.distinct_vehicles,
        outcome.days_observed,
    )
}

/// Runs `cmm-accuracy ingest`.
pub fn run(args: IngestArgs) -> Result<(), CliError> {
    if args.format != InputFormat::Osm && args.presence_from.is_some() {
        return Err(CliError::Failed(
            "--presence-from applies to --format osm only".into(),
        ));
    }
    let started = Instant::now();
    let (distribution, summary_text, accepted) = match args.format {
        InputFormat::Osm => return super::osm::run(&args),
        InputFormat::Bsmp1 => {
            let outcome = ingest_bsmp1(&args)?;
            let text = summary(&outcome, started.elapsed().as_secs_f64());
            (outcome.distribution, text, outcome.counts.accepted)
        }
    };
    let mut stdout = std::io::stdout().lock();
    write!(stdout, "{summary_text}")?;
    if accepted == 0 && !args.allow_empty {
        return Err(CliError::Failed(format!(
            "no row was accepted (see the counts above), so {} was not written; \
             pass --allow-empty to write an empty distribution anyway",
            args.out.display()
        )));
    }
    distribution.write(&args.out)?;
    writeln!(stdout, "wrote {}", args.out.display())?;
    Ok(())
}

/// The BsmP1 ingest of `args`, with progress on stderr.
fn ingest_bsmp1(args: &IngestArgs) -> Result<IngestOutcome, CliError> {
    let time_zone: chrono_tz::Tz = args
        .time_zone
        .parse()
        .map_err(|_| CliError::Failed(format!("unknown time zone {:?}", args.time_zone)))?;
    let coverage = match &args.bbox {
        Some(text) => parse_bbox(text)?,
        None => ANN_ARBOR,
    };
    let name = args.output_name("bsmp1");
    let config = IngestConfig {
        name,
        coverage,
        time_zone,
        cell_size_m: args.cell_m,
        threads: args.threads,
        memory_map: !args.no_mmap,
    };
    let quiet = args.quiet;
    let mut last = Instant::now();
    let outcome = ingest_files(&args.inputs, &config, |done, total| {
        if !quiet && (last.elapsed().as_millis() >= 1000 || done == total) {
            last = Instant::now();
            if total == 0 || done > total {
                // Streamed input (a pipe): no total to compare with.
                eprint!("\ringest: {} MB read", done / 1_000_000);
            } else {
                let pct = 100.0 * done as f64 / total as f64;
                eprint!(
                    "\ringest: {pct:5.1}% ({} of {} MB)",
                    done / 1_000_000,
                    total / 1_000_000
                );
            }
        }
    })?;
    if !quiet {
        eprintln!();
    }
    Ok(outcome)
}
