//! Format version 3: the same file as version 2 (magic line, header line, payload, checksum
//! line over everything before it; see [`super`]) with a payload that stores a presence that
//! is a product of a cell volume and a time-bin share, as the OSM road-class model's is
//! (`crate::osm::build`):
//!
//! ```text
//! mean_vehicles(bin b, cell i) = volume[i] × share[b]     (one IEEE 754 binary64 product)
//! ```
//!
//! Payload keys, with no others allowed: `heading_profiles` (as in version 2), `cells`
//! (`[cx, cy, heading_profile]` of every cell, the same list in every bin), `volume` (one per
//! cell), `hour_of_week` (168 × `[days_observed, share]`) and `month_hour` (288 ×
//! `[days_observed, share]`). Volumes and shares are decimal strings that parse to exactly
//! the value written (Rust's shortest round-trip representation, read back by
//! `str::parse::<f64>`, which rounds correctly; JSON numbers would go through serde_json's
//! faster, not always correctly rounded parser), so a loaded file holds bit for bit the
//! distribution that was written. A city of 14 400 cells takes about 6 MB instead of the
//! 436 MB of the version-2 table, and loads without parsing 6.6 M entries.
//!
//! Loading expands the product into the version-2 tables and applies the same checks
//! ([`TrafficDistribution::new`]); version-2 files load as before, and
//! [`TrafficDistribution::to_bytes`] still writes version 2.

use serde::{Deserialize, Serialize};

use super::super::{CellStats, TimeBin, TrafficDistribution, HOURS_PER_WEEK, MONTH_HOUR_BINS};
use crate::traffic::DistributionError;

/// The format version of a product payload.
pub const PRODUCT_FORMAT_VERSION: u32 = 3;

/// A presence `mean_vehicles(b, i) = volume[i] × share[b]`, for
/// [`TrafficDistribution::to_bytes_product`].
#[derive(Debug, Clone, PartialEq)]
pub struct ProductPresence {
    /// Per cell, in the order of every bin's cells: equipped vehicles per unit share.
    pub volume: Vec<f64>,
    /// Per hour-of-week bin (168).
    pub hour_of_week_share: Vec<f64>,
    /// Per month-hour bin (288).
    pub month_hour_share: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProductPayload {
    heading_profiles: Vec<Vec<f64>>,
    cells: Vec<(u16, u16, u32)>,
    volume: Vec<String>,
    hour_of_week: Vec<(u32, String)>,
    month_hour: Vec<(u32, String)>,
}

fn malformed(message: impl Into<String>) -> DistributionError {
    DistributionError::Malformed(message.into())
}

/// Shortest decimal that parses back to exactly `x`.
fn exact(x: f64) -> String {
    format!("{x:?}")
}

fn parse_exact(text: &str, what: &str) -> Result<f64, DistributionError> {
    text.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| malformed(format!("{what}: {text:?} is not a finite number")))
}

