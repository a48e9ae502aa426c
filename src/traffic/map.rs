//! The RMS field over a box, as in the paper's Fig. 9: one prediction per map cell.
//!
//! Map cells are squares of `cell_m` metres (default [`DEFAULT_MAP_CELL_M`]) on the
//! distribution's local plane, starting at the box's south-west corner; each is evaluated at
//! its centre. A cell is `observable` when it has an observable draw and at most half of its
//! draws are unobservable. This module computes the field only; `crate::render` draws it
//! (PNG) or encodes it (GeoJSON).

use super::cost::{
    admit, derived_n, map_cells, map_side, prediction_cost, RequestShape, VehicleCount, MAX_CELL_M,
};
use super::distribution::{BoundingBox, Grid, TimeBin};
use super::in_range::InRangeSums;
use super::predict::PredictParams;
use super::realised::Estimator;
use super::service::{AccuracyResult, AccuracyService, TimeBinInfo};
use super::QueryError;
use crate::cancel::CancelToken;

/// Default map cell side, metres.
pub const DEFAULT_MAP_CELL_M: f64 = 400.0;
/// Default draws per map cell (a map has hundreds of cells).
pub const DEFAULT_MAP_K: u32 = 64;
/// Default adaptive-K target of a map cell (coarser than a single query's 0.05: a map shows
/// a colour per cell).
pub const DEFAULT_MAP_TARGET_REL_STDERR: f64 = 0.1;
/// Default estimator of a map: the weighted posterior (`weighted`), as for `GET /accuracy`:
/// the error the estimator of `POST /cmm/estimate` makes, realised in every draw of every
/// cell. The whole coverage at 400 m takes a few seconds by day and up to about 20 s at
/// night, when cells of 3 to 50 vehicles take the adaptive cubature (README "Speed of a
/// prediction"); `estimator=linearized` gives the paper's eq. 24 in well under a second.
pub const DEFAULT_MAP_ESTIMATOR: Estimator = Estimator::Weighted;

/// The default parameters of a map cell: [`DEFAULT_MAP_K`] draws, [`DEFAULT_MAP_ESTIMATOR`]
/// and [`DEFAULT_MAP_TARGET_REL_STDERR`].
pub fn default_map_params() -> PredictParams {
    PredictParams {
        k: DEFAULT_MAP_K,
        estimator: DEFAULT_MAP_ESTIMATOR,
        target_rel_stderr: DEFAULT_MAP_TARGET_REL_STDERR,
        ..PredictParams::default()
    }
}

