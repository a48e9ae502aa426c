//! Streaming ingest of Safety Pilot BsmP1 CSV into a [`TrafficDistribution`].
//!
//! Columns (19, header optional): `RxDevice,FileId,TxDevice,Gentime,TxRandom,MsgCount,DSecond,
//! Latitude,Longitude,Elevation,Speed,Heading,Ax,Ay,Az,Yawrate,PathCount,RadiusOfCurve,
//! Confidence`. `Gentime` is microseconds since 2004-01-01T00:00:00Z; `Speed` m/s; `Heading`
//! degrees clockwise from true north.
//!
//! # Row validation (each skipped row is counted under one reason, first match wins)
//!
//! 1. `truncated`: not 19 fields, or a required field (RxDevice, FileId, Gentime, Latitude,
//!    Longitude, Speed, Heading) is empty or not a number.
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
//! per thread. A multi-year, 300 GB ingest should be run per month (one output per month):
//! the presence set is the only part that grows with the span.
//!
//! The input files must not be truncated or rewritten while they are ingested (a mapped
//! page past a new end of file would fault); `IngestConfig::memory_map = false` (`ingest
//! --no-mmap`) reads them instead.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::hash::{BuildHasherDefault, Hasher};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use chrono::{DateTime, Datelike, TimeZone, Utc};
use serde::Serialize;

use super::csv_fields::{comma_positions, parse_f64, parse_u64};
use super::distribution::{
    hour_of_week_bin, month_hour_bin, BoundingBox, CellStats, Grid, Metadata, TimeBin,
    TrafficDistribution, DEFAULT_CELL_SIZE_M, HEADING_BINS, HOURS_PER_WEEK, MONTH_HOUR_BINS,
};
use super::TrafficError;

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

const FIELDS: usize = 19;
/// Fields up to and including Heading (index 11), the last one the ingest reads.
const USED_FIELDS: usize = 12;

/// FxHash-style multiplicative hasher for the small integer keys of the ingest tables
/// (SipHash's DoS resistance is not needed for our own keys, and it costs ~4× more).
#[derive(Default, Clone, Copy)]
struct FastHasher(u64);

impl Hasher for FastHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        // 8 bytes per step: heading histograms ([u32; 36]) are hashed as 144 raw bytes.
        let mut words = bytes.chunks_exact(8);
        for word in &mut words {
            self.write_u64(u64::from_le_bytes(word.try_into().unwrap_or([0; 8])));
        }
        for &b in words.remainder() {
            self.write_u64(u64::from(b));
        }
    }
    fn write_u16(&mut self, n: u16) {
        self.write_u64(u64::from(n));
    }
    fn write_u32(&mut self, n: u32) {
        self.write_u64(u64::from(n));
    }
    fn write_i32(&mut self, n: i32) {
        self.write_u64(n as u64);
    }
    fn write_u64(&mut self, n: u64) {
        self.0 = (self.0.rotate_left(5) ^ n).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
    fn write_usize(&mut self, n: usize) {
        self.write_u64(n as u64);
    }
}

type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<FastHasher>>;
type FastSet<K> = HashSet<K, BuildHasherDefault<FastHasher>>;

/// Read size when the file is read rather than mapped: small enough that the block stays in
/// L2 cache between the kernel's copy and the parse (4 MiB blocks made the copy itself ~15%
/// of the profile).
/// (Unit tests use small, unaligned sizes so that small files cross every kind of boundary.)
const BLOCK_BYTES: usize = if cfg!(test) { 7_001 } else { 256 << 10 };
/// Mapped window: the address space and resident pages a thread holds at once.
const WINDOW_BYTES: u64 = if cfg!(test) { 40_009 } else { 64 << 20 };
/// Bytes handed out per chunk from a mapped window (the progress granularity).
const MAPPED_CHUNK_BYTES: usize = if cfg!(test) { 10_007 } else { 1 << 20 };

/// Where a scanning thread's bytes come from, from a start offset to the end of the file.
///
/// Regular files are memory-mapped, one [`WINDOW_BYTES`] window at a time, and parsed in
/// place: that saves the kernel's copy into a user buffer, about 15% of the ingest's time.
/// Anything that cannot be mapped is read in [`BLOCK_BYTES`] blocks. The input must not be
/// truncated while it is ingested (a mapped page past the new end would fault).
enum ChunkSource {
    Mapped {
        file: File,
        len: u64,
        next_window: u64,
        window: Option<memmap2::Mmap>,
        used: usize,
    },
    Read {
        file: File,
        block: Vec<u8>,
    },
}

