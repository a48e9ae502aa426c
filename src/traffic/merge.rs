//! Merging distributions built in pieces (`cmm-accuracy merge`): shards ingested one day or
//! one month each, on any number of machines, reduce to the distribution of the whole.
//!
//! # What is combined, and why it is exact
//!
//! An observed distribution stores, per (cell, bin), `mean_vehicles = count / days_observed`
//! where `count` is the number of distinct (UTC hour, vehicle) pairs seen in the cell over
//! the hours that fall in the bin, and `days_observed` the number of observed local dates of
//! the bin's weekday (month). Means over different days cannot be averaged; the merge
//! recovers each shard's whole count (`mean × days`, a whole number that the loader checks),
//! adds the counts, and divides by the days of the merged observation:
//!
//! ```text
//! mean(cell, bin) = Σᵢ round(meanᵢ × daysᵢ(bin)) / days(bin),
//! days(bin)       = local dates of the bin's weekday (month) among ⋃ᵢ hoursᵢ
//! ```
//!
//! Heading histograms (record counts) add. The observed hours are the union, and `days` is
//! recomputed from it, so a local date observed by two shards counts once (a shard split at
//! UTC midnight shares a local date with the next one).
//!
//! A vehicle is counted once per (cell, UTC hour). Two shards that both hold records of one
//! UTC hour could both count the same vehicle in the same cell for that hour, and the means
//! cannot tell: **inputs whose observed UTC hours overlap are refused**. Shards split on hour
//! boundaries (by day, month, or any time ranges) never overlap, and their merge equals the
//! ingest of all their rows: the same payload bytes (only the header's name, source,
//! provenance and build differ). One caveat: duplicate detection works within a run of one
//! trip's rows, and splitting a file by time can join two runs of a trip that another trip's
//! rows separated; a row repeated across them is then a duplicate in the shard but not in
//! the whole file (one heading record less). Real exports keep a trip's rows together.
//!
//! # What must agree
//!
//! Every input must be observed (not generated) and have the same coverage box, cell size,
//! time zone, input format and standstill speed; the file format version is the one this
//! build reads (older files are refused when they are read).

use std::collections::BTreeMap;

use rustc_hash::FxHashMap;
use serde_json::Value;

use super::distribution::{
    hour_text, CellStats, DaysObserved, HourRanges, Metadata, Provenance, TimeBin,
    TrafficDistribution, HEADING_BINS,
};
use super::DistributionError;

/// One input of a merge.
#[derive(Debug, Clone)]
pub struct MergeInput {
    /// How messages name it (the file name).
    pub label: String,
    pub distribution: TrafficDistribution,
    /// The checksum line of the file it was read from, kept in the provenance.
    pub file_fnv1a64: Option<u64>,
}

/// Why inputs cannot be merged. Each variant has a stable [`MergeError::code`].
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("nothing to merge: give at least one input")]
    NoInputs,
    #[error("{label} is not built from records (it has no observed hours, as the synthetic default), so it cannot be merged")]
    NotObserved { label: String },
    #[error("{label} has {what} {theirs}, but {first} has {ours}; only distributions built alike can be merged")]
    Mismatch {
        label: String,
        first: String,
        what: &'static str,
        ours: String,
        theirs: String,
    },
    #[error("{a} and {b} both hold records of the UTC hour starting {hour}: a vehicle seen in both could be counted twice, so overlapping shards are refused (split shards on hour, day or month boundaries)")]
    OverlappingHours { a: String, b: String, hour: String },
    #[error("the merged distribution is invalid: {0}")]
    Invalid(#[from] DistributionError),
}

impl MergeError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            MergeError::NoInputs => "no_inputs",
            MergeError::NotObserved { .. } => "not_observed",
            MergeError::Mismatch { .. } => "mismatch",
            MergeError::OverlappingHours { .. } => "overlapping_hours",
            MergeError::Invalid(_) => "invalid_merge",
        }
    }
}

