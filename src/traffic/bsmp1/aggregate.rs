//! Per-thread aggregation of validated rows: the presence set, the heading tables, the
//! observed hours and the trip's generation times for duplicate detection.

use rustc_hash::{FxHashMap, FxHashSet};

use super::row::{parse_row, NotARow, RowError};
use super::source::Line;
use super::{IngestCounts, GENTIME_EPOCH_UNIX_S, STANDSTILL_SPEED_M_S};
use crate::traffic::distribution::{
    local_hour, BoundingBox, Grid, LocalHour, HEADING_BINS, HOURS_PER_WEEK, MONTH_HOUR_BINS,
};

/// Heading counts per (cell, time bin) key, in 10° bins. Rows of one trace hit the same key
/// for many rows in a row, so the last key's slot is remembered and the lookup skipped.
/// The increments themselves are queued and applied [`PENDING`] at a time: on sparse data
/// (trip starts) each one is a cache miss, and a tight loop of independent increments lets
/// the CPU overlap those misses (addition commutes, so the counts are the same).
#[derive(Default)]
pub(super) struct HeadingTable {
    index: SlotIndex,
    /// The key of each slot.
    pub(super) keys: Vec<(u32, u16)>,
    pub(super) counts: Vec<[u32; HEADING_BINS]>,
    last: Option<((u32, u16), u32)>,
    pending: Vec<((u32, u16), u8)>,
}

/// Where a key's slot is found. A grid of up to [`DENSE_INDEX_LIMIT`] (cell, bin) keys gets
/// a direct array (one memory access per lookup, 4 bytes per key: 2.3 MB for Ann Arbor's
/// hour-of-week table); larger grids fall back to a hash map.
pub(super) enum SlotIndex {
    /// The slot at `cell × bins + bin`; [`NO_SLOT`] for none yet.
    Dense {
        slots: Vec<u32>,
        bins: u32,
    },
    Sparse(FxHashMap<(u32, u16), u32>),
}

impl Default for SlotIndex {
    fn default() -> Self {
        Self::Sparse(FxHashMap::default())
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
    pub(super) fn new(cells: u32, bins: u32) -> Self {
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
    pub(super) fn flush(&mut self) {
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
    pub(super) fn slot_of(&self, key: (u32, u16)) -> Option<usize> {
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
    set: FxHashSet<u64>,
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
pub(super) struct Partial {
    pub(super) counts: IngestCounts,
    /// Distinct (cell, UTC hour, RxDevice) triples.
    pub(super) presence: FxHashSet<(u32, u32, u32)>,
    pub(super) how_headings: HeadingTable,
    pub(super) mh_headings: HeadingTable,
    /// The UTC hours (since 1970) of accepted rows, and their local bins.
    pub(super) hours: FxHashMap<u32, LocalHour>,
    pub(super) devices: FxHashSet<u32>,
    current_trip: Option<(u32, u64)>,
    trip_times: TripTimes,
    /// The last presence key inserted (10 Hz traces repeat it for many rows).
    last_presence: Option<(u32, u32, u32)>,
    /// Presence keys not yet inserted (see [`Partial::flush_presence`]).
    pending_presence: Vec<(u32, u32, u32)>,
    /// The last UTC hour looked up and its bins.
    last_hour: Option<(u32, LocalHour)>,
}

pub(super) struct Context<'a> {
    pub(super) grid: &'a Grid,
    pub(super) coverage: &'a BoundingBox,
    pub(super) tz: &'a chrono_tz::Tz,
    pub(super) memory_map: bool,
}

impl Partial {
    pub(super) fn new(ctx: &Context<'_>) -> Self {
        let cells = ctx.grid.nx * ctx.grid.ny;
        Self {
            how_headings: HeadingTable::new(cells, HOURS_PER_WEEK as u32),
            mh_headings: HeadingTable::new(cells, MONTH_HOUR_BINS as u32),
            ..Self::default()
        }
    }

    /// Counts and, if it is valid, aggregates one line (`#[inline]`: the per-line call
    /// crosses modules, and so possibly codegen units).
    #[inline]
    pub(super) fn line(&mut self, line: Line<'_>, ctx: &Context<'_>) {
        self.counts.lines += 1;
        let parsed = match line {
            Line::Text(text) => parse_row(text),
            Line::TooLong => Err(RowError::TooLong),
        };
        let row = match parsed {
            Ok(Ok(row)) => row,
            Ok(Err(NotARow::Header)) => return self.counts.header_lines += 1,
            Ok(Err(NotARow::Blank)) => return self.counts.blank_lines += 1,
            Err(e) if e.is_truncation() => return self.counts.truncated += 1,
            Err(_) => return self.counts.malformed += 1,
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
                    None => match local_hour(utc_hour, ctx.tz) {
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
    pub(super) fn flush(&mut self) {
        self.flush_presence();
        self.how_headings.flush();
        self.mh_headings.flush();
    }

    /// Adds `other` into `self`: the presence set on a second thread, the heading tables
    /// on this one (the parts are independent; on the trip-starts file the merge is ~5% of
    /// the ingest).
    pub(super) fn merge(&mut self, other: Partial) {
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

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        // Fixed seed, no regression file: the same cases on every run.
        #![proptest_config(proptest::test_runner::Config { rng_seed: proptest::test_runner::RngSeed::Fixed(11), failure_persistence: None, ..proptest::test_runner::Config::default() })]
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
            let mut reference: std::collections::HashMap<(u32, u16), [u32; HEADING_BINS]> = std::collections::HashMap::new();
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
}
