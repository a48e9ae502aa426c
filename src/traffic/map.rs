//! The RMS field over a box, as in the paper's Fig. 9: one prediction per map cell.
//!
//! Map cells are squares of `cell_m` metres (default [`DEFAULT_MAP_CELL_M`]) on the
//! distribution's local plane, starting at the box's south-west corner; each is evaluated at
//! its centre. A cell is `observable` when it has an observable draw and at most half of its
//! draws are unobservable. This module computes the field only; `crate::render` draws it
//! (PNG) or encodes it (GeoJSON).

use serde::Serialize;

use super::distribution::{BoundingBox, TimeBin};
use super::predict::PredictParams;
use super::service::{AccuracyResult, AccuracyService, TimeBinInfo};
use super::TrafficError;

/// Default map cell side, metres.
pub const DEFAULT_MAP_CELL_M: f64 = 400.0;
/// Default draws per map cell (a map has hundreds of cells).
pub const DEFAULT_MAP_K: u32 = 64;

/// One map cell.
#[derive(Debug, Clone, Serialize)]
pub struct MapCell {
    pub col: u32,
    pub row: u32,
    /// South-west and north-east corners, degrees.
    pub min_lat: f64,
    pub min_lon: f64,
    pub max_lat: f64,
    pub max_lon: f64,
    pub rms_m: Option<f64>,
    pub unobservable_fraction: f64,
    pub n_vehicles: u64,
    pub observable: bool,
}

/// A computed map: `cols × rows` cells, row 0 in the south, column 0 in the west.
#[derive(Debug, Clone, Serialize)]
pub struct AccuracyMap {
    pub cols: u32,
    pub rows: u32,
    /// Cell side, metres on the distribution's local plane.
    pub cell_m: f64,
    pub cap_m: f64,
    /// Extent of the cells, degrees: the south-west corner of the first cell to the
    /// north-east corner of the last (the requested box clipped to coverage, rounded up to
    /// whole cells).
    pub extent: BoundingBox,
    /// The prediction parameters of every cell.
    pub params: PredictParams,
    pub cells: Vec<MapCell>,
    pub time_bin: Option<TimeBinInfo>,
    pub distribution: String,
}

/// Parses `minlon,minlat,maxlon,maxlat`.
pub fn parse_bbox(text: &str) -> Result<BoundingBox, TrafficError> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            TrafficError::InvalidBbox(format!("{text:?}: expected minlon,minlat,maxlon,maxlat"))
        })?;
    let [min_lon, min_lat, max_lon, max_lat] = parts[..] else {
        return Err(TrafficError::InvalidBbox(format!(
            "{text:?}: expected 4 numbers minlon,minlat,maxlon,maxlat"
        )));
    };
    for lat in [min_lat, max_lat] {
        if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
            return Err(TrafficError::InvalidLatitude(lat));
        }
    }
    for lon in [min_lon, max_lon] {
        if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
            return Err(TrafficError::InvalidLongitude(lon));
        }
    }
    if min_lat >= max_lat || min_lon >= max_lon {
        return Err(TrafficError::InvalidBbox(format!(
            "{text:?}: min must be below max"
        )));
    }
    Ok(BoundingBox {
        min_lat,
        min_lon,
        max_lat,
        max_lon,
    })
}

