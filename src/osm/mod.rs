//! Road configuration from OpenStreetMap (issue 13): traffic distributions for any city with
//! an OSM extract, in the format of [`crate::traffic::distribution`], so that
//! `serve --traffic roads.ctd` answers `/accuracy` from them as it does from BSM data.
//!
//! - [`tags`]: which ways are roads, their directions of travel, class weights and lane widths.
//! - [`xml`] and [`pbf`]: readers for `.osm` (quick-xml) and `.osm.pbf` (a hand-written
//!   protobuf scan over [`protobuf`], blobs decoded in parallel).
//! - [`network`]: the node table and drivable ways they produce.
//! - [`raster`]: way segmentation into the cells' heading histograms.
//! - [`build`]: the distribution, with presence from a road-class model or from a BSM-built
//!   distribution.
//!
//! [`ingest`] runs all of it on one file.
//!
//! **Half-width.** `width`/`lanes` are read ([`tags`]) and the length-weighted mean half-width
//! and the tagged share are recorded in the file header, but `/accuracy` keeps using the
//! query's `half_width_m` (default the paper's 2 m): the version-1 format has no per-cell
//! half-width, and the predictor draws every vehicle with one `w`. Carrying it would take an
//! optional `half_width_m` per [`crate::traffic::distribution::CellStats`] (or per heading
//! profile) and draws that pick each vehicle's `w` with its heading, evaluated with per-vehicle
//! widths (`estimator::linearized_error_for` already takes them).

pub mod build;
pub mod network;
pub mod pbf;
mod pbf_block;
mod pbf_osmpbf;
pub mod protobuf;
pub mod raster;
pub mod tags;
pub mod xml;

use std::io::BufReader;
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::cancel::{CancelToken, Cancelled};
use crate::traffic::distribution::file::product::ProductPresence;
use crate::traffic::distribution::{Grid, Metadata, TrafficDistribution};
use crate::traffic::{BoundingBox, DistributionError};
pub use network::{OsmFormat, RoadNetwork};
pub use raster::CellRoads;
pub use tags::{ClassWeights, RoadClass};

/// Errors of the OSM layer. Each variant has a stable [`OsmError::code`].
#[derive(Debug, thiserror::Error)]
pub enum OsmError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: malformed OSM XML at byte {position}: {message}")]
    Xml {
        path: String,
        position: u64,
        message: String,
    },
    #[error("{path}: malformed OSM PBF: {message}")]
    Pbf { path: String, message: String },
    #[error("the PBF file requires the feature {0:?}, which this reader does not implement")]
    UnsupportedPbfFeature(String),
    #[error("{0}: the file is empty")]
    EmptyInput(String),
    #[error("no drivable road lies inside the coverage")]
    NoRoads,
    #[error(
        "the grid would have {cells} cells; use a smaller --bbox or a larger --cell-m (limit {limit})"
    )]
    GridTooLarge { cells: u64, limit: u64 },
    #[error("the distribution would hold {entries} (cell, hour) entries, more than {limit}; use a smaller --bbox or a larger --cell-m")]
    OutputTooLarge { entries: u64, limit: u64 },
    #[error("{0}")]
    InvalidConfig(String),
    #[error(transparent)]
    Traffic(#[from] DistributionError),
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

impl OsmError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            OsmError::Io { .. } => "io_error",
            OsmError::Xml { .. } => "malformed_osm_xml",
            OsmError::Pbf { .. } => "malformed_osm_pbf",
            OsmError::UnsupportedPbfFeature(_) => "unsupported_pbf_feature",
            OsmError::EmptyInput(_) => "empty_input",
            OsmError::NoRoads => "no_roads",
            OsmError::GridTooLarge { .. } => "grid_too_large",
            OsmError::OutputTooLarge { .. } => "output_too_large",
            OsmError::InvalidConfig(_) => "invalid_config",
            OsmError::Traffic(e) => e.code(),
            OsmError::Cancelled(_) => "cancelled",
        }
    }
}

/// Most grid cells (`nx · ny`) a coverage may span.
pub const MAX_GRID_CELLS: u64 = 50_000_000;

/// Where presence (expected vehicles per cell and hour) comes from.
#[derive(Debug, Clone, Copy)]
pub enum Presence<'a> {
    /// Road-class volumes × the fitted hour-of-week profile ([`build::build_model`]).
    Model { penetration: f64 },
    /// A BSM-built distribution; its grid and time zone are used ([`build::build_with_presence`]).
    From {
        distribution: &'a TrafficDistribution,
        /// How to name it in the header (usually its path).
        label: &'a str,
    },
}