/// One map cell.
#[derive(Debug, Clone)]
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
#[derive(Debug, Clone)]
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
pub fn parse_bbox(text: &str) -> Result<BoundingBox, QueryError> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            QueryError::InvalidBbox(format!("{text:?}: expected minlon,minlat,maxlon,maxlat"))
        })?;
    let [min_lon, min_lat, max_lon, max_lat] = parts[..] else {
        return Err(QueryError::InvalidBbox(format!(
            "{text:?}: expected 4 numbers minlon,minlat,maxlon,maxlat"
        )));
    };
    for lat in [min_lat, max_lat] {
        if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
            return Err(QueryError::InvalidLatitude(lat));
        }
    }
    for lon in [min_lon, max_lon] {
        if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
            return Err(QueryError::InvalidLongitude(lon));
        }
    }
    if min_lat >= max_lat || min_lon >= max_lon {
        return Err(QueryError::InvalidBbox(format!(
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

/// The cells of a map: `cols × rows` squares of `cell_m` metres from the south-west corner
/// `(x0, y0)` of the box clipped to the coverage (local plane of the distribution's grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapGrid {
    pub cols: u32,
    pub rows: u32,
    pub cell_m: f64,
    /// East and north extent of the clipped box, metres.
    pub extent_m: (f64, f64),
    x0: f64,
    y0: f64,
}

impl MapGrid {
    /// Number of cells.
    pub fn cells(&self) -> u64 {
        u64::from(self.cols) * u64::from(self.rows)
    }
}

/// Validates `cell_m`, clips `bbox` to the coverage and counts the cells (at most the
/// service's `max_map_cells`). Cheap: no prediction.
pub fn map_grid(
    service: &AccuracyService,
    bbox: &BoundingBox,
    cell_m: f64,
) -> Result<MapGrid, QueryError> {
    if !(cell_m.is_finite() && (50.0..=MAX_CELL_M).contains(&cell_m)) {
        return Err(QueryError::InvalidParameter {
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
        return Err(QueryError::OutsideCoverage {
            lat: bbox.min_lat,
            lon: bbox.min_lon,
            coverage,
        });
    }
    let grid = &distribution.grid;
    let (x0, y0) = grid.to_local(clipped.min_lat, clipped.min_lon);
    let (x1, y1) = grid.to_local(clipped.max_lat, clipped.max_lon);
    let extent_m = (x1 - x0, y1 - y0);
    let cells = map_cells(extent_m, cell_m);
    let max_cells = service.limits().max_map_cells;
    if cells > max_cells {
        return Err(QueryError::BboxTooLarge {
            cells,
            limit: max_cells,
        });
    }
    Ok(MapGrid {
        cols: map_side(extent_m.0, cell_m) as u32,
        rows: map_side(extent_m.1, cell_m) as u32,
        cell_m,
        extent_m,
        x0,
        y0,
    })
}

/// Evaluates the map of `bbox` (clipped to coverage) in one time bin, on up to `threads`
/// threads. `cancel` is checked between cells (and between draws inside each cell).
#[allow(clippy::too_many_arguments)]
pub fn compute_map(
    service: &AccuracyService,
    table: &TimeBin,
    time_bin: Option<TimeBinInfo>,
    bbox: &BoundingBox,
    cell_m: f64,
    params: &PredictParams,
    threads: usize,
    cancel: &CancelToken,
) -> Result<AccuracyMap, QueryError> {
    let map = map_grid(service, bbox, cell_m)?;
    evaluate_map(service, table, time_bin, &map, params, threads, cancel)
}

/// Evaluates every cell of `map`.
#[allow(clippy::too_many_arguments)]
fn evaluate_map(
    service: &AccuracyService,
    table: &TimeBin,
    time_bin: Option<TimeBinInfo>,
    map: &MapGrid,
    params: &PredictParams,
    threads: usize,
    cancel: &CancelToken,
) -> Result<AccuracyMap, QueryError> {
    let distribution = service.distribution();
    let grid = &distribution.grid;
    let info = time_bin.clone().unwrap_or(TimeBinInfo {
        hour_of_week: 0,
        weekday: String::new(),
        local_hour: 0,
        time_zone: distribution.metadata.time_zone.clone(),
    });
    let MapGrid {
        cols,
        rows,
        cell_m,
        x0,
        y0,
        ..
    } = *map;
    let evaluate = |index: u32| -> Result<MapCell, QueryError> {
        let (col, row) = (index % cols, index / cols);
        let (sx, sy) = (x0 + f64::from(col) * cell_m, y0 + f64::from(row) * cell_m);
        let (min_lat, min_lon) = grid.to_geodetic(sx, sy);
        let (max_lat, max_lon) = grid.to_geodetic(sx + cell_m, sy + cell_m);
        let (clat, clon) = cell_centre(grid, map, index);
        let r: AccuracyResult =
            service.compute(table, clat, clon, None, params, info.clone(), 1, cancel)?;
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
    let cells = evaluate_parallel(cols * rows, threads, cancel, evaluate)?;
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
        cells,
        time_bin,
        distribution: distribution.metadata.name.clone(),
    })
}

/// Latitude and longitude of the centre of cell `index` (row-major from the south-west).
fn cell_centre(grid: &Grid, map: &MapGrid, index: u32) -> (f64, f64) {
    let (col, row) = (index % map.cols, index / map.cols);
    let (sx, sy) = (
        map.x0 + f64::from(col) * map.cell_m,
        map.y0 + f64::from(row) * map.cell_m,
    );
    grid.to_geodetic(sx + map.cell_m / 2.0, sy + map.cell_m / 2.0)
}

/// `evaluate(i)` for `i` in `0..total`, in index order, on up to `threads` threads
/// (interleaved, so expensive regions are shared). Stops at the first error or once `cancel`
/// is cancelled. A panic in a worker is resumed on the caller's thread, so it reaches the
/// pool as a panic (a logged 500), never as a client error.
pub fn evaluate_parallel<T, F>(
    total: u32,
    threads: usize,
    cancel: &CancelToken,
    evaluate: F,
) -> Result<Vec<T>, QueryError>
where
    T: Send,
    F: Fn(u32) -> Result<T, QueryError> + Sync,
{
    let threads = threads.clamp(1, 64) as u32;
    let failed = std::sync::atomic::AtomicBool::new(false);
    let worker = |t: u32| -> Result<Vec<(u32, T)>, QueryError> {
        let mut out = Vec::new();
        for i in (t..total).step_by(threads as usize) {
            if failed.load(std::sync::atomic::Ordering::Relaxed) {
                break;
            }
            cancel.check()?;
            match evaluate(i) {
                Ok(value) => out.push((i, value)),
                Err(err) => {
                    failed.store(true, std::sync::atomic::Ordering::Relaxed);
                    return Err(err);
                }
            }
        }
        Ok(out)
    };
    let results: Vec<Result<Vec<(u32, T)>, QueryError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (1..threads)
            .map(|t| {
                let worker = &worker;
                scope.spawn(move || worker(t))
            })
            .collect();
        let mut results = vec![worker(0)];
        for handle in handles {
            match handle.join() {
                Ok(result) => results.push(result),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        results
    });
    let mut all = Vec::with_capacity(total as usize);
    for result in results {
        all.extend(result?);
    }
    cancel.check()?;
    all.sort_by_key(|(i, _)| *i);
    Ok(all.into_iter().map(|(_, value)| value).collect())
}

/// A map request as the service receives it.
#[derive(Debug, Clone, PartialEq)]
pub struct MapQuery {
    /// RFC 3339 time with offset; picks the hour-of-week bin.
    pub time: String,
    /// Defaults to the whole coverage.
    pub bbox: Option<BoundingBox>,
    pub cell_m: f64,
    pub params: PredictParams,
}

/// A validated map query: its time bin, its cells and its admission cost.
#[derive(Debug, Clone, PartialEq)]
pub struct MapPlan {
    pub time_bin: TimeBinInfo,
    pub grid: MapGrid,
    /// Mean cost of one cell, vehicle-draws (for the hints of a refusal).
    pub per_cell: u64,
    /// Cost of the map: the sum over its cells of `K × draw_cost(N)` with each cell's own N
    /// (see [`super::cost`]).
    pub cost: u64,
    /// Each cell's N, in cell order.
    pub vehicles: Vec<u64>,
}

impl AccuracyService {
    /// Validates a map query and estimates its cost; no draw is made.
    pub fn plan_map(&self, query: &MapQuery) -> Result<MapPlan, QueryError> {
        let time_bin = self.time_bin(&query.time)?;
        query.params.validate(self.limits())?;
        let bbox = query.bbox.unwrap_or(self.distribution().metadata.coverage);
        let grid = map_grid(self, &bbox, query.cell_m)?;
        let table = &self.distribution().hour_of_week[usize::from(time_bin.hour_of_week)];
        let vehicles = self.cell_vehicles(table, &grid, &query.params);
        let cost = vehicles.iter().fold(0u64, |total, &n| {
            total.saturating_add(prediction_cost(&query.params, VehicleCount::Exact(n)))
        });
        Ok(MapPlan {
            time_bin,
            grid,
            per_cell: cost.div_ceil(grid.cells().max(1)),
            cost,
            vehicles,
        })
    }

    /// Each cell's N, in cell order, as its prediction will derive it: the expected equipped
    /// vehicles within range of the cell centre ([`super::in_range`]) over the penetration,
    /// capped at `max_n`. The centre goes through the same geodetic round trip as in
    /// [`evaluate_map`].
    fn cell_vehicles(&self, table: &TimeBin, map: &MapGrid, params: &PredictParams) -> Vec<u64> {
        let grid = &self.distribution().grid;
        let sums = InRangeSums::new(grid, table);
        (0..map.cols * map.rows)
            .map(|index| {
                let (lat, lon) = cell_centre(grid, map, index);
                let (east, north) = grid.to_local(lat, lon);
                let equipped = sums.equipped(east, north, params.radius_m);
                derived_n(equipped, params.penetration, self.limits().max_n).0
            })
            .collect()
    }

    /// Validates a map query, refuses it with [`QueryError::TooExpensive`] when its cost
    /// is over the budget, then evaluates it on the service's threads.
    pub fn map(&self, query: &MapQuery, cancel: &CancelToken) -> Result<AccuracyMap, QueryError> {
        let plan = self.plan_map(query)?;
        admit(
            RequestShape::Map {
                cells: plan.grid.cells(),
                cell_m: plan.grid.cell_m,
                extent_m: plan.grid.extent_m,
            },
            plan.cost,
            plan.per_cell,
            query.params.k,
            self.limits().max_cost,
        )?;
        let table = &self.distribution().hour_of_week[usize::from(plan.time_bin.hour_of_week)];
        evaluate_map(
            self,
            table,
            Some(plan.time_bin),
            &plan.grid,
            &query.params,
            self.threads(),
            cancel,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_worker_panic_is_a_panic_not_a_client_error() {
        // Before: the panicking worker's cells were dropped and the map answered
        // `invalid_parameter` "map computation failed" (a 400).
        for threads in [1, 3] {
            let outcome = std::panic::catch_unwind(|| {
                evaluate_parallel(40, threads, &CancelToken::never(), |i| {
                    if i == 37 {
                        panic!("cell 37 exploded");
                    }
                    Ok(i)
                })
            });
            let panic = outcome.expect_err("the panic must propagate");
            let text = panic.downcast_ref::<&str>().copied().unwrap_or_default();
            assert_eq!(text, "cell 37 exploded");
        }
    }

    #[test]
    fn evaluation_keeps_order_and_stops_when_cancelled() {
        let squares = evaluate_parallel(50, 4, &CancelToken::never(), |i| Ok(i * i)).unwrap();
        assert_eq!(squares, (0..50).map(|i| i * i).collect::<Vec<_>>());
        let cancel = CancelToken::new();
        let evaluated = std::sync::atomic::AtomicU32::new(0);
        let result = evaluate_parallel(1_000, 2, &cancel, |i| {
            evaluated.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if i == 10 {
                cancel.cancel();
            }
            Ok(i)
        });
        assert!(matches!(result, Err(QueryError::Cancelled)));
        assert!(evaluated.into_inner() < 20);
    }
}
