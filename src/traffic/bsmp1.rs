//! Streaming ingest of Safety Pilot BsmP1 CSV into a [`TrafficDistribution`].
//!
//! Columns (19, header optional): `RxDevice,FileId,TxDevice,Gentime,TxRandom,MsgCount,DSecond,
//! Latitude,Longitude,Elevation,Speed,Heading,Ax,Ay,Az,Yawrate,PathCount,RadiusOfCurve,
//! Confidence`. `Gentime` is microseconds since 2004-01-01T00:00:00Z; `Speed` m/s; `Heading`
//! degrees clockwise from true north.
//!
//! # Row validation (each skipped row is counted under one reason, first match wins)
//!
//! 1. `truncated` and `malformed` ([`row::RowError`]): `truncated` is a row cut short (fewer
//!    than 19 fields, all of number characters, the complete ones that are read parse);
//!    `malformed` is anything else that is not a row: more than 19 fields, a required field
//!    (RxDevice, FileId, Gentime, Latitude, Longitude, Speed, Heading) empty or not a
//!    number, random bytes or other text, a line over 1 MiB. Not counted as skipped: blank
//!    lines and the header (the 19 column names, case-insensitive, anywhere in the file).
//! 2. `invalid_position`: the "unavailable" sentinels (latitude ≤ −89.9 or longitude ≤ −179.9,
//!    e.g. −89.999992 / −180.0), `(0, 0)`, or values out of range.
//! 3. `bad_time`: Gentime before 2004 or after 2100.
//! 4. `outside_coverage`: position outside the coverage box.
//! 5. `duplicate`: same (RxDevice, FileId, Gentime) as an earlier row of the same trip run.
//!    Duplicate detection keeps only the current trip's generation times (rows of a trip are
//!    contiguous in BsmP1 exports; memory stays bounded by one trip).
//! 6. `bad_heading`: heading not finite or outside [0, 360], or speed negative / not finite.
//!
//! Kept with heading dropped (counted as `heading_at_standstill`): speed below
//! [`STANDSTILL_SPEED_M_S`]; the position still counts towards presence.
//!
//! # Aggregation
//!
//! Presence is the set of distinct (cell, UTC hour, RxDevice) triples; after the scan each
//! triple adds one vehicle to its cell in the local hour-of-week and month-hour bins (local
//! time from the UTC hour in the distribution's time zone, so DST is handled by chrono-tz;
//! the repeated hour of the autumn change maps two UTC hours to one local bin, on a 25-hour
//! day). Headings are counted per record into 10° bins. A local date is observed when any
//! valid row falls on it; `days_observed` of an hour-of-week bin is the number of observed
//! dates with that weekday, of a month-hour bin the number in that month.
//!
//! A distribution also records its observed UTC hours (those of accepted rows), from which
//! `days_observed` follows, so that shards can be merged exactly ([`crate::traffic::merge`]).
//!
//! # Modules
//!
//! [`source`] (memory map or read, lines of a byte range), [`row`] (one line's fields, or
//! why it is not a row), [`aggregate`] (per-thread presence and heading tables) and
//! [`build`] (the distribution from the merged aggregate).
//!
//! # Parallelism and memory
//!
//! Each input file is split into byte ranges, one per thread (`std::thread::scope`); a
//! thread owns every line that starts inside its range. Threads memory-map their part of the
//! file in 64 MiB windows (or read 256 KiB blocks when a file cannot be mapped), keep private
//! aggregates, and are merged at the end (the first partial is the base; the presence set
//! and the heading tables of the others are merged on two threads). The hour-of-week and
//! month-hour tables are then built on two threads, and identical heading histograms are
//! stored once.
//!
//! Memory: the presence set (≈ 16 bytes per distinct cell-hour-vehicle, e.g. ≈ 3 MB for the
//! trip-starts month), heading tables of 144 bytes per (cell, bin) seen plus a direct index
//! of 4 bytes per possible (cell, bin) (6 MB per thread for Ann Arbor at 200 m; grids over
//! 4 M keys fall back to a hash index), one trip's generation times and one mapped window
//! per thread. A multi-year, 300 GB ingest should be run per month (one output per month,
//! combined with `cmm-accuracy merge`): the presence set is the only part that grows with
//! the span.
//!
//! The input files must not be truncated or rewritten while they are ingested (a mapped
//! page past a new end of file would fault); `IngestConfig::memory_map = false` (`ingest
//! --no-mmap`) reads them instead.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use serde::Serialize;