impl TrafficDistribution {
    /// Serialises to format version 3, after checking that every bin holds the same cells
    /// and that every `mean_vehicles` is exactly `product.volume[i] × share[b]`; otherwise
    /// an error (write such a distribution with [`TrafficDistribution::to_bytes`]).
    pub fn to_bytes_product(
        &self,
        product: &ProductPresence,
    ) -> Result<Vec<u8>, DistributionError> {
        let template = &self.hour_of_week[0].cells;
        if product.volume.len() != template.len()
            || product.hour_of_week_share.len() != self.hour_of_week.len()
            || product.month_hour_share.len() != self.month_hour.len()
        {
            return Err(malformed(
                "the product factors do not match the distribution's size",
            ));
        }
        let bins = self
            .hour_of_week
            .iter()
            .zip(&product.hour_of_week_share)
            .chain(self.month_hour.iter().zip(&product.month_hour_share));
        for (b, (bin, &share)) in bins.enumerate() {
            let same = bin.cells.len() == template.len()
                && bin
                    .cells
                    .iter()
                    .zip(template)
                    .zip(&product.volume)
                    .all(|((c, t), &v)| {
                        (c.cx, c.cy, c.heading_profile) == (t.cx, t.cy, t.heading_profile)
                            && c.mean_vehicles.to_bits() == (v * share).to_bits()
                    });
            if !same {
                return Err(malformed(format!(
                    "time bin {b} is not the product of the given volumes and share"
                )));
            }
        }
        let payload = ProductPayload {
            heading_profiles: self.heading_profiles.clone(),
            cells: template
                .iter()
                .map(|c| (c.cx, c.cy, c.heading_profile))
                .collect(),
            volume: product.volume.iter().map(|&v| exact(v)).collect(),
            hour_of_week: self
                .hour_of_week
                .iter()
                .zip(&product.hour_of_week_share)
                .map(|(bin, &s)| (bin.days_observed, exact(s)))
                .collect(),
            month_hour: self
                .month_hour
                .iter()
                .zip(&product.month_hour_share)
                .map(|(bin, &s)| (bin.days_observed, exact(s)))
                .collect(),
        };
        let payload = serde_json::to_vec(&payload).map_err(|e| malformed(e.to_string()))?;
        self.seal(PRODUCT_FORMAT_VERSION, &payload)
    }

    /// Writes the file in format version 3 ([`TrafficDistribution::to_bytes_product`]).
    pub fn write_product(
        &self,
        path: &std::path::Path,
        product: &ProductPresence,
    ) -> Result<(), DistributionError> {
        std::fs::write(path, self.to_bytes_product(product)?).map_err(|source| {
            DistributionError::Io {
                path: path.display().to_string(),
                source,
            }
        })
    }
}

/// The version-2 payload (heading profiles, hour-of-week and month-hour bins) of a version-3
/// payload.
pub(super) fn expand(payload: &[u8]) -> Result<super::Payload, DistributionError> {
    let p: ProductPayload =
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(payload))
            .map_err(|e| {
                let path = e.path().to_string();
                malformed(format!("payload field `{path}`: {}", e.into_inner()))
            })?;
    if p.volume.len() != p.cells.len() {
        return Err(malformed(format!(
            "{} cells but {} volumes",
            p.cells.len(),
            p.volume.len()
        )));
    }
    if p.hour_of_week.len() != HOURS_PER_WEEK || p.month_hour.len() != MONTH_HOUR_BINS {
        return Err(malformed(format!(
            "{} hour-of-week and {} month-hour bins, expected {HOURS_PER_WEEK} and {MONTH_HOUR_BINS}",
            p.hour_of_week.len(),
            p.month_hour.len()
        )));
    }
    let volume = p
        .volume
        .iter()
        .enumerate()
        .map(|(i, v)| parse_exact(v, &format!("volume {i}")))
        .collect::<Result<Vec<f64>, _>>()?;
    let cells = &p.cells;
    let bins = |list: &[(u32, String)], name: &str| -> Result<Vec<TimeBin>, DistributionError> {
        list.iter()
            .enumerate()
            .map(|(b, (days_observed, share))| {
                let share = parse_exact(share, &format!("{name} bin {b} share"))?;
                Ok(TimeBin {
                    days_observed: *days_observed,
                    cells: cells
                        .iter()
                        .zip(&volume)
                        .map(|(&(cx, cy, heading_profile), &v)| CellStats {
                            cx,
                            cy,
                            mean_vehicles: v * share,
                            heading_profile,
                        })
                        .collect(),
                })
            })
            .collect()
    };
    let hour_of_week = bins(&p.hour_of_week, "hour_of_week")?;
    let month_hour = bins(&p.month_hour, "month_hour")?;
    Ok(super::Payload {
        heading_profiles: p.heading_profiles,
        hour_of_week,
        month_hour,
    })
}
