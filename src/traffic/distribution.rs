//! Traffic distributions: expected equipped vehicles and heading histograms per 200 m cell and
//! time bin, with a versioned, checksummed on-disk format.
//!
//! # Cells
//!
//! A metric grid of square cells of side `cell_size_m` (default [`DEFAULT_CELL_SIZE_M`] = 200 m,
//! the paper's resolution for Figs. 8–9) on a local east/north tangent plane whose origin is the
//! south-west corner of the coverage box. A metric grid keeps every cell the same area, so a
//! disk of radius `r` is a plain sum over cells whose centres lie within `r`; at 200 m a 1-mile
//! radio range covers ≈ 200 cells, fine enough that cell quantisation changes the equipped
//! count within range by a few per cent at most. Projection: equirectangular at the origin
//! latitude φ₀ with the WGS84 radii of curvature, `east = N(φ₀)·cos φ₀·Δλ`,
//! `north = M(φ₀)·Δφ` (metres; λ, φ in radians). Over the Ann Arbor box (12 km × 11 km) the
//! scale error is below 0.2 % (≤ 20 m at the far corner, a tenth of a cell).
//!
//! # Time bins
//!
//! - `hour_of_week`: 168 bins, `bin = 24·(ISO weekday − 1) + local hour`, so bin 0 is Monday
//!   00:00–01:00 in the distribution's time zone (IANA name, e.g. `America/Detroit`; DST is
//!   applied when the bin of a record is computed).
//! - `month_hour`: 288 bins, `bin = 24·(month − 1) + local hour`, for the seasonal table.
//!
//! Each bin stores `days_observed` (distinct local calendar days of that weekday, or of that
//! month, on which the source had at least one valid record) and, per non-empty cell,
//! `mean_vehicles`: the number of distinct equipped vehicles present in the cell during that
//! local hour, summed over observed days and divided by `days_observed` (the paper's averaging
//! over days, which removes the sparsity bias of single days), plus a heading histogram of
//! [`HEADING_BINS`] × 10° bins (degrees clockwise from true north, bin `b` covers
//! `[10b, 10b + 10)`), holding relative weights (record counts for ingested data).
//!
//! # File format (version 1)
//!
//! ```text
//! CMM-TRAFFIC-DISTRIBUTION\n           magic line
//! {"format_version":1, ...}\n          header: one line of JSON (see `FileHeader`)
//! {"hour_of_week":[...], ...}          payload: JSON, exactly `payload_bytes` bytes
//! ```
//!
//! The header carries the name, source, time zone, coverage box, cell size, build parameters,
//! payload length and the payload's FNV-1a 64-bit checksum (hex). FNV-1a detects accidental
//! corruption and truncation; it is not a cryptographic signature.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::TrafficError;

/// Magic first line of a distribution file.
pub const MAGIC: &str = "CMM-TRAFFIC-DISTRIBUTION";
/// The on-disk format version written and understood by this build.
pub const FORMAT_VERSION: u32 = 1;
/// Heading histogram bins (10° each).
pub const HEADING_BINS: usize = 36;
/// Hour-of-week bins.
pub const HOURS_PER_WEEK: usize = 168;
/// Month × hour-of-day bins.
pub const MONTH_HOUR_BINS: usize = 12 * 24;
/// Default cell side, metres.
pub const DEFAULT_CELL_SIZE_M: f64 = 200.0;

/// WGS84 semi-major axis, metres.
const WGS84_A: f64 = 6_378_137.0;
/// WGS84 first eccentricity squared.
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// A latitude/longitude box, degrees (WGS84).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct BoundingBox {
    pub min_lat: f64,
    pub min_lon: f64,
    pub max_lat: f64,
    pub max_lon: f64,
}

impl BoundingBox {
    /// Whether the point lies inside the closed box.
    pub fn contains(&self, lat: f64, lon: f64) -> bool {
        lat >= self.min_lat && lat <= self.max_lat && lon >= self.min_lon && lon <= self.max_lon
    }
}

impl std::fmt::Display for BoundingBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "lat {}..{}, lon {}..{}",
            self.min_lat, self.max_lat, self.min_lon, self.max_lon
        )
    }
}

/// The local tangent-plane grid: origin at the coverage box's south-west corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grid {
    pub origin_lat: f64,
    pub origin_lon: f64,
    pub cell_size_m: f64,
    /// Metres east per radian of longitude, `N(φ₀) cos φ₀`.
    east_per_rad: f64,
    /// Metres north per radian of latitude, `M(φ₀)`.
    north_per_rad: f64,
    pub nx: u32,
    pub ny: u32,
}