impl ChunkSource {
    fn open(path: &Path, start: u64, memory_map: bool) -> std::io::Result<Self> {
        let mut file = File::open(path)?;
        let meta = file.metadata()?;
        if memory_map && meta.is_file() {
            return Ok(Self::Mapped {
                file,
                len: meta.len(),
                next_window: start,
                window: None,
                used: 0,
            });
        }
        if start > 0 {
            file.seek(SeekFrom::Start(start))?;
        }
        Ok(Self::Read {
            file,
            block: vec![0u8; BLOCK_BYTES],
        })
    }

    /// The next bytes of the file; empty at its end.
    fn next_chunk(&mut self) -> std::io::Result<&[u8]> {
        match self {
            Self::Read { file, block } => {
                let read = file.read(block)?;
                Ok(&block[..read])
            }
            Self::Mapped {
                file,
                len,
                next_window,
                window,
                used,
            } => {
                if window.as_ref().is_none_or(|w| *used >= w.len()) {
                    *window = None;
                    if *next_window >= *len {
                        return Ok(&[]);
                    }
                    let size = (*len - *next_window).min(WINDOW_BYTES) as usize;
                    // SAFETY: the map is read-only and private to this thread; it is only
                    // unsound if another process truncates or rewrites the file meanwhile,
                    // which the ingest documents as unsupported.
                    let map = unsafe {
                        memmap2::MmapOptions::new()
                            .offset(*next_window)
                            .len(size)
                            .map(&*file)?
                    };
                    // Read-ahead hint only; failure changes nothing but speed.
                    let _ = map.advise(memmap2::Advice::Sequential);
                    *next_window += size as u64;
                    *used = 0;
                    *window = Some(map);
                }
                let Some(map) = window.as_ref() else {
                    return Ok(&[]);
                };
                let begin = *used;
                *used = (begin + MAPPED_CHUNK_BYTES).min(map.len());
                Ok(&map[begin..*used])
            }
        }
    }
}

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
    pub invalid_position: u64,
    pub bad_time: u64,
    pub outside_coverage: u64,
    pub duplicate: u64,
    pub bad_heading: u64,
}

impl IngestCounts {
    fn add(&mut self, o: &IngestCounts) {
        self.lines += o.lines;
        self.header_lines += o.header_lines;
        self.blank_lines += o.blank_lines;
        self.accepted += o.accepted;
        self.heading_at_standstill += o.heading_at_standstill;
        self.truncated += o.truncated;
        self.invalid_position += o.invalid_position;
        self.bad_time += o.bad_time;
        self.outside_coverage += o.outside_coverage;
        self.duplicate += o.duplicate;
        self.bad_heading += o.bad_heading;
    }

