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
//! thread owns every line that starts inside its range. Threads read 256 KiB blocks, keep
//! private aggregates and are merged at the end. Memory: the presence set (≈ 16 bytes per
//! distinct cell-hour-vehicle, e.g. ≈ 3 MB for the trip-starts month), heading tables
//! bounded by cells × 456 bins, one trip's generation times per thread, one block per thread.
//! A multi-year, 300 GB ingest should be run per month (one output per month): the presence
//! set is the only part that grows with the span.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::hash::{BuildHasherDefault, Hasher};
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use chrono::{DateTime, Datelike, TimeZone, Utc};
use serde::Serialize;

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

/// FxHash-style multiplicative hasher for the small integer keys of the ingest tables
/// (SipHash's DoS resistance is not needed for our own keys, and it costs ~4× more).
#[derive(Default, Clone, Copy)]
struct FastHasher(u64);

impl Hasher for FastHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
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

/// Parses an unsigned decimal integer (ASCII digits only).
fn parse_u64(field: &[u8]) -> Option<u64> {
    if field.is_empty() || field.len() > 19 {
        return None;
    }
    let mut value: u64 = 0;
    for &b in field {
        let d = b.wrapping_sub(b'0');
        if d > 9 {
            return None;
        }
        value = value * 10 + u64::from(d);
    }
    Some(value)
}

/// Parses a decimal number such as `-83.726051`, `9.9999998E-3` or `42`. Fast path: up to 18
/// significant digits and a small exponent, computed as `mantissa × 10^exponent` (error
/// ≤ 1 ulp, far below the data's precision); anything else goes to `str::parse`.
fn parse_f64(field: &[u8]) -> Option<f64> {
    const POW10: [f64; 23] = [
        1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
        1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
    ];
    let (negative, digits) = match field.first() {
        Some(b'-') => (true, &field[1..]),
        Some(b'+') => (false, &field[1..]),
        _ => (false, field),
    };
    let mut mantissa: u64 = 0;
    let mut count = 0usize;
    let mut scale: i32 = 0;
    let mut seen_dot = false;
    let mut i = 0;
    while i < digits.len() {
        let b = digits[i];
        match b {
            b'0'..=b'9' => {
                if count >= 18 {
                    return slow_f64(field);
                }
                mantissa = mantissa * 10 + u64::from(b - b'0');
                count += 1;
                if seen_dot {
                    scale -= 1;
                }
            }
            b'.' if !seen_dot => seen_dot = true,
            b'e' | b'E' => break,
            _ => return slow_f64(field),
        }
        i += 1;
    }
    if count == 0 {
        return slow_f64(field);
    }
    if i < digits.len() {
        let exp = &digits[i + 1..];
        let (exp_negative, exp_digits) = match exp.first() {
            Some(b'-') => (true, &exp[1..]),
            Some(b'+') => (false, &exp[1..]),
            _ => (false, exp),
        };
        let e = parse_u64(exp_digits)?;
        if e > 22 {
            return slow_f64(field);
        }
        scale += if exp_negative { -(e as i32) } else { e as i32 };
    }
    let magnitude = scale.unsigned_abs() as usize;
    if magnitude > 22 {
        return slow_f64(field);
    }
    let value = if scale >= 0 {
        mantissa as f64 * POW10[magnitude]
    } else {
        mantissa as f64 / POW10[magnitude]
    };
    Some(if negative { -value } else { value })
}

fn slow_f64(field: &[u8]) -> Option<f64> {
    std::str::from_utf8(field).ok()?.trim().parse().ok()
}
/// Read size: small enough that the block stays in L2 cache between the kernel's copy and
/// the parse (4 MiB blocks made the copy itself ~15% of the profile).
const BLOCK_BYTES: usize = 256 << 10;

/// Ingest parameters.
#[derive(Debug, Clone)]
pub struct IngestConfig {
    pub name: String,
    pub coverage: BoundingBox,
    pub time_zone: chrono_tz::Tz,
    pub cell_size_m: f64,
    /// Worker threads; `0` means all available cores.
    pub threads: usize,
}