use super::distribution::{BoundingBox, Grid, TrafficDistribution, DEFAULT_CELL_SIZE_M};
use super::DistributionError;

mod aggregate;
mod build;
pub mod row;
mod source;

use aggregate::{Context, Partial};
use build::build_distribution;

/// Below this speed (m/s) a heading is taken as meaningless (GNSS heading at standstill).
pub const STANDSTILL_SPEED_M_S: f64 = 0.5;
/// Unix time of the BsmP1 epoch 2004-01-01T00:00:00Z, seconds.
pub const GENTIME_EPOCH_UNIX_S: i64 = 1_072_915_200;
/// Ann Arbor coverage used by the paper (and the default for ingest).
pub const ANN_ARBOR: BoundingBox = BoundingBox {
    min_lat: 42.2197,
    min_lon: -83.8074,
    max_lat: 42.3279,
    max_lon: -83.6701,
};

/// Ingest parameters.
#[derive(Debug, Clone)]
pub struct IngestConfig {
    pub name: String,
    pub coverage: BoundingBox,
    pub time_zone: chrono_tz::Tz,
    pub cell_size_m: f64,
    /// Worker threads; `0` means all available cores.
    pub threads: usize,
    /// Memory-map regular files (default) rather than `read` them into buffers; the output
    /// is the same either way.
    pub memory_map: bool,
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            name: "bsmp1".into(),
            coverage: ANN_ARBOR,
            time_zone: chrono_tz::America::Detroit,
            cell_size_m: DEFAULT_CELL_SIZE_M,
            threads: 0,
            memory_map: true,
        }
    }
}

/// Row counts of an ingest.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct IngestCounts {
    pub lines: u64,
    pub header_lines: u64,
    pub blank_lines: u64,
    pub accepted: u64,
    pub heading_at_standstill: u64,
    pub truncated: u64,
    pub malformed: u64,
    pub invalid_position: u64,
    pub bad_time: u64,
    pub outside_coverage: u64,
    pub duplicate: u64,
    pub bad_heading: u64,
}

impl IngestCounts {
    pub(crate) fn add(&mut self, o: &IngestCounts) {
        self.lines += o.lines;
        self.header_lines += o.header_lines;
        self.blank_lines += o.blank_lines;
        self.accepted += o.accepted;
        self.heading_at_standstill += o.heading_at_standstill;
        self.truncated += o.truncated;
        self.malformed += o.malformed;
        self.invalid_position += o.invalid_position;
        self.bad_time += o.bad_time;
        self.outside_coverage += o.outside_coverage;
        self.duplicate += o.duplicate;
        self.bad_heading += o.bad_heading;
    }

    /// Rows skipped for any reason.
    pub fn skipped(&self) -> u64 {
        self.truncated
            + self.malformed
            + self.invalid_position
            + self.bad_time
            + self.outside_coverage
            + self.duplicate
            + self.bad_heading
    }
}

/// Result of an ingest: the distribution plus its counts.
#[derive(Debug)]
pub struct IngestOutcome {
    pub distribution: TrafficDistribution,
    pub counts: IngestCounts,
    pub distinct_vehicles: usize,
    pub days_observed: usize,
    pub bytes: u64,
    pub phases: PhaseTimes,
}