    /// Rows skipped for any reason.
    pub fn skipped(&self) -> u64 {
        self.truncated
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

/// A parsed row that passed validation.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Row {
    rx_device: u32,
    file_id: u64,
    gentime_us: u64,
    lat: f64,
    lon: f64,
    speed: f64,
    heading: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Parsed {
    Header,
    Blank,
    Truncated,
}

fn parse_row(line: &[u8]) -> Result<Row, Parsed> {
    let line = match line.last() {
        Some(b'\r') => &line[..line.len() - 1],
        _ => line,
    };
    if line.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(Parsed::Blank);
    }
    // Only the 7 columns used (the last is Heading, field 11) are located; the other
    // commas are only counted.
    let mut commas = [0usize; USED_FIELDS];
    let count = comma_positions(line, &mut commas);
    if count >= FIELDS {
        return Err(Parsed::Truncated);
    }
    if count != FIELDS - 1 || line.last() == Some(&b',') {
        if line.first().is_some_and(|b| b.is_ascii_alphabetic()) {
            return Err(Parsed::Header);
        }
        return Err(Parsed::Truncated);
    }
    if line.first().is_some_and(|b| b.is_ascii_alphabetic()) {
        return Err(Parsed::Header);
    }
    // Field `i` is `line[start(i)..end(i)]`.
    let start = |i: usize| if i == 0 { 0 } else { commas[i - 1] + 1 };
    let end = |i: usize| commas[i];
    let int = |i: usize| parse_u64(&line[start(i)..end(i)]).ok_or(Parsed::Truncated);
    let real = |i: usize| parse_f64(&line[start(i)..end(i)]).ok_or(Parsed::Truncated);
    Ok(Row {
        rx_device: u32::try_from(int(0)?).map_err(|_| Parsed::Truncated)?,
        file_id: int(1)?,
        gentime_us: int(3)?,
        lat: real(7)?,
        lon: real(8)?,
        speed: real(10)?,
        heading: real(11)?,
    })
}

/// Local bins of one UTC hour.
#[derive(Debug, Clone, Copy)]
struct HourInfo {
    hour_of_week: u16,
    month_hour: u16,
    /// Days since 1970-01-01 of the local calendar date.
    local_day: i32,
}

fn hour_info(utc_hour: i64, tz: &chrono_tz::Tz) -> Option<HourInfo> {
    let utc: DateTime<Utc> = Utc.timestamp_opt(utc_hour * 3600, 0).single()?;
    let local = utc.with_timezone(tz);
    Some(HourInfo {
        hour_of_week: hour_of_week_bin(&local) as u16,
        month_hour: month_hour_bin(&local) as u16,
        local_day: local.date_naive().num_days_from_ce() - 719_163,
    })
}

/// Heading counts per (cell, time bin) key, in 10° bins. Rows of one trace hit the same key
/// for many rows in a row, so the last key's slot is remembered and the lookup skipped.
/// The increments themselves are queued and applied [`PENDING`] at a time: on sparse data
/// (trip starts) each one is a cache miss, and a tight loop of independent increments lets
/// the CPU overlap those misses (addition commutes, so the counts are the same).
#[derive(Default)]
struct HeadingTable {
    index: SlotIndex,
    /// The key of each slot.
    keys: Vec<(u32, u16)>,
    counts: Vec<[u32; HEADING_BINS]>,
    last: Option<((u32, u16), u32)>,
    pending: Vec<((u32, u16), u8)>,
}

/// Where a key's slot is found. A grid of up to [`DENSE_INDEX_LIMIT`] (cell, bin) keys gets
/// a direct array (one memory access per lookup, 4 bytes per key: 2.3 MB for Ann Arbor's
/// hour-of-week table); larger grids fall back to a hash map.
enum SlotIndex {
    /// The slot at `cell × bins + bin`; [`NO_SLOT`] for none yet.
    Dense {
        slots: Vec<u32>,
        bins: u32,
    },
    Sparse(FastMap<(u32, u16), u32>),
}

impl Default for SlotIndex {
    fn default() -> Self {
        Self::Sparse(FastMap::default())
    }
}

/// "No slot yet" in a dense [`SlotIndex`]. Deliberately not 0: a zeroed allocation comes from
/// `calloc` as the kernel's shared zero page, and the first write after a lookup's read then
/// takes a copy-on-write fault with a TLB shoot-down on every other core. In a fresh
/// 2-thread process those faults were a third of the ingest's time (and made it slower than
/// 1 thread); an array filled with a non-zero value is written, and so faulted in, up front.
const NO_SLOT: u32 = u32::MAX;

/// Largest `cells × bins` given a dense [`SlotIndex`] (16 MB per table and thread).
const DENSE_INDEX_LIMIT: u64 = 4 << 20;

/// Queue length of [`HeadingTable`] increments.
const PENDING: usize = 64;

impl HeadingTable {
    /// A table for keys `(cell < cells, bin < bins)`.
    fn new(cells: u32, bins: u32) -> Self {
        let size = u64::from(cells) * u64::from(bins);
        let index = if size <= DENSE_INDEX_LIMIT {
            SlotIndex::Dense {
                slots: vec![NO_SLOT; size as usize],
                bins,
            }
        } else {
            SlotIndex::default()
        };
        Self {
            index,
            ..Self::default()
        }
    }

    fn slot(&mut self, key: (u32, u16)) -> usize {
        if let Some((k, slot)) = self.last {
            if k == key {
                return slot as usize;
            }
        }
        let next = self.counts.len() as u32;
        let slot = match &mut self.index {
            SlotIndex::Dense { slots, bins } => {
                // In range by construction: cells come from the grid, bins from the clock.
                let entry = &mut slots[(key.0 * *bins + u32::from(key.1)) as usize];
                if *entry == NO_SLOT {
                    *entry = next;
                }
                *entry
            }
            SlotIndex::Sparse(map) => *map.entry(key).or_insert(next),
        };
        if slot == next {
            self.counts.push([0; HEADING_BINS]);
            self.keys.push(key);
        }
        self.last = Some((key, slot));
        slot as usize
    }