impl Grid {
    /// The grid covering `coverage` with square cells of `cell_size_m` metres.
    pub fn new(coverage: &BoundingBox, cell_size_m: f64) -> Self {
        let phi0 = coverage.min_lat.to_radians();
        let s2 = phi0.sin().powi(2);
        let prime_vertical = WGS84_A / (1.0 - WGS84_E2 * s2).sqrt();
        let meridian = WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s2).powf(1.5);
        let mut grid = Grid {
            origin_lat: coverage.min_lat,
            origin_lon: coverage.min_lon,
            cell_size_m,
            east_per_rad: prime_vertical * phi0.cos(),
            north_per_rad: meridian,
            nx: 0,
            ny: 0,
        };
        let (east, north) = grid.to_local(coverage.max_lat, coverage.max_lon);
        grid.nx = (east / cell_size_m).ceil().max(1.0) as u32;
        grid.ny = (north / cell_size_m).ceil().max(1.0) as u32;
        grid
    }

    /// (east, north) in metres from the grid origin.
    pub fn to_local(&self, lat: f64, lon: f64) -> (f64, f64) {
        (
            (lon - self.origin_lon).to_radians() * self.east_per_rad,
            (lat - self.origin_lat).to_radians() * self.north_per_rad,
        )
    }

    /// (lat, lon) in degrees of a local point.
    pub fn to_geodetic(&self, east: f64, north: f64) -> (f64, f64) {
        (
            self.origin_lat + (north / self.north_per_rad).to_degrees(),
            self.origin_lon + (east / self.east_per_rad).to_degrees(),
        )
    }

    /// The cell holding a point, if it lies on the grid.
    pub fn cell_of(&self, lat: f64, lon: f64) -> Option<(u16, u16)> {
        let (east, north) = self.to_local(lat, lon);
        let x = east / self.cell_size_m;
        let y = north / self.cell_size_m;
        // For x ≥ 0, truncation is floor, and floor(x) < nx ⇔ x < nx; NaN fails both tests.
        // (No `floor` call: it is a libm call on baseline x86-64, ~2% of an ingest.)
        if x >= 0.0 && y >= 0.0 && x < f64::from(self.nx) && y < f64::from(self.ny) {
            Some((x as u16, y as u16))
        } else {
            None
        }
    }

    /// Local (east, north) of a cell centre, metres.
    pub fn cell_centre(&self, cx: u16, cy: u16) -> (f64, f64) {
        (
            (f64::from(cx) + 0.5) * self.cell_size_m,
            (f64::from(cy) + 0.5) * self.cell_size_m,
        )
    }
}

/// One non-empty cell of one time bin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CellStats {
    /// Cell column (east) and row (north).
    pub cx: u16,
    pub cy: u16,
    /// Expected distinct equipped vehicles present during the hour, averaged over days.
    pub mean_vehicles: f64,
    /// Index into [`TrafficDistribution::heading_profiles`]: the heading histogram of the
    /// vehicles in this cell and bin (profiles may be shared between cells and bins).
    pub heading_profile: u32,
}

/// One time bin: the days observed and the non-empty cells.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TimeBin {
    pub days_observed: u32,
    pub cells: Vec<CellStats>,
}

/// Descriptive metadata, stored in the file header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metadata {
    /// Name echoed in every `/accuracy` response, e.g. `synthetic-ann-arbor-v1`.
    pub name: String,
    /// Where the data came from (file names, or the generator).
    pub source: String,
    /// IANA time zone of the bins.
    pub time_zone: String,
    pub coverage: BoundingBox,
    pub cell_size_m: f64,
    /// Build parameters and ingest counts, free-form JSON.
    pub build: serde_json::Value,
}

/// The header line of a distribution file.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct FileHeader {
    format_version: u32,
    #[serde(flatten)]
    metadata: Metadata,
    heading_bins: usize,
    payload_bytes: u64,
    payload_fnv1a64: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct Payload {
    heading_profiles: Vec<Vec<f64>>,
    hour_of_week: Vec<TimeBin>,
    month_hour: Vec<TimeBin>,
}

