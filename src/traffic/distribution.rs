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
//! # Observed distributions
//!
//! A distribution built from records (ingest, merge) also carries its [`Observation`]: the
//! UTC hours with at least one accepted record. The local dates of those hours give every
//! bin's `days_observed` ([`DaysObserved::of_hours`]), and each `mean_vehicles` is then a
//! whole vehicle count divided by its bin's days, and each heading histogram a whole record
//! count. [`TrafficDistribution::with_observation`] checks all three. The synthetic default
//! has no observation: its means and weights are real numbers.
//!
//! # File format
//!
//! See [`file`]: a magic line, a JSON header, a JSON payload and a checksum line that covers
//! all of them (format version 2).

use serde::{Deserialize, Serialize};

use super::DistributionError;
use crate::geodesy::{WGS84_A, WGS84_E2};

pub mod file;
mod observed;

pub use file::{fnv1a64, FORMAT_VERSION, MAGIC};
pub use observed::{
    hour_text, local_hour, DaysObserved, HourRanges, LocalHour, END_OBSERVABLE_HOUR,
    FIRST_OBSERVABLE_HOUR, UNIX_EPOCH_DAYS_FROM_CE,
};

/// Heading histogram bins (10° each).
pub const HEADING_BINS: usize = 36;
/// Hour-of-week bins.
pub const HOURS_PER_WEEK: usize = 168;
/// Month × hour-of-day bins.
pub const MONTH_HOUR_BINS: usize = 12 * 24;
/// Default cell side, metres.
pub const DEFAULT_CELL_SIZE_M: f64 = 200.0;

/// A latitude/longitude box, degrees (WGS84).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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

/// Longest distribution name accepted, in characters (it is echoed in every response and in
/// the `x-distribution` header).
pub const MAX_NAME_CHARS: usize = 200;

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

/// Where an observed distribution's records came from: one record per ingest run that went
/// into it (a merged file lists every ingest of every shard, flattened).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub name: String,
    pub source: String,
    /// The ingest's build parameters and counts.
    pub build: serde_json::Value,
    /// FNV-1a 64 (hex) of the file it was merged from, as its checksum line gives it.
    pub file_fnv1a64: Option<String>,
    /// First and last observed UTC hour (RFC 3339 of the hour's start).
    pub first_hour: Option<String>,
    pub last_hour: Option<String>,
    pub hours_observed: u64,
    pub days_observed: u32,
}

/// The observation behind a distribution built from records.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// UTC hours with at least one accepted record.
    pub utc_hours: HourRanges,
    /// The local dates of those hours, per bin.
    pub days: DaysObserved,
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
    /// The observed hours (ingested or merged data); `None` for a generated distribution.
    pub observation: Option<Observation>,
    /// The ingests merged into this distribution; empty when it is one ingest's own output
    /// (its metadata is then its provenance) or generated.
    pub provenance: Vec<Provenance>,
}

fn malformed(message: impl Into<String>) -> DistributionError {
    DistributionError::Malformed(message.into())
}

/// Whether `x` is a whole number (to the rounding of a quotient of integers below 2⁵⁰).
fn is_whole(x: f64) -> bool {
    (x - x.round()).abs() <= 1e-9 * x.abs().max(1.0)
}