/// Settings of one OSM ingest.
#[derive(Debug, Clone)]
pub struct OsmIngestConfig {
    /// Name recorded in the file and echoed by `/accuracy`.
    pub name: String,
    /// Coverage box; `None`: the file's bounds, else the roads' extent. Ignored with
    /// [`Presence::From`].
    pub coverage: Option<BoundingBox>,
    /// IANA time zone of the bins (ignored with [`Presence::From`]).
    pub time_zone: String,
    /// Cell side, metres (ignored with [`Presence::From`]).
    pub cell_size_m: f64,
    /// Worker threads (0 = all cores).
    pub threads: usize,
    pub weights: ClassWeights,
}

/// Time per phase, seconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct OsmPhases {
    pub read_s: f64,
    pub segment_s: f64,
    pub build_s: f64,
}

/// The result of [`ingest`].
#[derive(Debug, Clone)]
pub struct OsmIngestOutcome {
    pub distribution: TrafficDistribution,
    /// With the presence model: its factors, for the compact file
    /// ([`OsmIngestOutcome::write`]).
    pub product: Option<ProductPresence>,
    /// The roads per cell, for analysis.
    pub roads: CellRoads,
    pub format: OsmFormat,
    pub read_counts: network::ReadCounts,
    pub bytes: u64,
    pub phases: OsmPhases,
}

impl OsmIngestOutcome {
    /// Writes the distribution file: format version 3 (the product of cell volumes and
    /// hour shares) with the presence model, else version 2.
    pub fn write(&self, path: &Path) -> Result<(), DistributionError> {
        match &self.product {
            Some(product) => self.distribution.write_product(path, product),
            None => self.distribution.write(path),
        }
    }

    /// The bytes [`OsmIngestOutcome::write`] writes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, DistributionError> {
        match &self.product {
            Some(product) => self.distribution.to_bytes_product(product),
            None => self.distribution.to_bytes(),
        }
    }
}