/// Wall-clock seconds of the ingest's phases: the parallel scan of the files, the serial
/// merge of the per-thread aggregates, and the build of the distribution. Scan time grows
/// with the input; merge and build grow with the output (cells × bins × vehicles seen).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PhaseTimes {
    pub scan_s: f64,
    pub merge_s: f64,
    pub build_s: f64,
}

/// Aggregates the lines starting in `[start, end)` of `path`.
fn scan_range(
    path: &Path,
    start: u64,
    end: u64,
    ctx: &Context<'_>,
    progress: &AtomicU64,
) -> Result<Partial, DistributionError> {
    let mut partial = Partial::new(ctx);
    source::scan_lines(path, start, end, ctx.memory_map, progress, |line| {
        partial.line(line, ctx)
    })
    .map_err(|source| DistributionError::Io {
        path: path.display().to_string(),
        source,
    })?;
    partial.flush();
    Ok(partial)
}

/// Ingests BsmP1 files. Regular files are split between the threads; anything else (a pipe,
/// `/dev/stdin`, a process substitution such as `<(zcat part.csv.gz)`) is streamed by one
/// thread. `progress` is called about ten times a second with (bytes read, total bytes of
/// the regular files); streamed bytes count in the first only, so it can exceed the second.
pub fn ingest_files(
    paths: &[PathBuf],
    config: &IngestConfig,
    mut progress: impl FnMut(u64, u64),
) -> Result<IngestOutcome, DistributionError> {
    let grid = Grid::new(&config.coverage, config.cell_size_m);
    let ctx = Context {
        grid: &grid,
        coverage: &config.coverage,
        tz: &config.time_zone,
        memory_map: config.memory_map,
    };
    let threads = if config.threads == 0 {
        crate::parallelism::available()
    } else {
        config.threads
    };
    let mut sizes = Vec::with_capacity(paths.len());
    for path in paths {
        let meta = std::fs::metadata(path).map_err(|source| DistributionError::Io {
            path: path.display().to_string(),
            source,
        })?;
        // A pipe, FIFO or character device (e.g. `/dev/stdin`, or `<(zcat part.csv.gz)`) has
        // no size to split: it is streamed whole by one thread.
        sizes.push(meta.is_file().then_some(meta.len()));
    }
    let total: u64 = sizes.iter().flatten().sum();
    // Workers read a little past their ranges; without streams, never report over 100%.
    let any_stream = sizes.iter().any(Option::is_none);
    let report = |read: u64| if any_stream { read } else { read.min(total) };
    let done = AtomicU64::new(0);
    // The first partial becomes the base (moved, not re-inserted); the others merge into it.
    let mut merged: Option<Partial> = None;
    let mut phases = PhaseTimes::default();
    let mut streamed = 0u64;
    for (path, &size) in paths.iter().zip(&sizes) {
        let file_start = Instant::now();
        let ranges: Vec<(u64, u64)> = match size {
            Some(size) => (0..threads as u64)
                .map(|t| (size * t / threads as u64, size * (t + 1) / threads as u64))
                .filter(|(a, b)| b > a)
                .collect(),
            None => vec![(0, u64::MAX)],
        };
        let done_before = done.load(Ordering::Relaxed);
        let partials = std::thread::scope(|scope| {
            let (finished_tx, finished) = std::sync::mpsc::channel::<()>();
            let handles: Vec<_> = ranges
                .iter()
                .map(|&(a, b)| {
                    let ctx = &ctx;
                    let done = &done;
                    let finished_tx = finished_tx.clone();
                    scope.spawn(move || {
                        let partial = scan_range(path, a, b, ctx, done);
                        let _ = finished_tx.send(());
                        partial
                    })
                })
                .collect();
            drop(finished_tx);
            // Report progress while the workers run; wake as soon as the last one ends
            // (a polling sleep would add up to its period to every file).
            let mut running = handles.len();
            while running > 0 {
                progress(report(done.load(Ordering::Relaxed)), total);
                match finished.recv_timeout(std::time::Duration::from_millis(100)) {
                    Ok(()) => running -= 1,
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                    // A worker panicked before reporting: join() below re-raises it.
                    Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
                }
            }
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
                })
                .collect::<Vec<_>>()
        });
        if size.is_none() {
            // A stream is read by its worker alone, so the counter's rise is its length.
            streamed += done.load(Ordering::Relaxed) - done_before;
        }
        let merge_start = Instant::now();
        phases.scan_s += merge_start.duration_since(file_start).as_secs_f64();
        for partial in partials {
            let partial = partial?;
            match merged.as_mut() {
                Some(base) => base.merge(partial),
                None => merged = Some(partial),
            }
        }
        phases.merge_s += merge_start.elapsed().as_secs_f64();
    }
    let bytes = total + streamed;
    progress(bytes, bytes);
    // No input bytes at all (empty files): an empty distribution.
    let mut merged = merged.unwrap_or_else(|| Partial::new(&ctx));
    merged.flush();
    let build_start = Instant::now();
    let mut outcome = build_distribution(merged, &grid, config, paths, bytes)?;
    phases.build_s = build_start.elapsed().as_secs_f64();
    outcome.phases = phases;
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use chrono::{TimeZone, Utc};
    use std::fs::File;

    /// Mapped and read input give the same file at any thread count, with windows, chunks
    /// and blocks (small in unit tests) cut through lines everywhere.
    #[test]
    fn mapped_and_read_ingests_agree_across_boundaries() {
        use std::io::Write;
        let path =
            std::env::temp_dir().join(format!("cmm-bsmp1-boundaries-{}.csv", std::process::id()));
        let mut f = File::create(&path).unwrap();
        writeln!(f, "RxDevice,FileId,TxDevice,Gentime,TxRandom,MsgCount,DSecond,Latitude,Longitude,Elevation,Speed,Heading,Ax,Ay,Az,Yawrate,PathCount,RadiusOfCurve,Confidence").unwrap();
        for i in 0..2_500u64 {
            let lat = 42.23 + (i * 37 % 1000) as f64 * 9e-5;
            let lon = -83.80 + (i * 53 % 1000) as f64 * 1.2e-4;
            let t = 293_255_069_548_232 + (i / 7) * 3_600_000_000 + i * 100_000;
            let speed = if i % 11 == 0 { 0.1 } else { 9.5 };
            writeln!(f, "{},{},{},{t},1,2,3,{lat:.6},{lon:.6},250.0,{speed},{}.5,0.1,0.2,0.0,0.3,5.0,3276.7,50", i % 60, i / 25, i % 60, i * 7 % 360).unwrap();
        }
        drop(f);
        assert!(std::fs::metadata(&path).unwrap().len() > 4 * source::WINDOW_BYTES);
        let run = |threads: usize, memory_map: bool| {
            let config = IngestConfig {
                threads,
                memory_map,
                ..IngestConfig::default()
            };
            let out = ingest_files(std::slice::from_ref(&path), &config, |_, _| {}).unwrap();
            (out.counts.clone(), out.distribution.to_bytes().unwrap())
        };
        let (counts, bytes) = run(1, false);
        assert_eq!(counts.lines, 2_501);
        assert_eq!(counts.header_lines, 1);
        assert_eq!(counts.accepted, 2_500);
        for threads in [1, 2, 3, 5] {
            for memory_map in [true, false] {
                let (c, b) = run(threads, memory_map);
                assert_eq!(c, counts, "{threads} threads, memory map {memory_map}");
                assert!(b == bytes, "{threads} threads, memory map {memory_map}");
            }
        }
        std::fs::remove_file(&path).ok();
    }

    #[test]
    fn gentime_epoch_is_2004() {
        let t = Utc.timestamp_opt(GENTIME_EPOCH_UNIX_S, 0).unwrap();
        assert_eq!(t.to_rfc3339(), "2004-01-01T00:00:00+00:00");
    }
}
