//! The distribution file, format version 2.
//!
//! ```text
//! CMM-TRAFFIC-DISTRIBUTION\n           magic line
//! {"format_version":2, ...}\n          header: one line of JSON (see below)
//! {"heading_profiles":[...], ...}\n    payload: JSON, `payload_bytes` bytes, then a newline
//! fnv1a64 0123456789abcdef\n           checksum line: FNV-1a 64 (16 lowercase hex digits) of
//!                                      every byte before it
//! ```
//!
//! The header holds, with no other fields allowed: `format_version` (2, or 3 below), `name`, `source`,
//! `time_zone`, `coverage` (`min_lat`, `min_lon`, `max_lat`, `max_lon`, degrees), `cell_size_m`,
//! `grid_nx` and `grid_ny` (cells east and north, which must follow from the box and cell
//! size), `heading_bins` (36), `days_observed` and `observed_utc_hours` (both `null` for a
//! generated distribution; the hours as `[[start, end), ...]` in hours since
//! 1970-01-01T00:00Z), `provenance` (the ingests merged into the file), `build` (free-form
//! parameters and counts) and `payload_bytes`.
//!
//! The checksum line covers the header as well as the payload (version 1 covered only the
//! payload, so an edited coverage box or name loaded silently); FNV-1a changes on any
//! single-byte change and detects accidental corruption and truncation, but it is not a
//! signature. Version 1 files are refused with a message that says how to rebuild them.
//! Loading checks, in order: magic, checksum, version, header fields, payload length,
//! payload, then the internal consistency of [`TrafficDistribution::new`] and
//! [`TrafficDistribution::with_observation`].
//!
//! Version 3 ([`product`]) is the same file with a compact payload for a presence that is a
//! product of a cell volume and a time-bin share (the OSM road-class model's); it is written
//! only by [`TrafficDistribution::to_bytes_product`], and both versions load.

pub mod product;

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{
    BoundingBox, HourRanges, Metadata, Provenance, TimeBin, TrafficDistribution, HEADING_BINS,
};
use crate::traffic::DistributionError;

/// Magic first line of a distribution file.
pub const MAGIC: &str = "CMM-TRAFFIC-DISTRIBUTION";
/// The on-disk format version written and understood by this build.
pub const FORMAT_VERSION: u32 = 2;
/// Start of the checksum line.
const SEAL_PREFIX: &[u8] = b"fnv1a64 ";
/// Length of the checksum line, newline included.
const SEAL_LEN: usize = SEAL_PREFIX.len() + 16 + 1;

/// FNV-1a, 64 bit.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

/// The header line.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Header {
    format_version: u32,
    name: String,
    source: String,
    time_zone: String,
    coverage: BoundingBox,
    cell_size_m: f64,
    grid_nx: u32,
    grid_ny: u32,
    heading_bins: usize,
    days_observed: Option<u32>,
    observed_utc_hours: Option<HourRanges>,
    provenance: Vec<Provenance>,
    build: serde_json::Value,
    payload_bytes: u64,
}

/// The version-2 payload as written (borrowed, so that writing copies nothing).
#[derive(Serialize)]
struct PayloadRef<'a> {
    heading_profiles: &'a [Vec<f64>],
    hour_of_week: &'a [TimeBin],
    month_hour: &'a [TimeBin],
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Payload {
    heading_profiles: Vec<Vec<f64>>,
    hour_of_week: Vec<TimeBin>,
    month_hour: Vec<TimeBin>,
}

fn malformed(message: impl Into<String>) -> DistributionError {
    DistributionError::Malformed(message.into())
}

/// The checksum a sealed file's last line states, and the bytes it covers; `None` when the
/// file does not end in a checksum line.
pub fn file_seal(bytes: &[u8]) -> Option<(u64, &[u8])> {
    let start = bytes.len().checked_sub(SEAL_LEN)?;
    let line = &bytes[start..];
    if start == 0 || bytes[start - 1] != b'\n' || !line.starts_with(SEAL_PREFIX) {
        return None;
    }
    let hex = &line[SEAL_PREFIX.len()..SEAL_LEN - 1];
    if line[SEAL_LEN - 1] != b'\n'
        || !hex
            .iter()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(b))
    {
        return None;
    }
    let value = u64::from_str_radix(std::str::from_utf8(hex).ok()?, 16).ok()?;
    Some((value, &bytes[..start]))
}