/// A traffic distribution in memory.
#[derive(Debug, Clone)]
pub struct TrafficDistribution {
    pub metadata: Metadata,
    pub grid: Grid,
    pub time_zone: chrono_tz::Tz,
    /// Heading histograms, [`HEADING_BINS`] relative weights each (10° bins clockwise from
    /// north; record counts for ingested data). A profile may sum to 0 when only standstill
    /// records were seen.
    pub heading_profiles: Vec<Vec<f64>>,
    /// [`HOURS_PER_WEEK`] bins, Monday 00:00 first.
    pub hour_of_week: Vec<TimeBin>,
    /// [`MONTH_HOUR_BINS`] bins, January 00:00 first.
    pub month_hour: Vec<TimeBin>,
}

/// FNV-1a, 64 bit.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

fn malformed(message: impl Into<String>) -> TrafficError {
    TrafficError::Malformed(message.into())
}

impl TrafficDistribution {
    /// Validates and assembles a distribution.
    pub fn new(
        metadata: Metadata,
        heading_profiles: Vec<Vec<f64>>,
        hour_of_week: Vec<TimeBin>,
        month_hour: Vec<TimeBin>,
    ) -> Result<Self, TrafficError> {
        for (i, profile) in heading_profiles.iter().enumerate() {
            if profile.len() != HEADING_BINS {
                return Err(malformed(format!(
                    "heading profile {i} has {} bins, expected {HEADING_BINS}",
                    profile.len()
                )));
            }
            if !profile.iter().all(|w| w.is_finite() && *w >= 0.0) {
                return Err(malformed(format!(
                    "heading profile {i} has a negative or non-finite weight"
                )));
            }
        }
        let time_zone: chrono_tz::Tz = metadata
            .time_zone
            .parse()
            .map_err(|_| malformed(format!("unknown time zone {:?}", metadata.time_zone)))?;
        let c = &metadata.coverage;
        let finite = [
            c.min_lat,
            c.max_lat,
            c.min_lon,
            c.max_lon,
            metadata.cell_size_m,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite
            || c.min_lat >= c.max_lat
            || c.min_lon >= c.max_lon
            || c.min_lat < -89.0
            || c.max_lat > 89.0
            || c.min_lon < -180.0
            || c.max_lon > 180.0
        {
            return Err(malformed(format!("invalid coverage box {c}")));
        }
        if metadata.cell_size_m < 10.0 {
            return Err(malformed(format!(
                "cell size must be at least 10 m, got {}",
                metadata.cell_size_m
            )));
        }
        let grid = Grid::new(c, metadata.cell_size_m);
        if grid.nx > u32::from(u16::MAX) || grid.ny > u32::from(u16::MAX) {
            return Err(malformed("coverage too large for 16-bit cell indices"));
        }
        for (name, bins, expected) in [
            ("hour_of_week", &hour_of_week, HOURS_PER_WEEK),
            ("month_hour", &month_hour, MONTH_HOUR_BINS),
        ] {
            if bins.len() != expected {
                return Err(malformed(format!(
                    "{name} has {} bins, expected {expected}",
                    bins.len()
                )));
            }
            for (b, bin) in bins.iter().enumerate() {
                for cell in &bin.cells {
                    if u32::from(cell.cx) >= grid.nx || u32::from(cell.cy) >= grid.ny {
                        return Err(malformed(format!("{name}[{b}]: cell off the grid")));
                    }
                    if cell.heading_profile as usize >= heading_profiles.len() {
                        return Err(malformed(format!(
                            "{name}[{b}]: heading profile {} does not exist",
                            cell.heading_profile
                        )));
                    }
                    if !(cell.mean_vehicles.is_finite() && cell.mean_vehicles >= 0.0) {
                        return Err(malformed(format!(
                            "{name}[{b}]: negative or non-finite value"
                        )));
                    }
                }
            }
        }
        Ok(Self {
            metadata,
            grid,
            time_zone,
            heading_profiles,
            hour_of_week,
            month_hour,
        })
    }

    /// Serialises to the version-1 file format.
    pub fn to_bytes(&self) -> Result<Vec<u8>, TrafficError> {
        let payload = serde_json::to_vec(&Payload {
            heading_profiles: self.heading_profiles.clone(),
            hour_of_week: self.hour_of_week.clone(),
            month_hour: self.month_hour.clone(),
        })
        .map_err(|e| malformed(e.to_string()))?;
        let header = FileHeader {
            format_version: FORMAT_VERSION,
            metadata: self.metadata.clone(),
            heading_bins: HEADING_BINS,
            payload_bytes: payload.len() as u64,
            payload_fnv1a64: format!("{:016x}", fnv1a64(&payload)),
        };
        let mut out = Vec::with_capacity(payload.len() + 1024);
        out.extend_from_slice(MAGIC.as_bytes());
        out.push(b'\n');
        out.extend_from_slice(&serde_json::to_vec(&header).map_err(|e| malformed(e.to_string()))?);
        out.push(b'\n');
        out.extend_from_slice(&payload);
        Ok(out)
    }

    /// Parses the version-1 file format, checking magic, version, length and checksum.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, TrafficError> {
        let magic_end = bytes
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(TrafficError::BadMagic)?;
        if &bytes[..magic_end] != MAGIC.as_bytes() {
            return Err(TrafficError::BadMagic);
        }
        let rest = &bytes[magic_end + 1..];
        let header_end =
            rest.iter()
                .position(|&b| b == b'\n')
                .ok_or_else(|| TrafficError::Truncated {
                    detail: "the file ends inside the header line".into(),
                })?;
        let header_value: serde_json::Value = serde_json::from_slice(&rest[..header_end])
            .map_err(|e| malformed(format!("header is not JSON: {e}")))?;
        let version = header_value
            .get("format_version")
            .and_then(|v| v.as_u64())
            .ok_or_else(|| malformed("header has no format_version"))?;
        if version != u64::from(FORMAT_VERSION) {
            return Err(TrafficError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let header: FileHeader = serde_json::from_value(header_value)
            .map_err(|e| malformed(format!("bad header: {e}")))?;
        if header.heading_bins != HEADING_BINS {
            return Err(malformed(format!(
                "{} heading bins, this build understands {HEADING_BINS}",
                header.heading_bins
            )));
        }
        let payload = &rest[header_end + 1..];
        if payload.len() as u64 > header.payload_bytes {
            return Err(malformed(format!(
                "{} bytes after the payload of {} bytes that the header announces",
                payload.len() as u64 - header.payload_bytes,
                header.payload_bytes
            )));
        }
        if (payload.len() as u64) < header.payload_bytes {
            return Err(TrafficError::Truncated {
                detail: format!(
                    "payload of {} bytes, the header says {}",
                    payload.len(),
                    header.payload_bytes
                ),
            });
        }
        let found = format!("{:016x}", fnv1a64(payload));
        if found != header.payload_fnv1a64 {
            return Err(TrafficError::ChecksumMismatch {
                expected: header.payload_fnv1a64,
                found,
            });
        }
        let payload: Payload =
            serde_json::from_slice(payload).map_err(|e| malformed(format!("bad payload: {e}")))?;
        Self::new(
            header.metadata,
            payload.heading_profiles,
            payload.hour_of_week,
            payload.month_hour,
        )
    }

    /// Writes the file.
    pub fn write(&self, path: &Path) -> Result<(), TrafficError> {
        std::fs::write(path, self.to_bytes()?).map_err(|source| TrafficError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads a file written by [`TrafficDistribution::write`].
    pub fn read(path: &Path) -> Result<Self, TrafficError> {
        let bytes = std::fs::read(path).map_err(|source| TrafficError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }
}

/// Hour-of-week bin of a local time: `24·(ISO weekday − 1) + hour`.
pub fn hour_of_week_bin<T: chrono::TimeZone>(t: &chrono::DateTime<T>) -> usize {
    use chrono::{Datelike, Timelike};
    t.weekday().num_days_from_monday() as usize * 24 + t.hour() as usize
}

/// Month-hour bin of a local time: `24·(month − 1) + hour`.
pub fn month_hour_bin<T: chrono::TimeZone>(t: &chrono::DateTime<T>) -> usize {
    use chrono::{Datelike, Timelike};
    (t.month0() as usize) * 24 + t.hour() as usize
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TrafficDistribution {
        let coverage = BoundingBox {
            min_lat: 42.2197,
            min_lon: -83.8074,
            max_lat: 42.3279,
            max_lon: -83.6701,
        };
        let mut how = vec![TimeBin::default(); HOURS_PER_WEEK];
        how[3].days_observed = 4;
        how[3].cells.push(CellStats {
            cx: 2,
            cy: 5,
            mean_vehicles: 1.25,
            heading_profile: 0,
        });
        TrafficDistribution::new(
            Metadata {
                name: "t".into(),
                source: "unit test".into(),
                time_zone: "America/Detroit".into(),
                coverage,
                cell_size_m: 200.0,
                build: serde_json::json!({"k": 1}),
            },
            vec![(0..HEADING_BINS).map(|i| i as f64).collect()],
            how,
            vec![TimeBin::default(); MONTH_HOUR_BINS],
        )
        .unwrap()
    }

    #[test]
    fn round_trip_preserves_everything() {
        let d = sample();
        let back = TrafficDistribution::from_bytes(&d.to_bytes().unwrap()).unwrap();
        assert_eq!(back.metadata, d.metadata);
        assert_eq!(back.hour_of_week, d.hour_of_week);
        assert_eq!(back.heading_profiles, d.heading_profiles);
        assert_eq!(back.month_hour, d.month_hour);
    }

    #[test]
    fn corrupt_files_give_specific_errors() {
        let bytes = sample().to_bytes().unwrap();
        let mut bad_magic = bytes.clone();
        bad_magic[0] = b'X';
        assert!(matches!(
            TrafficDistribution::from_bytes(&bad_magic),
            Err(TrafficError::BadMagic)
        ));
        let truncated = &bytes[..bytes.len() - 7];
        assert!(matches!(
            TrafficDistribution::from_bytes(truncated),
            Err(TrafficError::Truncated { .. })
        ));
        // Flip one payload digit without changing the length.
        let mut flipped = bytes.clone();
        let pos = flipped.iter().rposition(|&b| b == b'5').unwrap();
        flipped[pos] = b'6';
        assert!(matches!(
            TrafficDistribution::from_bytes(&flipped),
            Err(TrafficError::ChecksumMismatch { .. })
        ));
        let text = String::from_utf8(bytes.clone()).unwrap();
        let v2 = text.replacen("\"format_version\":1", "\"format_version\":2", 1);
        assert!(matches!(
            TrafficDistribution::from_bytes(v2.as_bytes()),
            Err(TrafficError::UnsupportedVersion { found: 2, .. })
        ));
        assert!(matches!(
            TrafficDistribution::from_bytes(b""),
            Err(TrafficError::BadMagic)
        ));
        // Before: bytes after the payload were reported as "truncated".
        let mut trailing = bytes.clone();
        trailing.extend_from_slice(b"junk");
        match TrafficDistribution::from_bytes(&trailing) {
            Err(TrafficError::Malformed(message)) => {
                assert!(message.contains("4 bytes after the payload"), "{message}")
            }
            other => panic!("{other:?}"),
        }
        let header_cut = &bytes[..MAGIC.len() + 20];
        assert!(matches!(
            TrafficDistribution::from_bytes(header_cut),
            Err(TrafficError::Truncated { .. })
        ));
    }

    /// Earth-centred Cartesian coordinates on the WGS84 ellipsoid, metres.
    fn ecef(lat: f64, lon: f64) -> [f64; 3] {
        let (p, l) = (lat.to_radians(), lon.to_radians());
        let n = WGS84_A / (1.0 - WGS84_E2 * p.sin().powi(2)).sqrt();
        [
            n * p.cos() * l.cos(),
            n * p.cos() * l.sin(),
            n * (1.0 - WGS84_E2) * p.sin(),
        ]
    }

    fn chord(a: [f64; 3], b: [f64; 3]) -> f64 {
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    }

    #[test]
    fn grid_axes_match_ellipsoid_chords() {
        // Independent check: straight-line distances between points on the ellipsoid equal
        // the arc to < 1 mm at 12 km, so the plane's axes must match them to well under 1 m.
        let d = sample();
        let g = d.grid;
        let (e, n) = g.to_local(42.2197, -83.6701);
        assert!(n.abs() < 1e-9);
        let east_chord = chord(ecef(42.2197, -83.8074), ecef(42.2197, -83.6701));
        assert!((e - east_chord).abs() < 1.0, "{e} vs {east_chord}");
        let (e0, n1) = g.to_local(42.3279, -83.8074);
        assert!(e0.abs() < 1e-9);
        let north_chord = chord(ecef(42.2197, -83.8074), ecef(42.3279, -83.8074));
        assert!((n1 - north_chord).abs() < 1.0, "{n1} vs {north_chord}");
        let (lat, lon) = g.to_geodetic(e, 1234.0);
        let (e2, n2) = g.to_local(lat, lon);
        assert!((e2 - e).abs() < 1e-6 && (n2 - 1234.0).abs() < 1e-6);
        assert_eq!(g.nx, 57);
        assert_eq!(g.ny, 61);
    }
}