impl TrafficDistribution {
    /// Validates and assembles a distribution (without an observation; see
    /// [`Self::with_observation`]).
    ///
    /// Checks: a name of 1 to [`MAX_NAME_CHARS`] characters without control characters; a
    /// known time zone; a finite coverage box within ±89° latitude and a cell of at least
    /// 10 m, with at most 65 535 cells a side; 168 and 288 bins; in every bin, cells on the
    /// grid in strictly increasing row-major order (so none twice), finite non-negative
    /// means, and no cell in a bin of 0 days; the same `days_observed` for the 24 hours of
    /// a weekday (of a month); heading profiles of 36 finite non-negative weights, each
    /// used by some cell.
    pub fn new(
        metadata: Metadata,
        heading_profiles: Vec<Vec<f64>>,
        hour_of_week: Vec<TimeBin>,
        month_hour: Vec<TimeBin>,
    ) -> Result<Self, DistributionError> {
        let chars = metadata.name.chars().count();
        if chars == 0 || chars > MAX_NAME_CHARS || metadata.name.chars().any(char::is_control) {
            return Err(malformed(format!(
                "the name must be 1 to {MAX_NAME_CHARS} characters without control characters, got {:?}",
                metadata.name
            )));
        }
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
        let mut used = vec![false; heading_profiles.len()];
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
                // A weekday's (a month's) 24 hours were observed on the same dates.
                let first_of_day = &bins[b - b % 24];
                if bin.days_observed != first_of_day.days_observed {
                    return Err(malformed(format!(
                        "{name}[{b}] has {} days observed but {name}[{}] of the same day has {}",
                        bin.days_observed,
                        b - b % 24,
                        first_of_day.days_observed
                    )));
                }
                if bin.days_observed == 0 && !bin.cells.is_empty() {
                    return Err(malformed(format!(
                        "{name}[{b}] has cells but no day observed"
                    )));
                }
                let mut previous: Option<(u16, u16)> = None;
                for cell in &bin.cells {
                    if u32::from(cell.cx) >= grid.nx || u32::from(cell.cy) >= grid.ny {
                        return Err(malformed(format!(
                            "{name}[{b}]: cell ({}, {}) is off the {} × {} grid",
                            cell.cx, cell.cy, grid.nx, grid.ny
                        )));
                    }
                    if previous.is_some_and(|p| p >= (cell.cy, cell.cx)) {
                        return Err(malformed(format!(
                            "{name}[{b}]: cell ({}, {}) is repeated or out of row-major order",
                            cell.cx, cell.cy
                        )));
                    }
                    previous = Some((cell.cy, cell.cx));
                    let Some(slot) = used.get_mut(cell.heading_profile as usize) else {
                        return Err(malformed(format!(
                            "{name}[{b}]: heading profile {} does not exist",
                            cell.heading_profile
                        )));
                    };
                    *slot = true;
                    if !(cell.mean_vehicles.is_finite() && cell.mean_vehicles >= 0.0) {
                        return Err(malformed(format!(
                            "{name}[{b}]: cell ({}, {}) has a negative or non-finite mean",
                            cell.cx, cell.cy
                        )));
                    }
                }
            }
        }
        if let Some(unused) = used.iter().position(|u| !u) {
            return Err(malformed(format!(
                "heading profile {unused} is not used by any cell"
            )));
        }
        Ok(Self {
            metadata,
            grid,
            time_zone,
            heading_profiles,
            hour_of_week,
            month_hour,
            observation: None,
            provenance: Vec::new(),
        })
    }

    /// Attaches the observed UTC hours and the provenance, checking that they agree with the
    /// tables: every bin's `days_observed` equals the observed local dates of its weekday
    /// (month), every `mean_vehicles × days_observed` is a whole count of at least 1 vehicle,
    /// and every heading weight is a whole record count.
    pub fn with_observation(
        mut self,
        utc_hours: HourRanges,
        provenance: Vec<Provenance>,
    ) -> Result<Self, DistributionError> {
        let days = DaysObserved::of_hours(&utc_hours, &self.time_zone)
            .ok_or_else(|| malformed("an observed hour is outside the calendar"))?;
        for (name, bins, expected) in [
            ("hour_of_week", &self.hour_of_week, &days.hour_of_week[..]),
            ("month_hour", &self.month_hour, &days.month_hour[..]),
        ] {
            for (b, (bin, &want)) in bins.iter().zip(expected).enumerate() {
                if bin.days_observed != want {
                    return Err(malformed(format!(
                        "{name}[{b}] says {} days observed, but the observed hours fall on {want} such local dates",
                        bin.days_observed
                    )));
                }
                for cell in &bin.cells {
                    let count = cell.mean_vehicles * f64::from(bin.days_observed);
                    if !is_whole(count) || count < 0.5 {
                        return Err(malformed(format!(
                            "{name}[{b}]: cell ({}, {}) has mean {} over {} days, which is not a whole number of vehicles (at least 1)",
                            cell.cx, cell.cy, cell.mean_vehicles, bin.days_observed
                        )));
                    }
                }
            }
        }
        if let Some(i) = self
            .heading_profiles
            .iter()
            .position(|p| !p.iter().all(|&w| is_whole(w)))
        {
            return Err(malformed(format!(
                "heading profile {i} of an observed distribution holds a weight that is not a whole record count"
            )));
        }
        self.observation = Some(Observation { utc_hours, days });
        self.provenance = provenance;
        Ok(self)
    }

    /// Local dates observed, if the distribution was built from records.
    pub fn days_observed(&self) -> Option<u32> {
        self.observation.as_ref().map(|o| o.days.days)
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
        // Monday observed on 4 dates (all 24 of its hours).
        how[..24].iter_mut().for_each(|bin| bin.days_observed = 4);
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
            Err(DistributionError::BadMagic)
        ));
        assert!(matches!(
            TrafficDistribution::from_bytes(b""),
            Err(DistributionError::BadMagic)
        ));
        // Cut anywhere after the magic line: truncated (or, cut inside the header, not JSON).
        for cut in [
            MAGIC.len() + 20,
            bytes.len() / 2,
            bytes.len() - 7,
            bytes.len() - 1,
        ] {
            let result = TrafficDistribution::from_bytes(&bytes[..cut]);
            assert!(
                matches!(
                    result,
                    Err(DistributionError::Truncated { .. }) | Err(DistributionError::Malformed(_))
                ),
                "cut at {cut}: {result:?}"
            );
        }
        // Flip one payload digit, and one header digit, without changing the length.
        for target in [b'5', b'3'] {
            let mut flipped = bytes.clone();
            let pos = flipped.iter().rposition(|&b| b == target).unwrap();
            flipped[pos] ^= 1;
            assert!(matches!(
                TrafficDistribution::from_bytes(&flipped),
                Err(DistributionError::ChecksumMismatch { .. })
            ));
        }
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