/// What a JSON value is, for messages: `the string "2"`, `2.5`, `null`.
fn describe(value: &serde_json::Value) -> String {
    match value {
        serde_json::Value::String(s) => format!("the string {s:?}"),
        serde_json::Value::Array(_) => "an array".into(),
        serde_json::Value::Object(_) => "an object".into(),
        other => other.to_string(),
    }
}

/// The format version of a header, or an error that says what is wrong with it.
fn header_version(header: &serde_json::Value) -> Result<u64, DistributionError> {
    let object = header.as_object().ok_or_else(|| {
        malformed(format!(
            "the header is {}, not a JSON object",
            describe(header)
        ))
    })?;
    let value = object
        .get("format_version")
        .ok_or_else(|| malformed("the header has no format_version field"))?;
    value.as_u64().ok_or_else(|| {
        malformed(format!(
            "format_version must be a non-negative integer, got {}",
            describe(value)
        ))
    })
}

impl TrafficDistribution {
    /// Serialises to the version-2 file format.
    pub fn to_bytes(&self) -> Result<Vec<u8>, DistributionError> {
        let payload = serde_json::to_vec(&PayloadRef {
            heading_profiles: &self.heading_profiles,
            hour_of_week: &self.hour_of_week,
            month_hour: &self.month_hour,
        })
        .map_err(|e| malformed(e.to_string()))?;
        self.seal(FORMAT_VERSION, &payload)
    }

    /// Magic line, header line of `version`, `payload`, checksum line.
    fn seal(&self, version: u32, payload: &[u8]) -> Result<Vec<u8>, DistributionError> {
        let m = &self.metadata;
        let header = Header {
            format_version: version,
            name: m.name.clone(),
            source: m.source.clone(),
            time_zone: m.time_zone.clone(),
            coverage: m.coverage,
            cell_size_m: m.cell_size_m,
            grid_nx: self.grid.nx,
            grid_ny: self.grid.ny,
            heading_bins: HEADING_BINS,
            days_observed: self.days_observed(),
            observed_utc_hours: self.observation.as_ref().map(|o| o.utc_hours.clone()),
            provenance: self.provenance.clone(),
            build: m.build.clone(),
            payload_bytes: payload.len() as u64,
        };
        let mut out = Vec::with_capacity(payload.len() + 4096);
        out.extend_from_slice(MAGIC.as_bytes());
        out.push(b'\n');
        out.extend_from_slice(&serde_json::to_vec(&header).map_err(|e| malformed(e.to_string()))?);
        out.push(b'\n');
        out.extend_from_slice(payload);
        out.push(b'\n');
        let seal = fnv1a64(&out);
        out.extend_from_slice(format!("fnv1a64 {seal:016x}\n").as_bytes());
        Ok(out)
    }