impl Default for IngestConfig {
    fn default() -> Self {
        Self {
            name: "bsmp1".into(),
            coverage: ANN_ARBOR,
            time_zone: chrono_tz::America::Detroit,
            cell_size_m: DEFAULT_CELL_SIZE_M,
            threads: 0,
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

/// Byte positions of the first `out.len()` commas of `line`; returns how many commas the
/// line has, capped at `out.len() + 1` (so "too many" is visible). SWAR over 8-byte words:
/// a byte of `word ^ ",,,,,,,,"` is zero exactly where `line` has a comma (exact zero-byte
/// test, no false positives), which is ~5× faster than a byte loop on BsmP1's short fields.
fn comma_positions(line: &[u8], out: &mut [usize; FIELDS - 1]) -> usize {
    const COMMAS: u64 = 0x2c2c_2c2c_2c2c_2c2c;
    const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
    let mut count = 0usize;
    let mut push = |pos: usize, count: &mut usize| -> bool {
        if *count == FIELDS - 1 {
            *count += 1;
            return false;
        }
        out[*count] = pos;
        *count += 1;
        true
    };
    let mut chunks = line.chunks_exact(8);
    let mut base = 0usize;
    for chunk in &mut chunks {
        let word = u64::from_le_bytes(chunk.try_into().unwrap_or([0; 8])) ^ COMMAS;
        let mut zeros = !(((word & LOW7) + LOW7) | word | LOW7);
        while zeros != 0 {
            let byte = (zeros.trailing_zeros() / 8) as usize;
            if !push(base + byte, &mut count) {
                return count;
            }
            zeros &= zeros - 1;
        }
        base += 8;
    }
    for (i, &b) in chunks.remainder().iter().enumerate() {
        if b == b',' && !push(base + i, &mut count) {
            return count;
        }
    }
    count
}

fn parse_row(line: &[u8]) -> Result<Row, Parsed> {
    let line = match line.last() {
        Some(b'\r') => &line[..line.len() - 1],
        _ => line,
    };
    if line.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(Parsed::Blank);
    }
    // Only the 7 columns used are sliced out; the others are only counted.
    let mut commas = [0usize; FIELDS - 1];
    let count = comma_positions(line, &mut commas);
    if count >= FIELDS {
        return Err(Parsed::Truncated);
    }
    if count != FIELDS - 1 || commas[FIELDS - 2] + 1 == line.len() {
        if line.first().is_some_and(|b| b.is_ascii_alphabetic()) {
            return Err(Parsed::Header);
        }
        return Err(Parsed::Truncated);
    }
    let field = |i: usize| -> &[u8] {
        let start = if i == 0 { 0 } else { commas[i - 1] + 1 };
        let end = if i == FIELDS - 1 {
            line.len()
        } else {
            commas[i]
        };
        &line[start..end]
    };
    if line.first().is_some_and(|b| b.is_ascii_alphabetic()) {
        return Err(Parsed::Header);
    }
    let int = |f: &[u8]| parse_u64(f).ok_or(Parsed::Truncated);
    let real = |f: &[u8]| parse_f64(f).ok_or(Parsed::Truncated);
    Ok(Row {
        rx_device: u32::try_from(int(field(0))?).map_err(|_| Parsed::Truncated)?,
        file_id: int(field(1))?,
        gentime_us: int(field(3))?,
        lat: real(field(7))?,
        lon: real(field(8))?,
        speed: real(field(10))?,
        heading: real(field(11))?,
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
/// for many rows in a row, so the last key's slot is remembered and the hash lookup skipped.
/// The increments themselves are queued and applied [`PENDING`] at a time: on sparse data
/// (trip starts) each one is a cache miss, and a tight loop of independent increments lets
/// the CPU overlap those misses (addition commutes, so the counts are the same).
#[derive(Default)]
struct HeadingTable {
    slots: FastMap<(u32, u16), u32>,
    counts: Vec<[u32; HEADING_BINS]>,
    last: Option<((u32, u16), u32)>,
    pending: Vec<((u32, u16), u8)>,
}

/// Queue length of [`HeadingTable`] increments.
const PENDING: usize = 64;

impl HeadingTable {
    fn slot(&mut self, key: (u32, u16)) -> usize {
        match self.last {
            Some((k, slot)) if k == key => slot as usize,
            _ => {
                let next = self.counts.len() as u32;
                let slot = *self.slots.entry(key).or_insert(next);
                if slot == next {
                    self.counts.push([0; HEADING_BINS]);
                }
                self.last = Some((key, slot));
                slot as usize
            }
        }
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

    /// Counts of `key`; call [`Self::flush`] first.
    fn get(&self, key: (u32, u16)) -> Option<&[u32; HEADING_BINS]> {
        debug_assert!(self.pending.is_empty());
        self.slots
            .get(&key)
            .map(|&slot| &self.counts[slot as usize])
    }

    fn merge(&mut self, mut other: HeadingTable) {
        self.flush();
        other.flush();
        for (key, slot) in other.slots {
            let target = self.slot(key);
            let h = other.counts[slot as usize];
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
}

impl Partial {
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

    /// Inserts the queued presence keys, in arrival order (the set's iteration order, and
    /// so the output, depends on it); queued for the same reason as heading increments.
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

    fn merge(&mut self, other: Partial) {
        self.counts.add(&other.counts);
        self.presence.extend(other.presence);
        self.how_headings.merge(other.how_headings);
        self.mh_headings.merge(other.mh_headings);
        self.hours.extend(other.hours);
        self.devices.extend(other.devices);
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
    let mut file = File::open(path).map_err(io)?;
    let mut partial = Partial::default();
    // Begin one byte early so that a line starting exactly at `start` is seen as owned.
    let mut pos = start.saturating_sub(1);
    file.seek(SeekFrom::Start(pos)).map_err(io)?;
    let mut skip_first = start > 0;
    let mut carry: Vec<u8> = Vec::new();
    let mut block = vec![0u8; BLOCK_BYTES];
    loop {
        let read = file.read(&mut block).map_err(io)?;
        if read == 0 {
            break;
        }
        progress.fetch_add(read as u64, Ordering::Relaxed);
        let mut data = &block[..read];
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
        while let Some(i) = memchr::memchr(b'\n', data) {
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
                partial.line(&data[..i], ctx);
            } else {
                carry.extend_from_slice(&data[..i]);
                let line = std::mem::take(&mut carry);
                partial.line(&line, ctx);
            }
            data = &data[i + 1..];
            line_start += i as u64 + 1;
        }
        if done {
            carry.clear();
            break;
        }
        carry.extend_from_slice(data);
        if carry.len() > 1 << 20 {
            // A "line" over 1 MiB is garbage: count it once and resynchronise.
            partial.counts.lines += 1;
            partial.counts.truncated += 1;
            carry.clear();
            skip_first = true;
        }
        if pos > end + (1 << 20) && carry.is_empty() {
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

/// Ingests BsmP1 files. `progress` is called about once a second with (bytes done, total).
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
        sizes.push(meta.len());
    }
    let total: u64 = sizes.iter().sum();
    let done = AtomicU64::new(0);
    let mut merged = Partial::default();
    for (path, &size) in paths.iter().zip(&sizes) {
        let ranges: Vec<(u64, u64)> = (0..threads as u64)
            .map(|t| (size * t / threads as u64, size * (t + 1) / threads as u64))
            .filter(|(a, b)| b > a)
            .collect();
        let partials = std::thread::scope(|scope| {
            let handles: Vec<_> = ranges
                .iter()
                .map(|&(a, b)| {
                    let ctx = &ctx;
                    let done = &done;
                    scope.spawn(move || scan_range(path, a, b, ctx, done))
                })
                .collect();
            // Report progress while the workers run.
            while !handles.iter().all(|h| h.is_finished()) {
                progress(done.load(Ordering::Relaxed).min(total), total);
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|_| Ok(Partial::default())))
                .collect::<Vec<_>>()
        });
        for partial in partials {
            merged.merge(partial?);
        }
    }
    progress(total, total);
    merged.flush();
    build_distribution(merged, &grid, config, paths, total)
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
    let mut how_presence: FastMap<(u32, u16), u32> = FastMap::default();
    let mut mh_presence: FastMap<(u32, u16), u32> = FastMap::default();
    for (cell, hour, _) in &merged.presence {
        let info = merged.hours[hour];
        *how_presence.entry((*cell, info.hour_of_week)).or_default() += 1;
        *mh_presence.entry((*cell, info.month_hour)).or_default() += 1;
    }
    let mut profiles: Vec<Vec<f64>> = Vec::new();
    let mut table = |presence: &FastMap<(u32, u16), u32>, headings: &HeadingTable, days: &[u32]| {
        let mut bins: Vec<TimeBin> = days
            .iter()
            .map(|&d| TimeBin {
                days_observed: d,
                cells: Vec::new(),
            })
            .collect();
        // Key order, not hash order: the file must not depend on how rows were split
        // between threads.
        let mut entries: Vec<(&(u32, u16), &u32)> = presence.iter().collect();
        entries.sort_unstable_by_key(|(key, _)| **key);
        for (&(cell, bin), &count) in entries {
            let b = usize::from(bin);
            let h = headings
                .get((cell, bin))
                .copied()
                .unwrap_or([0; HEADING_BINS]);
            profiles.push(h.iter().map(|&c| f64::from(c)).collect());
            bins[b].cells.push(CellStats {
                cx: (cell % grid.nx) as u16,
                cy: (cell / grid.nx) as u16,
                mean_vehicles: f64::from(count) / f64::from(days[b].max(1)),
                heading_profile: (profiles.len() - 1) as u32,
            });
        }
        for bin in &mut bins {
            bin.cells.sort_by_key(|c| (c.cy, c.cx));
        }
        bins
    };
    let hour_of_week = table(&how_presence, &merged.how_headings, &how_days);
    let month_hour = table(&mh_presence, &merged.mh_headings, &mh_days);
    let sources: Vec<String> = paths
        .iter()
        .map(|p| {
            p.file_name()
                .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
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

    #[test]
    fn fast_number_parsing_matches_std() {
        for text in [
            "-83.726051",
            "42.25531",
            "9.9999998E-3",
            "-9.0000004E-2",
            "0.0",
            "3276.7",
            "44",
            "151.425",
            "-180.0",
            "-89.999992",
            "1e5",
            "-1377.2",
            "0.56999999",
            "+7.5",
            "1.5e+2",
        ] {
            let ours = parse_f64(text.as_bytes()).unwrap();
            let std: f64 = text.parse().unwrap();
            assert!(
                (ours - std).abs() <= 2.0 * f64::EPSILON * std.abs(),
                "{text}: {ours} vs {std}"
            );
        }
        for bad in ["", "-", "1.2.3", "abc", "1e", "NaN"] {
            let std: Option<f64> = bad.parse().ok();
            assert_eq!(
                parse_f64(bad.as_bytes()).map(|v| v.is_nan()),
                std.map(|v| v.is_nan()),
                "{bad}"
            );
        }
        assert_eq!(parse_u64(b"293255069548232"), Some(293_255_069_548_232));
        assert_eq!(parse_u64(b"12a"), None);
        assert_eq!(parse_u64(b""), None);
    }

    proptest::proptest! {
        /// The fast parser agrees with `str::parse` to 2 ulp on BsmP1-like decimals.
        #[test]
        fn fast_parser_agrees_with_std(mantissa in -99_999_999_999i64..99_999_999_999, decimals in 0u32..9, exp in -8i32..8) {
            let value = mantissa as f64 / 10f64.powi(decimals as i32);
            for text in [format!("{value}"), format!("{value:.6}"), format!("{value:E}"), format!("{}E{exp}", mantissa)] {
                let std: f64 = text.parse().unwrap();
                let ours = parse_f64(text.as_bytes()).unwrap();
                proptest::prop_assert!((ours - std).abs() <= 2.0 * f64::EPSILON * std.abs(), "{} {} {}", text, ours, std);
            }
        }
    }

    proptest::proptest! {
        /// The SWAR comma scan finds the same commas as a byte loop (capped at 19).
        #[test]
        fn comma_scan_agrees_with_a_byte_loop(line in "[0-9a-z,.\\-]{0,200}") {
            let bytes = line.as_bytes();
            let naive: Vec<usize> = (0..bytes.len()).filter(|&i| bytes[i] == b',').collect();
            let mut commas = [0usize; FIELDS - 1];
            let count = comma_positions(bytes, &mut commas);
            proptest::prop_assert_eq!(count, naive.len().min(FIELDS));
            let kept = count.min(FIELDS - 1);
            proptest::prop_assert_eq!(&commas[..kept], &naive[..kept]);
        }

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

        /// Queued heading increments give the same counts as direct ones.
        #[test]
        fn heading_table_counts_every_increment(adds in proptest::collection::vec((0u32..5, 0u16..4, 0usize..HEADING_BINS), 0..300)) {
            let mut table = HeadingTable::default();
            let mut reference: HashMap<(u32, u16), [u32; HEADING_BINS]> = HashMap::new();
            for &(cell, bin, heading) in &adds {
                table.add((cell, bin), heading);
                reference.entry((cell, bin)).or_insert([0; HEADING_BINS])[heading] += 1;
            }
            table.flush();
            for (key, counts) in &reference {
                proptest::prop_assert_eq!(table.get(*key), Some(counts));
            }
            proptest::prop_assert_eq!(table.slots.len(), reference.len());
        }
    }

    #[test]
    fn gentime_epoch_is_2004() {
        let t = Utc.timestamp_opt(GENTIME_EPOCH_UNIX_S, 0).unwrap();
        assert_eq!(t.to_rfc3339(), "2004-01-01T00:00:00+00:00");
    }
}