/// Evaluates the map of `bbox` (clipped to coverage) in one time bin.
pub fn compute_map(
    service: &AccuracyService,
    table: &TimeBin,
    time_bin: Option<TimeBinInfo>,
    bbox: &BoundingBox,
    cell_m: f64,
    params: &PredictParams,
    threads: usize,
) -> Result<AccuracyMap, TrafficError> {
    if !(cell_m.is_finite() && (50.0..=10_000.0).contains(&cell_m)) {
        return Err(TrafficError::InvalidParameter {
            name: "cell_m",
            message: format!("must be in [50, 10000] m, got {cell_m}"),
        });
    }
    let distribution = service.distribution();
    let coverage = distribution.metadata.coverage;
    let clipped = BoundingBox {
        min_lat: bbox.min_lat.max(coverage.min_lat),
        min_lon: bbox.min_lon.max(coverage.min_lon),
        max_lat: bbox.max_lat.min(coverage.max_lat),
        max_lon: bbox.max_lon.min(coverage.max_lon),
    };
    if clipped.min_lat >= clipped.max_lat || clipped.min_lon >= clipped.max_lon {
        return Err(TrafficError::OutsideCoverage {
            lat: bbox.min_lat,
            lon: bbox.min_lon,
            coverage,
        });
    }
    let grid = &distribution.grid;
    let (x0, y0) = grid.to_local(clipped.min_lat, clipped.min_lon);
    let (x1, y1) = grid.to_local(clipped.max_lat, clipped.max_lon);
    let cols = ((x1 - x0) / cell_m).ceil().max(1.0) as u64;
    let rows = ((y1 - y0) / cell_m).ceil().max(1.0) as u64;
    let max_cells = service.limits().max_map_cells;
    if cols * rows > max_cells {
        return Err(TrafficError::BboxTooLarge {
            cells: cols * rows,
            limit: max_cells,
        });
    }
    let info = time_bin.clone().unwrap_or(TimeBinInfo {
        hour_of_week: 0,
        weekday: String::new(),
        local_hour: 0,
        time_zone: distribution.metadata.time_zone.clone(),
    });
    let (cols, rows) = (cols as u32, rows as u32);
    let evaluate = |index: u32| -> Result<MapCell, TrafficError> {
        let (col, row) = (index % cols, index / cols);
        let (sx, sy) = (x0 + f64::from(col) * cell_m, y0 + f64::from(row) * cell_m);
        let (min_lat, min_lon) = grid.to_geodetic(sx, sy);
        let (max_lat, max_lon) = grid.to_geodetic(sx + cell_m, sy + cell_m);
        let (clat, clon) = grid.to_geodetic(sx + cell_m / 2.0, sy + cell_m / 2.0);
        let r: AccuracyResult =
            service.compute(table, clat, clon, None, params, info.clone(), 1)?;
        let observable = r.rms_m.is_some() && r.unobservable_fraction <= 0.5;
        Ok(MapCell {
            col,
            row,
            min_lat,
            min_lon,
            max_lat,
            max_lon,
            rms_m: r.rms_m,
            unobservable_fraction: r.unobservable_fraction,
            n_vehicles: r.n_vehicles,
            observable,
        })
    };
    let total = cols * rows;
    let threads = threads.clamp(1, 64) as u32;
    let mut cells: Vec<Result<MapCell, TrafficError>> = Vec::with_capacity(total as usize);
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                let evaluate = &evaluate;
                scope.spawn(move || {
                    (0..total)
                        .filter(|i| i % threads == t)
                        .map(|i| (i, evaluate(i)))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        let mut all: Vec<(u32, Result<MapCell, TrafficError>)> = handles
            .into_iter()
            .flat_map(|h| h.join().unwrap_or_default())
            .collect();
        all.sort_by_key(|(i, _)| *i);
        cells = all.into_iter().map(|(_, c)| c).collect();
    });
    if cells.len() != total as usize {
        return Err(TrafficError::InvalidParameter {
            name: "bbox",
            message: "map computation failed".into(),
        });
    }
    let (min_lat, min_lon) = grid.to_geodetic(x0, y0);
    let (max_lat, max_lon) =
        grid.to_geodetic(x0 + f64::from(cols) * cell_m, y0 + f64::from(rows) * cell_m);
    Ok(AccuracyMap {
        cols,
        rows,
        cell_m,
        cap_m: params.cap_m,
        extent: BoundingBox {
            min_lat,
            min_lon,
            max_lat,
            max_lon,
        },
        params: *params,
        cells: cells.into_iter().collect::<Result<_, _>>()?,
        time_bin,
        distribution: distribution.metadata.name.clone(),
    })
}