/// Reads an OSM file, XML or PBF by its first byte (`<` after optional whitespace and BOM is
/// XML).
pub fn read_network(
    path: &Path,
    weights: &ClassWeights,
    threads: usize,
    cancel: &CancelToken,
) -> Result<RoadNetwork, OsmError> {
    let label = path.display().to_string();
    let io = |source| OsmError::Io {
        path: label.clone(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let mut reader = BufReader::with_capacity(1 << 20, file);
    let head = {
        use std::io::BufRead;
        reader.fill_buf().map_err(io)?.to_vec()
    };
    let first = head
        .strip_prefix(b"\xEF\xBB\xBF".as_slice())
        .unwrap_or(&head)
        .iter()
        .find(|b| !b.is_ascii_whitespace());
    let threads = if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    };
    match first {
        None => Err(OsmError::EmptyInput(label)),
        Some(b'<') => xml::read_xml(reader, &label, weights, cancel),
        Some(_) => pbf::read_pbf(reader, &label, weights, threads, cancel),
    }
}

/// The grid of a coverage, refused when larger than [`MAX_GRID_CELLS`].
pub fn grid_for(coverage: &BoundingBox, cell_size_m: f64) -> Result<Grid, OsmError> {
    if !(cell_size_m.is_finite() && cell_size_m >= 10.0) {
        return Err(OsmError::InvalidConfig(format!(
            "cell size must be at least 10 m, got {cell_size_m}"
        )));
    }
    let grid = Grid::new(coverage, cell_size_m);
    let cells = u64::from(grid.nx) * u64::from(grid.ny);
    if cells > MAX_GRID_CELLS || grid.nx > u32::from(u16::MAX) || grid.ny > u32::from(u16::MAX) {
        return Err(OsmError::GridTooLarge {
            cells,
            limit: MAX_GRID_CELLS,
        });
    }
    Ok(grid)
}

/// `b` grown by `margin_m` metres on every side (so that a road extent that is a line still
/// spans cells).
fn pad(b: BoundingBox, margin_m: f64) -> BoundingBox {
    let dlat = margin_m / 111_000.0;
    let dlon = margin_m
        / (111_000.0
            * b.max_lat
                .abs()
                .max(b.min_lat.abs())
                .to_radians()
                .cos()
                .max(0.01));
    BoundingBox {
        min_lat: (b.min_lat - dlat).max(-89.0),
        max_lat: (b.max_lat + dlat).min(89.0),
        min_lon: (b.min_lon - dlon).max(-180.0),
        max_lon: (b.max_lon + dlon).min(180.0),
    }
}

/// Reads `path`, segments its roads and builds the distribution. Without a coverage and
/// without bounds in the file, the coverage is the roads' extent grown by one cell.
pub fn ingest(
    path: &Path,
    config: &OsmIngestConfig,
    presence: Presence<'_>,
    cancel: &CancelToken,
) -> Result<OsmIngestOutcome, OsmError> {
    let started = Instant::now();
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let network = read_network(path, &config.weights, config.threads, cancel)?;
    let read_s = started.elapsed().as_secs_f64();
    let (coverage, cell_size_m, time_zone) = match presence {
        Presence::From { distribution, .. } => (
            distribution.metadata.coverage,
            distribution.metadata.cell_size_m,
            distribution.metadata.time_zone.clone(),
        ),
        Presence::Model { .. } => (
            config
                .coverage
                .or(network.bounds)
                .or_else(|| network.road_extent().map(|b| pad(b, config.cell_size_m)))
                .ok_or(OsmError::NoRoads)?,
            config.cell_size_m,
            config.time_zone.clone(),
        ),
    };
    let grid = grid_for(&coverage, cell_size_m)?;
    cancel.check()?;
    let threads = if config.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        config.threads
    };
    let roads = raster::rasterise(&network, &grid, threads);
    if roads.cells.is_empty() {
        return Err(OsmError::NoRoads);
    }
    let segment_s = started.elapsed().as_secs_f64() - read_s;
    cancel.check()?;
    let file_name = path.file_name().map_or_else(
        || path.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
    let osm_build = serde_json::json!({
        "input": file_name,
        "format": network.format,
        "bytes": bytes,
        "heading_weight": "vehicle-metres per day: length x daily vehicles per direction of travel",
        "class_weights": config.weights.to_json(),
        "class_weights_source": "BTS National Transportation Statistics 2000, table 1-30M: urban VKT per lane-km (1998) / 365; service = local / 4 (assumption)",
        "read": network.counts,
        "segments": roads.counts,
        "half_width": {
            "default_m": tags::DEFAULT_HALF_WIDTH_M,
            "length_weighted_mean_m": roads.counts.mean_half_width_m(),
            "width_tagged_length_share": roads.counts.width_tagged_mm as f64
                / roads.counts.length_in_grid_mm.iter().sum::<u64>().max(1) as f64,
            "used_by_accuracy": false,
        },
    });
    let osm_source = format!("OpenStreetMap {file_name} (© OpenStreetMap contributors, ODbL 1.0)");
    let (source, presence_build) = match presence {
        Presence::Model { penetration } => (
            format!("{osm_source}; presence from the road-class model"),
            serde_json::json!({
                "model": "equipped = penetration x vehicle-metres per day x 7 shape(h)/sum(shape) / (pi cell / 4)",
                "profile": "traffic::synthetic::hour_of_week_shape (fitted to bsmp1-trip-starts-2013-04)",
                "penetration": penetration,
                "mean_chord_m": build::mean_chord_m(cell_size_m),
                "month_factors": "none (1.0)",
            }),
        ),
        Presence::From {
            distribution,
            label,
        } => (
            format!(
                "{osm_source} (headings); presence from {} ({})",
                distribution.metadata.name, distribution.metadata.source
            ),
            serde_json::json!({
                "from": label,
                "name": distribution.metadata.name,
                "source": distribution.metadata.source,
            }),
        ),
    };
    let metadata = Metadata {
        name: config.name.clone(),
        source,
        time_zone,
        coverage,
        cell_size_m,
        build: serde_json::json!({"osm": osm_build, "presence": presence_build}),
    };
    let (distribution, product) = match presence {
        Presence::Model { penetration } => {
            let (d, p) = build::build_model(&roads, metadata, penetration, threads)?;
            (d, Some(p))
        }
        Presence::From { distribution, .. } => (
            build::build_with_presence(&roads, distribution, metadata)?,
            None,
        ),
    };
    let build_s = started.elapsed().as_secs_f64() - read_s - segment_s;
    Ok(OsmIngestOutcome {
        distribution,
        product,
        roads,
        format: network.format,
        read_counts: network.counts,
        bytes,
        phases: OsmPhases {
            read_s,
            segment_s,
            build_s,
        },
    })
}