    fn add(&mut self, key: (u32, u16), bin: usize) {
        self.pending.push((key, bin as u8));
        if self.pending.len() >= PENDING {
            self.flush();
        }
    }

    /// Applies the queued increments: slot lookups first, then the increments, each as a
    /// tight loop (the order in which slots are created does not reach the output).
    fn flush(&mut self) {
        let mut pending = std::mem::take(&mut self.pending);
        debug_assert!(pending.len() <= PENDING);
        let mut slots = [0u32; PENDING];
        for (slot, &(key, _)) in slots.iter_mut().zip(&pending) {
            *slot = self.slot(key) as u32;
        }
        for (&slot, &(_, bin)) in slots.iter().zip(&pending) {
            self.counts[slot as usize][usize::from(bin)] += 1;
        }
        pending.clear();
        self.pending = pending;
    }

    /// Slot of `key` in [`Self::counts`]; call [`Self::flush`] first.
    fn slot_of(&self, key: (u32, u16)) -> Option<usize> {
        debug_assert!(self.pending.is_empty());
        match &self.index {
            SlotIndex::Dense { slots, bins } => slots
                .get((key.0 * *bins + u32::from(key.1)) as usize)
                .and_then(|&s| (s != NO_SLOT).then_some(s as usize)),
            SlotIndex::Sparse(map) => map.get(&key).map(|&slot| slot as usize),
        }
    }

    /// Counts of `key`; call [`Self::flush`] first.
    #[cfg(test)]
    fn get(&self, key: (u32, u16)) -> Option<&[u32; HEADING_BINS]> {
        self.slot_of(key).map(|slot| &self.counts[slot])
    }

    fn merge(&mut self, mut other: HeadingTable) {
        self.flush();
        other.flush();
        for (&key, h) in other.keys.iter().zip(&other.counts) {
            let target = self.slot(key);
            self.counts[target]
                .iter_mut()
                .zip(h)
                .for_each(|(a, b)| *a += b);
        }
    }
}

/// The generation times seen in the current trip, for duplicate detection. BsmP1 traces are
/// time-ordered, so while the times increase they are kept in a vector (a new time is then
/// new by comparison with the last one, no hashing); the first out-of-order time moves them
/// into a hash set. Either way the answer is exact set membership.
#[derive(Default)]
struct TripTimes {
    increasing: Vec<u64>,
    set: FastSet<u64>,
    unordered: bool,
}

impl TripTimes {
    fn clear(&mut self) {
        self.increasing.clear();
        self.set.clear();
        self.unordered = false;
    }

    /// Records `t`; `false` when it was already recorded.
    fn insert(&mut self, t: u64) -> bool {
        if !self.unordered {
            if self.increasing.last().is_none_or(|&last| t > last) {
                self.increasing.push(t);
                return true;
            }
            self.unordered = true;
            self.set.extend(self.increasing.drain(..));
        }
        self.set.insert(t)
    }
}

/// Per-thread aggregate.
#[derive(Default)]
struct Partial {
    counts: IngestCounts,
    presence: FastSet<(u32, u32, u32)>,
    how_headings: HeadingTable,
    mh_headings: HeadingTable,
    hours: FastMap<u32, HourInfo>,
    devices: FastSet<u32>,
    current_trip: Option<(u32, u64)>,
    trip_times: TripTimes,
    /// The last presence key inserted (10 Hz traces repeat it for many rows).
    last_presence: Option<(u32, u32, u32)>,
    /// Presence keys not yet inserted (see [`Partial::flush_presence`]).
    pending_presence: Vec<(u32, u32, u32)>,
    /// The last UTC hour looked up and its bins.
    last_hour: Option<(u32, HourInfo)>,
}

struct Context<'a> {
    grid: &'a Grid,
    coverage: &'a BoundingBox,
    tz: &'a chrono_tz::Tz,
    memory_map: bool,
}

impl Partial {
    fn new(ctx: &Context<'_>) -> Self {
        let cells = ctx.grid.nx * ctx.grid.ny;
        Self {
            how_headings: HeadingTable::new(cells, HOURS_PER_WEEK as u32),
            mh_headings: HeadingTable::new(cells, MONTH_HOUR_BINS as u32),
            ..Self::default()
        }
    }