/// Record counts of one (cell, bin) summed over the inputs: vehicles, heading histogram.
type Counts = (u64, [u64; HEADING_BINS]);
/// One merged bin: its days observed and its cells by (cy, cx), in row-major order.
type MergedBin = (u32, BTreeMap<(u16, u16), Counts>);

/// Merges `inputs` into one distribution named `name`. The result does not depend on the
/// order of the inputs, except for the order of its provenance.
pub fn merge(inputs: &[MergeInput], name: &str) -> Result<TrafficDistribution, MergeError> {
    let first = inputs.first().ok_or(MergeError::NoInputs)?;
    let hours = check_compatible(inputs)?;
    let d0 = &first.distribution;
    let days = DaysObserved::of_hours(&hours, &d0.time_zone).ok_or_else(|| {
        MergeError::Invalid(DistributionError::Malformed(
            "an observed hour is outside the calendar".into(),
        ))
    })?;
    let how = merge_table(inputs, |d| &d.hour_of_week, &days.hour_of_week);
    let mh = merge_table(inputs, |d| &d.month_hour, &days.month_hour);
    // Profiles numbered in order of first use, hour-of-week bins then month-hour bins, as
    // the ingest numbers them.
    let mut index: FxHashMap<[u64; HEADING_BINS], u32> = FxHashMap::default();
    let mut profiles: Vec<Vec<f64>> = Vec::new();
    let [hour_of_week, month_hour] = [how, mh].map(|table| {
        table
            .into_iter()
            .map(|(days_observed, cells)| TimeBin {
                days_observed,
                cells: cells
                    .into_iter()
                    .map(|((cy, cx), (count, histogram))| CellStats {
                        cx,
                        cy,
                        mean_vehicles: count as f64 / f64::from(days_observed.max(1)),
                        heading_profile: *index.entry(histogram).or_insert_with(|| {
                            profiles.push(histogram.iter().map(|&c| c as f64).collect());
                            (profiles.len() - 1) as u32
                        }),
                    })
                    .collect(),
            })
            .collect::<Vec<_>>()
    });
    let metadata = Metadata {
        name: name.to_string(),
        source: format!(
            "merge of {}",
            inputs
                .iter()
                .map(|i| i.label.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ),
        time_zone: d0.metadata.time_zone.clone(),
        coverage: d0.metadata.coverage,
        cell_size_m: d0.metadata.cell_size_m,
        build: merged_build(inputs),
    };
    let provenance = inputs.iter().flat_map(provenance_of).collect();
    Ok(
        TrafficDistribution::new(metadata, profiles, hour_of_week, month_hour)?
            .with_observation(hours, provenance)?,
    )
}

/// Checks that the inputs can be merged; returns the union of their observed hours.
fn check_compatible(inputs: &[MergeInput]) -> Result<HourRanges, MergeError> {
    let first = &inputs[0];
    let key = |d: &TrafficDistribution| {
        let m = &d.metadata;
        [
            ("coverage box", m.coverage.to_string()),
            ("cell size (m)", m.cell_size_m.to_string()),
            ("time zone", m.time_zone.clone()),
            ("input format", m.build["input_format"].to_string()),
            (
                "standstill speed (m/s)",
                m.build["standstill_speed_m_s"].to_string(),
            ),
        ]
    };
    let ours = key(&first.distribution);
    let mut union = HourRanges::default();
    for (i, input) in inputs.iter().enumerate() {
        let Some(observation) = &input.distribution.observation else {
            return Err(MergeError::NotObserved {
                label: input.label.clone(),
            });
        };
        for ((what, mine), (_, theirs)) in ours.iter().zip(key(&input.distribution)) {
            if *mine != theirs {
                return Err(MergeError::Mismatch {
                    label: input.label.clone(),
                    first: first.label.clone(),
                    what,
                    ours: mine.clone(),
                    theirs,
                });
            }
        }
        let hours = &observation.utc_hours;
        if let Some(hour) = union.first_common_hour(hours) {
            let earlier = inputs[..i]
                .iter()
                .find(|e| {
                    e.distribution
                        .observation
                        .as_ref()
                        .is_some_and(|o| o.utc_hours.first_common_hour(hours).is_some())
                })
                .map_or_else(String::new, |e| e.label.clone());
            return Err(MergeError::OverlappingHours {
                a: earlier,
                b: input.label.clone(),
                hour: hour_text(hour),
            });
        }
        union = union.union(hours);
    }
    Ok(union)
}

/// One table (hour of week or month hour) of the merge: per bin, the merged days and the
/// summed counts of every cell, in row-major cell order.
fn merge_table(
    inputs: &[MergeInput],
    table: impl Fn(&TrafficDistribution) -> &Vec<TimeBin>,
    days: &[u32],
) -> Vec<MergedBin> {
    days.iter()
        .enumerate()
        .map(|(b, &merged_days)| {
            let mut cells: BTreeMap<(u16, u16), Counts> = BTreeMap::new();
            for input in inputs {
                let d = &input.distribution;
                let bin = &table(d)[b];
                for cell in &bin.cells {
                    // A whole number by the loader's check, so rounding recovers it exactly.
                    let count = (cell.mean_vehicles * f64::from(bin.days_observed)).round() as u64;
                    let entry = cells
                        .entry((cell.cy, cell.cx))
                        .or_insert((0, [0; HEADING_BINS]));
                    entry.0 += count;
                    let profile = &d.heading_profiles[cell.heading_profile as usize];
                    for (sum, &w) in entry.1.iter_mut().zip(profile) {
                        *sum += w.round() as u64;
                    }
                }
            }
            (merged_days, cells)
        })
        .collect()
}

/// The provenance records an input contributes: its own, or those of the ingests it was
/// merged from.
fn provenance_of(input: &MergeInput) -> Vec<Provenance> {
    let d = &input.distribution;
    if !d.provenance.is_empty() {
        return d.provenance.clone();
    }
    let hours = d.observation.as_ref().map(|o| &o.utc_hours);
    let span = hours.and_then(HourRanges::span);
    vec![Provenance {
        name: d.metadata.name.clone(),
        source: d.metadata.source.clone(),
        build: d.metadata.build.clone(),
        file_fnv1a64: input.file_fnv1a64.map(|h| format!("{h:016x}")),
        first_hour: span.map(|(a, _)| hour_text(a)),
        last_hour: span.map(|(_, b)| hour_text(b)),
        hours_observed: hours.map_or(0, HourRanges::len),
        days_observed: d.days_observed().unwrap_or(0),
    }]
}

/// Build parameters of the merge: the shared ones, the summed counts, bounds on the distinct
/// vehicles (a vehicle may appear in several shards), and the direct inputs.
fn merged_build(inputs: &[MergeInput]) -> Value {
    let builds: Vec<&Value> = inputs
        .iter()
        .map(|i| &i.distribution.metadata.build)
        .collect();
    let mut counts = serde_json::Map::new();
    for build in &builds {
        if let Some(object) = build["counts"].as_object() {
            for (key, value) in object {
                let sum = counts.get(key).and_then(Value::as_u64).unwrap_or(0)
                    + value.as_u64().unwrap_or(0);
                counts.insert(key.clone(), sum.into());
            }
        }
    }
    let bound = |b: &Value, which: &str| {
        b["distinct_vehicles"]
            .as_u64()
            .or(b["distinct_vehicles"][which].as_u64())
            .unwrap_or(0)
    };
    let at_least = builds
        .iter()
        .map(|b| bound(b, "at_least"))
        .max()
        .unwrap_or(0);
    let at_most: u64 = builds.iter().map(|b| bound(b, "at_most")).sum();
    serde_json::json!({
        "tool": concat!("cmm-accuracy ", env!("CARGO_PKG_VERSION"), " merge"),
        "input_format": builds[0]["input_format"],
        "standstill_speed_m_s": builds[0]["standstill_speed_m_s"],
        "counts": counts,
        "distinct_vehicles": {"at_least": at_least, "at_most": at_most},
        "inputs": inputs.iter().map(|i| serde_json::json!({
            "file": i.label,
            "fnv1a64": i.file_fnv1a64.map(|h| format!("{h:016x}")),
        })).collect::<Vec<_>>(),
    })
}
