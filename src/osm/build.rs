//! From cell roads to a traffic distribution: OSM headings, and presence from a model or from
//! a BSM-built distribution.
//!
//! **Headings.** One heading profile per cell with roads: its vehicle-metres per day by 10°
//! bin ([`super::raster`]), the same in every time bin.
//!
//! **Presence model** ([`build_model`]). A cell whose roads carry `W` vehicle-metres per day
//! (the histogram's total) carries `W · s(h)` vehicle-metres in hour of week `h`, where
//! `s(h) = 7 · shape(h) / Σ_h' shape(h')` and `shape` is
//! [`crate::traffic::synthetic::hour_of_week_shape`], the profile fitted to the real April 2013
//! trip starts (Pearson 0.88 over the 168 hours). A vehicle that crosses a square cell of side
//! `c` drives on average the mean chord of the square inside it, `π c / 4` (Cauchy's formula
//! for isotropic lines), so the distinct vehicles present in the hour are
//! `W · s(h) / (π c / 4)`. The file stores equipped vehicles, that count times `penetration`
//! (default the paper's 3 %), so that `/accuracy`'s `N = equipped / penetration` returns all
//! vehicles. `month_hour` bins use the weekday mean of `s` at that hour with no seasonal factor
//! (the synthetic default's month factors describe Ann Arbor's university terms, not any city).
//! `days_observed` is 52 per weekday and the month's days, as for the synthetic default: the
//! model stands for one average year. Each value is the product `volume(cell) × share(bin)`
//! with `volume = penetration · W / (π c / 4)` ([`model_presence`]), so the file can store the
//! two factors (format version 3,
//! [`crate::traffic::distribution::file::product`]) instead of every (cell, bin) pair.
//!
//! **Presence from a distribution** ([`build_with_presence`]). Every cell of every bin keeps
//! its `mean_vehicles` and every bin its `days_observed`; its heading profile becomes the OSM
//! profile of that cell, or an all-zero profile where OSM has no road (such a cell still counts
//! towards N but adds no heading; `/accuracy` then draws headings from the other cells in
//! range). The grid, coverage and time zone are the presence distribution's.

use super::raster::CellRoads;
use super::OsmError;
use crate::traffic::distribution::file::product::ProductPresence;
use crate::traffic::distribution::{
    CellStats, Metadata, TimeBin, TrafficDistribution, HEADING_BINS, HOURS_PER_WEEK,
    MONTH_HOUR_BINS,
};
use crate::traffic::synthetic::hour_of_week_shape;

/// Most (cell, time bin) entries one distribution may hold: memory holds each one (24 bytes),
/// and a version-2 file about 45 bytes of JSON, so this bounds those to about 220 and 400 MB.
pub const MAX_ENTRIES: u64 = 9_000_000;

/// Days in each month of a common year.
const DAYS_IN_MONTH: [u32; 12] = [31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31];

/// `s(h) = 7 · shape(h) / Σ shape`: the share of a day's traffic in hour of week `h`, scaled so
/// that the week sums to 7 days.
pub fn hourly_share() -> [f64; HOURS_PER_WEEK] {
    let mut s = [0.0; HOURS_PER_WEEK];
    s.iter_mut()
        .enumerate()
        .for_each(|(h, v)| *v = hour_of_week_shape(h));
    let total: f64 = s.iter().sum();
    s.iter_mut().for_each(|v| *v *= 7.0 / total);
    s
}

/// Mean chord of a square of side `c`: `π c / 4`, metres.
pub fn mean_chord_m(cell_size_m: f64) -> f64 {
    std::f64::consts::PI * cell_size_m / 4.0
}

fn check_size(cells: usize) -> Result<(), OsmError> {
    let entries = cells as u64 * (HOURS_PER_WEEK + MONTH_HOUR_BINS) as u64;
    if entries > MAX_ENTRIES {
        return Err(OsmError::OutputTooLarge {
            entries,
            limit: MAX_ENTRIES,
        });
    }
    Ok(())
}

fn profiles(roads: &CellRoads) -> Vec<Vec<f64>> {
    roads
        .cells
        .iter()
        .map(|(_, c)| c.heading_weights())
        .collect()
}

