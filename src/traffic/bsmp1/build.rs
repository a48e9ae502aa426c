//! The distribution from the merged per-thread aggregate: vehicles per (cell, bin) divided
//! by the days observed in the bin, heading histograms stored once each, and the observed
//! hours.

use std::path::PathBuf;

use rustc_hash::{FxHashMap, FxHashSet};

use super::aggregate::{HeadingTable, Partial};
use super::{IngestConfig, IngestOutcome, PhaseTimes, STANDSTILL_SPEED_M_S};
use crate::traffic::distribution::{
    CellStats, DaysObserved, Grid, HourRanges, LocalHour, Metadata, TimeBin, TrafficDistribution,
    HEADING_BINS,
};
use crate::traffic::DistributionError;

/// A table built by [`bin_table`]: its bins, whose `heading_profile`s index `profiles`, the
/// distinct heading histograms, and the index of those.
pub(super) struct BinTable {
    bins: Vec<TimeBin>,
    profiles: Vec<[u32; HEADING_BINS]>,
    profile_index: FxHashMap<[u32; HEADING_BINS], u32>,
}

/// One table of the distribution (hour of week or month hour), from the merged partial:
/// the distinct vehicles per (cell, bin), divided by the days observed in the bin, and the
/// heading histogram of each (cell, bin).
///
/// Identical histograms are stored once: sparse cells repeat the same few counts, a single
/// record giving one of 36 unit histograms.
fn bin_table(
    merged: &Partial,
    bin_of: impl Fn(&LocalHour) -> u16,
    headings: &HeadingTable,
    days: &[u32],
    grid: &Grid,
) -> BinTable {
    let mut presence: FxHashMap<(u32, u16), u32> = FxHashMap::default();
    for (cell, hour, _) in &merged.presence {
        *presence
            .entry((*cell, bin_of(&merged.hours[hour])))
            .or_default() += 1;
    }
    // Interned in slot order, which reads the count arrays sequentially.
    let mut unique: Vec<[u32; HEADING_BINS]> = Vec::new();
    let mut unique_index: FxHashMap<[u32; HEADING_BINS], u32> = FxHashMap::default();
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

pub(super) fn build_distribution(
    merged: Partial,
    grid: &Grid,
    config: &IngestConfig,
    paths: &[PathBuf],
    bytes: u64,
) -> Result<IngestOutcome, DistributionError> {
    let local_days: FxHashSet<i32> = merged.hours.values().map(|h| h.local_day).collect();
    let days = DaysObserved::of_local_days(local_days)
        .ok_or_else(|| DistributionError::Malformed("date out of range".into()))?;
    let (how_days, mh_days) = (&days.hour_of_week, &days.month_hour);
    // The two tables are independent: one thread each.
    let (how, mh) = std::thread::scope(|scope| {
        let mh = scope.spawn(|| {
            bin_table(
                &merged,
                |h| h.month_hour,
                &merged.mh_headings,
                mh_days,
                grid,
            )
        });
        let how = bin_table(
            &merged,
            |h| h.hour_of_week,
            &merged.how_headings,
            how_days,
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
            "input_format": "bsmp1",
            "standstill_speed_m_s": STANDSTILL_SPEED_M_S,
            "counts": merged.counts,
            "distinct_vehicles": merged.devices.len(),
        }),
    };
    let observed = HourRanges::from_hours(merged.hours.keys().map(|&h| i64::from(h)));
    let distribution = TrafficDistribution::new(metadata, profiles, hour_of_week, month_hour)?
        .with_observation(observed, Vec::new())?;
    Ok(IngestOutcome {
        distribution,
        counts: merged.counts,
        distinct_vehicles: merged.devices.len(),
        days_observed: days.days as usize,
        bytes,
        phases: PhaseTimes::default(),
    })
}