    fn line(&mut self, line: &[u8], ctx: &Context<'_>) {
        self.counts.lines += 1;
        let row = match parse_row(line) {
            Ok(row) => row,
            Err(Parsed::Header) => return self.counts.header_lines += 1,
            Err(Parsed::Blank) => return self.counts.blank_lines += 1,
            Err(Parsed::Truncated) => return self.counts.truncated += 1,
        };
        let position_ok = row.lat.is_finite()
            && row.lon.is_finite()
            && row.lat > -89.9
            && row.lat <= 90.0
            && row.lon > -179.9
            && row.lon <= 180.0
            && !(row.lat == 0.0 && row.lon == 0.0);
        if !position_ok {
            return self.counts.invalid_position += 1;
        }
        // 2004..2100 in µs since 2004.
        if row.gentime_us > 3_000_000_000_000_000 {
            return self.counts.bad_time += 1;
        }
        if !ctx.coverage.contains(row.lat, row.lon) {
            return self.counts.outside_coverage += 1;
        }
        let Some((cx, cy)) = ctx.grid.cell_of(row.lat, row.lon) else {
            return self.counts.outside_coverage += 1;
        };
        let trip = (row.rx_device, row.file_id);
        if self.current_trip != Some(trip) {
            self.current_trip = Some(trip);
            self.trip_times.clear();
        }
        if !self.trip_times.insert(row.gentime_us) {
            return self.counts.duplicate += 1;
        }
        let heading_ok = row.heading.is_finite()
            && (0.0..=360.0).contains(&row.heading)
            && row.speed.is_finite()
            && row.speed >= 0.0;
        if !heading_ok {
            return self.counts.bad_heading += 1;
        }
        let utc_hour = (GENTIME_EPOCH_UNIX_S + (row.gentime_us / 1_000_000) as i64) / 3600;
        let info = match self.last_hour {
            Some((h, info)) if h == utc_hour as u32 => info,
            _ => {
                let info = match self.hours.get(&(utc_hour as u32)) {
                    Some(info) => *info,
                    None => match hour_info(utc_hour, ctx.tz) {
                        Some(info) => {
                            self.hours.insert(utc_hour as u32, info);
                            info
                        }
                        None => return self.counts.bad_time += 1,
                    },
                };
                self.last_hour = Some((utc_hour as u32, info));
                info
            }
        };
        self.counts.accepted += 1;
        let cell = u32::from(cy) * ctx.grid.nx + u32::from(cx);
        let key = (cell, utc_hour as u32, row.rx_device);
        if self.last_presence != Some(key) {
            self.last_presence = Some(key);
            self.pending_presence.push(key);
            if self.pending_presence.len() >= PENDING {
                self.flush_presence();
            }
        }
        if row.speed < STANDSTILL_SPEED_M_S {
            self.counts.heading_at_standstill += 1;
            return;
        }
        let bin = ((row.heading / 10.0) as usize).min(HEADING_BINS - 1);
        self.how_headings.add((cell, info.hour_of_week), bin);
        self.mh_headings.add((cell, info.month_hour), bin);
    }

    /// Inserts the queued presence keys; queued for the same reason as heading increments
    /// (the build sorts what it reads from the set, so insertion order does not matter).
    fn flush_presence(&mut self) {
        for &key in &self.pending_presence {
            if self.presence.insert(key) {
                self.devices.insert(key.2);
            }
        }
        self.pending_presence.clear();
    }

    /// Applies queued work; due before the partial is merged or read.
    fn flush(&mut self) {
        self.flush_presence();
        self.how_headings.flush();
        self.mh_headings.flush();
    }

    /// Adds `other` into `self`: the presence set on a second thread, the heading tables
    /// on this one (the parts are independent; on the trip-starts file the merge is ~5% of
    /// the ingest).
    fn merge(&mut self, other: Partial) {
        let Partial {
            counts,
            presence,
            how_headings,
            mh_headings,
            hours,
            devices,
            ..
        } = other;
        self.counts.add(&counts);
        let (own_presence, own_devices) = (&mut self.presence, &mut self.devices);
        std::thread::scope(|scope| {
            let sets = scope.spawn(move || {
                own_presence.extend(presence);
                own_devices.extend(devices);
            });
            self.how_headings.merge(how_headings);
            self.mh_headings.merge(mh_headings);
            self.hours.extend(hours);
            sets.join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        });
    }
}