    /// Parses the version-2 or version-3 file format: magic, checksum, version, header, payload, then the
    /// consistency checks of [`TrafficDistribution::new`] and
    /// [`TrafficDistribution::with_observation`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, DistributionError> {
        let magic_end = memchr::memchr(b'\n', bytes).ok_or(DistributionError::BadMagic)?;
        if &bytes[..magic_end] != MAGIC.as_bytes() {
            return Err(DistributionError::BadMagic);
        }
        let seal = file_seal(bytes);
        if let Some((expected, covered)) = seal {
            let found = fnv1a64(covered);
            if found != expected {
                return Err(DistributionError::ChecksumMismatch {
                    expected: format!("{expected:016x}"),
                    found: format!("{found:016x}"),
                });
            }
        }
        let body = match seal {
            Some((_, covered)) => &covered[magic_end + 1..],
            None => &bytes[magic_end + 1..],
        };
        let header_end =
            memchr::memchr(b'\n', body).ok_or_else(|| DistributionError::Truncated {
                detail: "the file ends inside the header line".into(),
            })?;
        let header_value: serde_json::Value = serde_json::from_slice(&body[..header_end])
            .map_err(|e| malformed(format!("the header line is not JSON: {e}")))?;
        let version = header_version(&header_value)?;
        if version != u64::from(FORMAT_VERSION)
            && version != u64::from(product::PRODUCT_FORMAT_VERSION)
        {
            return Err(DistributionError::UnsupportedVersion {
                found: version,
                supported: product::PRODUCT_FORMAT_VERSION,
            });
        }
        if seal.is_none() {
            return Err(DistributionError::Truncated {
                detail: "the file does not end in its checksum line (`fnv1a64 <16 hex digits>`); \
                         it was cut short or not written by cmm-accuracy"
                    .into(),
            });
        }
        let header: Header = serde_path_to_error::deserialize(header_value).map_err(|e| {
            let path = e.path().to_string();
            malformed(format!("header field `{path}`: {}", e.into_inner()))
        })?;
        if header.heading_bins != HEADING_BINS {
            return Err(malformed(format!(
                "{} heading bins, this build understands {HEADING_BINS}",
                header.heading_bins
            )));
        }
        // The covered body ends with the payload's newline.
        let payload = &body[header_end + 1..body.len().saturating_sub(1).max(header_end + 1)];
        if payload.len() as u64 != header.payload_bytes || body.last() != Some(&b'\n') {
            return Err(DistributionError::Truncated {
                detail: format!(
                    "payload of {} bytes, the header says {}",
                    payload.len(),
                    header.payload_bytes
                ),
            });
        }
        let payload = if version == u64::from(product::PRODUCT_FORMAT_VERSION) {
            product::expand(payload)?
        } else {
            serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_slice(payload))
                .map_err(|e| {
                    let path = e.path().to_string();
                    malformed(format!("payload field `{path}`: {}", e.into_inner()))
                })?
        };
        let distribution = Self::new(
            Metadata {
                name: header.name,
                source: header.source,
                time_zone: header.time_zone,
                coverage: header.coverage,
                cell_size_m: header.cell_size_m,
                build: header.build,
            },
            payload.heading_profiles,
            payload.hour_of_week,
            payload.month_hour,
        )?;
        let grid = &distribution.grid;
        if (header.grid_nx, header.grid_ny) != (grid.nx, grid.ny) {
            return Err(malformed(format!(
                "the header says a {} × {} grid, but its coverage box {} and {} m cells make {} × {}",
                header.grid_nx,
                header.grid_ny,
                distribution.metadata.coverage,
                distribution.metadata.cell_size_m,
                grid.nx,
                grid.ny
            )));
        }
        match (header.observed_utc_hours, header.days_observed) {
            (None, None) if header.provenance.is_empty() => Ok(distribution),
            (None, None) => Err(malformed(
                "the header lists provenance but no observed_utc_hours",
            )),
            (Some(hours), Some(days)) => {
                let distribution = distribution.with_observation(hours, header.provenance)?;
                let derived = distribution.days_observed().unwrap_or(0);
                if derived != days {
                    return Err(malformed(format!(
                        "the header says {days} days observed, but its observed hours fall on {derived} local dates"
                    )));
                }
                Ok(distribution)
            }
            (Some(_), None) | (None, Some(_)) => Err(malformed(
                "days_observed and observed_utc_hours must be both given or both null",
            )),
        }
    }

    /// Writes the file.
    pub fn write(&self, path: &Path) -> Result<(), DistributionError> {
        std::fs::write(path, self.to_bytes()?).map_err(|source| DistributionError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a file written by [`TrafficDistribution::write`].
    pub fn read(path: &Path) -> Result<Self, DistributionError> {
        let bytes = std::fs::read(path).map_err(|source| DistributionError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }
}