/// The model's distribution (see the module documentation). `metadata.coverage` and
/// `cell_size_m` must be those of `roads.grid`. The time bins are built on up to `threads`
/// threads.
pub fn build_model(
    roads: &CellRoads,
    metadata: Metadata,
    penetration: f64,
    threads: usize,
) -> Result<(TrafficDistribution, ProductPresence), OsmError> {
    if !(penetration > 0.0 && penetration <= 1.0) {
        return Err(OsmError::InvalidConfig(format!(
            "penetration must be in (0, 1], got {penetration}"
        )));
    }
    check_size(roads.cells.len())?;
    let product = model_presence(roads, penetration);
    let cells_for = |s: f64| -> Vec<CellStats> {
        roads
            .cells
            .iter()
            .zip(&product.volume)
            .enumerate()
            .map(|(i, ((key, _), v))| {
                let (cx, cy) = roads.cell_of_key(*key);
                CellStats {
                    cx,
                    cy,
                    mean_vehicles: v * s,
                    heading_profile: i as u32,
                }
            })
            .collect()
    };
    // (days observed, share) of every bin: hours of week, then months × hours.
    let bins: Vec<(u32, f64)> = (0..HOURS_PER_WEEK)
        .map(|_| 52)
        .chain((0..MONTH_HOUR_BINS).map(|b| DAYS_IN_MONTH[b / 24]))
        .zip(
            product
                .hour_of_week_share
                .iter()
                .chain(&product.month_hour_share)
                .copied(),
        )
        .collect();
    let chunk = bins.len().div_ceil(threads.max(1));
    let mut tables: Vec<TimeBin> = std::thread::scope(|scope| {
        let handles: Vec<_> = bins
            .chunks(chunk)
            .map(|part| {
                let cells_for = &cells_for;
                scope.spawn(move || {
                    part.iter()
                        .map(|&(days_observed, s)| TimeBin {
                            days_observed,
                            cells: cells_for(s),
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("build thread panicked"))
            .collect()
    });
    let month_hour = tables.split_off(HOURS_PER_WEEK);
    let distribution = TrafficDistribution::new(metadata, profiles(roads), tables, month_hour)?;
    Ok((distribution, product))
}

/// The model's presence as a product (see the module documentation): per cell
/// `volume = penetration · W / (π c / 4)`, per hour-of-week bin `s(h)`, per month-hour bin the
/// weekday mean of `s` at that hour.
pub fn model_presence(roads: &CellRoads, penetration: f64) -> ProductPresence {
    let share = hourly_share();
    let chord = mean_chord_m(roads.grid.cell_size_m);
    ProductPresence {
        volume: roads
            .cells
            .iter()
            .map(|(_, cell)| penetration * cell.total_weight() / chord)
            .collect(),
        hour_of_week_share: share.to_vec(),
        month_hour_share: (0..MONTH_HOUR_BINS)
            .map(|b| {
                let hour = b % 24;
                (0..7).map(|d| share[d * 24 + hour]).sum::<f64>() / 7.0
            })
            .collect(),
    }
}

/// OSM headings with the presence of `presence` (see the module documentation). `roads` must
/// be on `presence`'s grid.
pub fn build_with_presence(
    roads: &CellRoads,
    presence: &TrafficDistribution,
    metadata: Metadata,
) -> Result<TrafficDistribution, OsmError> {
    if roads.grid != presence.grid {
        return Err(OsmError::InvalidConfig(
            "the roads were not segmented on the presence distribution's grid".into(),
        ));
    }
    let mut heading_profiles = profiles(roads);
    let no_road = heading_profiles.len() as u32;
    heading_profiles.push(vec![0.0; HEADING_BINS]);
    let remap = |bins: &[TimeBin]| -> Vec<TimeBin> {
        bins.iter()
            .map(|bin| TimeBin {
                days_observed: bin.days_observed,
                cells: bin
                    .cells
                    .iter()
                    .map(|c| {
                        let key = u32::from(c.cy) * roads.grid.nx + u32::from(c.cx);
                        let profile = roads
                            .cells
                            .binary_search_by_key(&key, |(k, _)| *k)
                            .map_or(no_road, |i| i as u32);
                        CellStats {
                            heading_profile: profile,
                            ..c.clone()
                        }
                    })
                    .collect(),
            })
            .collect()
    };
    let mut hour_of_week = remap(&presence.hour_of_week);
    let mut month_hour = remap(&presence.month_hour);
    let heading_profiles =
        drop_unused_profiles(heading_profiles, &mut [&mut hour_of_week, &mut month_hour]);
    Ok(TrafficDistribution::new(
        metadata,
        heading_profiles,
        hour_of_week,
        month_hour,
    )?)
}

/// Keeps only the profiles some cell uses (a distribution file may hold no unused profile:
/// OSM cells where the presence distribution never saw a vehicle, or the no-road profile when
/// every present cell has a road), renumbering the cells' references in order.
fn drop_unused_profiles(
    profiles: Vec<Vec<f64>>,
    tables: &mut [&mut Vec<TimeBin>],
) -> Vec<Vec<f64>> {
    let mut new_index = vec![u32::MAX; profiles.len()];
    for table in tables.iter() {
        for cell in table.iter().flat_map(|bin| &bin.cells) {
            new_index[cell.heading_profile as usize] = 0;
        }
    }
    let mut kept = Vec::new();
    for (old, (profile, index)) in profiles.into_iter().zip(new_index.iter_mut()).enumerate() {
        if *index == 0 {
            *index = kept.len() as u32;
            kept.push(profile);
        } else {
            debug_assert_eq!(*index, u32::MAX, "profile {old}");
        }
    }
    for table in tables.iter_mut() {
        for cell in table.iter_mut().flat_map(|bin| bin.cells.iter_mut()) {
            cell.heading_profile = new_index[cell.heading_profile as usize];
        }
    }
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hourly_share_sums_to_a_week_and_peaks_on_weekdays() {
        let s = hourly_share();
        assert!((s.iter().sum::<f64>() - 7.0).abs() < 1e-12);
        // Monday 16:00-17:00 carries far more than Monday 03:00-04:00.
        assert!(s[16] > 20.0 * s[3]);
        assert!((mean_chord_m(200.0) - 157.079_632_679).abs() < 1e-6);
    }
}