/// Processes the lines starting in `[start, end)` of `path`.
fn scan_range(
    path: &Path,
    start: u64,
    end: u64,
    ctx: &Context<'_>,
    progress: &AtomicU64,
) -> Result<Partial, TrafficError> {
    let io = |source| TrafficError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut partial = Partial::new(ctx);
    // Begin one byte early so that a line starting exactly at `start` is seen as owned.
    let mut pos = start.saturating_sub(1);
    let mut source = ChunkSource::open(path, pos, ctx.memory_map).map_err(io)?;
    let mut skip_first = start > 0;
    let mut carry: Vec<u8> = Vec::new();
    loop {
        let mut data = source.next_chunk().map_err(io)?;
        let read = data.len();
        if read == 0 {
            break;
        }
        progress.fetch_add(read as u64, Ordering::Relaxed);
        let block_start = pos;
        pos += read as u64;
        let mut line_start = block_start;
        if skip_first {
            match memchr::memchr(b'\n', data) {
                Some(i) => {
                    data = &data[i + 1..];
                    line_start = block_start + i as u64 + 1;
                    skip_first = false;
                }
                None => continue,
            }
        }
        let mut done = false;
        // memchr per line measured faster here than one fused newline-and-comma bitmask
        // pass over the chunk (which was ~10% slower end to end).
        let mut begin = 0usize;
        while let Some(i) = memchr::memchr(b'\n', &data[begin..]) {
            let newline = begin + i;
            let owner_start = if carry.is_empty() {
                line_start
            } else {
                line_start - carry.len() as u64
            };
            if owner_start >= end {
                done = true;
                break;
            }
            if carry.is_empty() {
                partial.line(&data[begin..newline], ctx);
            } else {
                carry.extend_from_slice(&data[begin..newline]);
                let line = std::mem::take(&mut carry);
                partial.line(&line, ctx);
            }
            line_start += (newline + 1 - begin) as u64;
            begin = newline + 1;
        }
        if done {
            carry.clear();
            break;
        }
        carry.extend_from_slice(&data[begin..]);
        if carry.len() > 1 << 20 {
            // A "line" over 1 MiB is garbage: count it once and resynchronise.
            partial.counts.lines += 1;
            partial.counts.truncated += 1;
            carry.clear();
            skip_first = true;
        }
        if pos > end.saturating_add(1 << 20) && carry.is_empty() {
            break;
        }
    }
    if !carry.is_empty() {
        let owner_start = pos - carry.len() as u64;
        if owner_start < end {
            // Last line without a trailing newline.
            partial.line(&carry, ctx);
        }
    }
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
) -> Result<IngestOutcome, TrafficError> {
    let grid = Grid::new(&config.coverage, config.cell_size_m);
    let ctx = Context {
        grid: &grid,
        coverage: &config.coverage,
        tz: &config.time_zone,
        memory_map: config.memory_map,
    };
    let threads = if config.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        config.threads
    };
    let mut sizes = Vec::with_capacity(paths.len());
    for path in paths {
        let meta = std::fs::metadata(path).map_err(|source| TrafficError::Io {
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

/// A table built by [`bin_table`]: its bins, whose `heading_profile`s index `profiles`, the
/// distinct heading histograms, and the index of those.
struct BinTable {
    bins: Vec<TimeBin>,
    profiles: Vec<[u32; HEADING_BINS]>,
    profile_index: FastMap<[u32; HEADING_BINS], u32>,
}

/// One table of the distribution (hour of week or month hour), from the merged partial:
/// the distinct vehicles per (cell, bin), divided by the days observed in the bin, and the
/// heading histogram of each (cell, bin).
///
/// Identical histograms are stored once: sparse cells repeat the same few counts, a single
/// record giving one of 36 unit histograms.
fn bin_table(
    merged: &Partial,
    bin_of: impl Fn(&HourInfo) -> u16,
    headings: &HeadingTable,
    days: &[u32],
    grid: &Grid,
) -> BinTable {
    let mut presence: FastMap<(u32, u16), u32> = FastMap::default();
    for (cell, hour, _) in &merged.presence {
        *presence
            .entry((*cell, bin_of(&merged.hours[hour])))
            .or_default() += 1;
    }
    // Interned in slot order, which reads the count arrays sequentially.
    let mut unique: Vec<[u32; HEADING_BINS]> = Vec::new();
    let mut unique_index: FastMap<[u32; HEADING_BINS], u32> = FastMap::default();
    let mut intern = |h: &[u32; HEADING_BINS]| -> u32 {
        *unique_index.entry(*h).or_insert_with(|| {
            unique.push(*h);
            (unique.len() - 1) as u32
        })
    };
    let slot_profile: Vec<u32> = headings.counts.iter().map(&mut intern).collect();
    let mut bins: Vec<TimeBin> = days
        .iter()
        .map(|&d| TimeBin {
            days_observed: d,
            cells: Vec::new(),
        })
        .collect();
    // Key order (cell = row-major (cy, cx)), not hash order: the file must not depend on
    // how rows were split between threads.
    let mut entries: Vec<((u32, u16), u32)> = presence.into_iter().collect();
    entries.sort_unstable_by_key(|&(key, _)| key);
    for ((cell, bin), count) in entries {
        let b = usize::from(bin);
        // Presence without a heading: every record of the cell was at standstill.
        let heading_profile = headings
            .slot_of((cell, bin))
            .map_or_else(|| intern(&[0; HEADING_BINS]), |slot| slot_profile[slot]);
        bins[b].cells.push(CellStats {
            cx: (cell % grid.nx) as u16,
            cy: (cell / grid.nx) as u16,
            mean_vehicles: f64::from(count) / f64::from(days[b].max(1)),
            heading_profile,
        });
    }
    BinTable {
        bins,
        profiles: unique,
        profile_index: unique_index,
    }
}

fn build_distribution(
    merged: Partial,
    grid: &Grid,
    config: &IngestConfig,
    paths: &[PathBuf],
    bytes: u64,
) -> Result<IngestOutcome, TrafficError> {
    let days: FastSet<i32> = merged.hours.values().map(|h| h.local_day).collect();
    let mut how_days = [0u32; HOURS_PER_WEEK];
    let mut mh_days = [0u32; MONTH_HOUR_BINS];
    for &day in &days {
        let date = chrono::NaiveDate::from_num_days_from_ce_opt(day + 719_163)
            .ok_or_else(|| TrafficError::Malformed("date out of range".into()))?;
        let weekday = date.weekday().num_days_from_monday() as usize;
        let month = date.month0() as usize;
        for hour in 0..24 {
            how_days[weekday * 24 + hour] += 1;
            mh_days[month * 24 + hour] += 1;
        }
    }
    // The two tables are independent: one thread each.
    let (how, mh) = std::thread::scope(|scope| {
        let mh = scope.spawn(|| {
            bin_table(
                &merged,
                |h| h.month_hour,
                &merged.mh_headings,
                &mh_days,
                grid,
            )
        });
        let how = bin_table(
            &merged,
            |h| h.hour_of_week,
            &merged.how_headings,
            &how_days,
            grid,
        );
        (
            how,
            mh.join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
        )
    });
    let BinTable {
        bins: mut hour_of_week,
        profiles: how_unique,
        profile_index: how_index,
    } = how;
    let BinTable {
        bins: mut month_hour,
        profiles: mh_unique,
        ..
    } = mh;
    // Number the distinct histograms of both tables in order of first use (hour-of-week
    // bins, then month-hour bins, each in cell order), which does not depend on how rows
    // were split between threads.
    let mut profiles_u32: Vec<[u32; HEADING_BINS]> = Vec::new();
    let mut how_canonical = vec![u32::MAX; how_unique.len()];
    let mut new_id = |h: &[u32; HEADING_BINS]| {
        profiles_u32.push(*h);
        (profiles_u32.len() - 1) as u32
    };
    for cell in hour_of_week.iter_mut().flat_map(|bin| bin.cells.iter_mut()) {
        let local = cell.heading_profile as usize;
        if how_canonical[local] == u32::MAX {
            how_canonical[local] = new_id(&how_unique[local]);
        }
        cell.heading_profile = how_canonical[local];
    }
    let mut mh_canonical = vec![u32::MAX; mh_unique.len()];
    for cell in month_hour.iter_mut().flat_map(|bin| bin.cells.iter_mut()) {
        let local = cell.heading_profile as usize;
        if mh_canonical[local] == u32::MAX {
            let h = &mh_unique[local];
            mh_canonical[local] = match how_index.get(h).map(|&l| how_canonical[l as usize]) {
                Some(id) if id != u32::MAX => id,
                _ => new_id(h),
            };
        }
        cell.heading_profile = mh_canonical[local];
    }
    let profiles: Vec<Vec<f64>> = profiles_u32
        .iter()
        .map(|h| h.iter().map(|&c| f64::from(c)).collect())
        .collect();
    let sources: Vec<String> = paths
        .iter()
        .map(|p| {
            // File names, but the whole path of a device such as /dev/stdin or /dev/fd/63.
            match p.file_name() {
                Some(name) if !p.starts_with("/dev") => name.to_string_lossy().into(),
                _ => p.display().to_string(),
            }
        })
        .collect();
    let metadata = Metadata {
        name: config.name.clone(),
        source: format!("BsmP1 CSV: {}", sources.join(", ")),
        time_zone: config.time_zone.name().to_string(),
        coverage: config.coverage,
        cell_size_m: config.cell_size_m,
        build: serde_json::json!({
            "tool": concat!("cmm-accuracy ", env!("CARGO_PKG_VERSION"), " ingest --format bsmp1"),
            "standstill_speed_m_s": STANDSTILL_SPEED_M_S,
            "counts": merged.counts,
            "distinct_vehicles": merged.devices.len(),
            "days_observed": days.len(),
        }),
    };
    let distribution = TrafficDistribution::new(metadata, profiles, hour_of_week, month_hour)?;
    Ok(IngestOutcome {
        distribution,
        counts: merged.counts,
        distinct_vehicles: merged.devices.len(),
        days_observed: days.len(),
        bytes,
        phases: PhaseTimes::default(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_real_row_and_rejects_truncated_ones() {
        let line = b"6822,2818576,6822,293255069548232,5373,13,3500,42.25531,-83.726051,222.2,14.72,151.425,0.2,-9.0000004E-2,-0.14,-0.28999999,3.0,-1377.2,44";
        let row = parse_row(line).unwrap();
        assert_eq!(row.rx_device, 6822);
        assert_eq!(row.gentime_us, 293_255_069_548_232);
        assert_eq!(row.heading, 151.425);
        assert_eq!(parse_row(&line[..60]), Err(Parsed::Truncated));
        assert_eq!(
            parse_row(&line[..line.len() - 2]).map(|_| ()),
            Err(Parsed::Truncated)
        );
        assert_eq!(parse_row(b"RxDevice,FileId"), Err(Parsed::Header));
        assert_eq!(parse_row(b"\r"), Err(Parsed::Blank));
    }

    proptest::proptest! {
        /// Duplicate detection of a trip is exact set membership, ordered input or not.
        #[test]
        fn trip_times_is_a_set(times in proptest::collection::vec(0u64..40, 0..60), sorted_prefix in 0usize..60) {
            let mut times = times;
            let prefix = sorted_prefix.min(times.len());
            times[..prefix].sort_unstable();
            let mut ours = TripTimes::default();
            let mut reference = std::collections::HashSet::new();
            for &t in &times {
                proptest::prop_assert_eq!(ours.insert(t), reference.insert(t));
            }
            ours.clear();
            proptest::prop_assert!(ours.insert(times.first().copied().unwrap_or(0)));
        }

        /// Queued heading increments give the same counts as direct ones, with a dense or a
        /// hashed index, and merging two tables adds their counts.
        #[test]
        fn heading_table_counts_every_increment(adds in proptest::collection::vec((0u32..5, 0u16..4, 0usize..HEADING_BINS), 0..300), split in 0usize..300) {
            let mut reference: HashMap<(u32, u16), [u32; HEADING_BINS]> = HashMap::new();
            for &(cell, bin, heading) in &adds {
                reference.entry((cell, bin)).or_insert([0; HEADING_BINS])[heading] += 1;
            }
            let split = split.min(adds.len());
            for dense in [true, false] {
                let table = || if dense { HeadingTable::new(5, 4) } else { HeadingTable::default() };
                let (mut first, mut second) = (table(), table());
                for (i, &(cell, bin, heading)) in adds.iter().enumerate() {
                    if i < split { first.add((cell, bin), heading) } else { second.add((cell, bin), heading) }
                }
                first.merge(second);
                first.flush();
                proptest::prop_assert_eq!(matches!(first.index, SlotIndex::Dense { .. }), dense);
                for (key, counts) in &reference {
                    proptest::prop_assert_eq!(first.get(*key), Some(counts));
                }
                proptest::prop_assert_eq!(first.keys.len(), reference.len());
                proptest::prop_assert_eq!(first.get((4, 3)).is_some(), reference.contains_key(&(4, 3)));
            }
        }
    }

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
        assert!(std::fs::metadata(&path).unwrap().len() > 4 * WINDOW_BYTES);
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
