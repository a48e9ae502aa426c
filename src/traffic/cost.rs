//! Admission control for `/accuracy`: the cost of a request, estimated before it runs.
//!
//! **Unit: vehicle-draws.** One prediction makes K draws of N road angles and evaluates each
//! draw with the per-draw estimator (today eq. 24 with exact geometry, through
//! [`crate::estimator::linearized_error`]), whose cost grows about linearly in N (the exact
//! half-plane intersection is O(N log N); from N = 200 to 20 000 the time per vehicle-draw
//! grows by about 1.5×, measured through `GET /accuracy`, README "Reliability"). So
//!
//! ```text
//! cost = predictions × K × (fixed(estimator) + per_vehicle(estimator) × N_bound)
//! ```
//!
//! - `predictions`: 1 for `GET /accuracy`, the number of uncached queries of a batch, the
//!   number of cells of a map;
//! - `N_bound`: the query's `n` when given; otherwise an upper bound of the derived
//!   `N = round(E / penetration)` capped at `max_n`, where `E` is the expected number of
//!   equipped vehicles within range. The bound replaces the in-range sum by the sum over the
//!   whole time bin ([`bin_vehicle_bound`]), which costs one pass over the bin's cells instead
//!   of one neighbourhood per cell. It is loose by the share of the city's vehicles that lie
//!   within one radio range (the embedded city has 336 equipped vehicles present at its
//!   busiest hour, downtown has about 65 within range: about 5×);
//! - the per-draw cost is `fixed + per_vehicle × N` for the estimator the draws run
//!   ([`draw_cost_model`]): the linearised eq. 24 costs 1 per vehicle, the realised
//!   centroid about 2, the realised weighted posterior about 5 plus a fixed part.
//!
//! A request whose cost is over the budget (`serve --accuracy-max-cost`, default
//! [`DEFAULT_MAX_COST`]) is refused before any draw runs, with a message that says what would
//! fit (the largest `k`, the smallest `cell_m`, or the largest batch).

use super::distribution::TimeBin;
use super::predict::PredictParams;
use super::realised::Estimator;
use super::QueryError;

/// Default budget, vehicle-draws per request.
///
/// Chosen from measurement (README, "Reliability"): the largest default whole-coverage map of
/// the embedded distribution (400 m cells, K = 64, Monday 16:30) is priced at 6.4·10⁸, and the
/// same map with `N_bound` at `max_n` in every cell (the worst case of any distribution on the
/// paper's Ann Arbor box) at 899 × 64 × 20 000 = 1.15·10⁹; the budget admits both, and every
/// default query (K = 200: at most 4·10⁶). It refuses the hostile map of issue 10
/// (`penetration=1e-12&cell_m=100&k=5000`: 13 794 cells × 5 000 × 20 000 = 1.38·10¹²) by a
/// factor of about 1 000. The bound is loose (the real cost of the 16:30 map is about 20×
/// lower), so an admitted request is not guaranteed to finish within the request timeout:
/// the release build evaluates about 10⁷ vehicle-draws per second on 2 idle cores at N ≈ 200
/// and about 1.5× fewer at N = 20 000; the timeout and cancellation bound such requests.
pub const DEFAULT_MAX_COST: u64 = 1_200_000_000;

/// Cost of one draw of `estimator` with N vehicles, vehicle-draws: `fixed + per_vehicle × N`
/// ([`draw_cost_model`]).
///
/// Measured per draw with `realised::one_draw` on one thread, 64 draws each after one
/// warm-up draw (uniform headings, σ² = 0.5 m², w = 2 m, the release build, 2026-12-15, load
/// average 3.3): per draw at N = 3, 12, 50, 150, 300, 2 000, `linearized` 0.0012, 0.0010,
/// 0.0035, 0.010, 0.020, 0.134 ms; `centroid` 0.0013, 0.0021, 0.0081, 0.021, 0.037,
/// 0.224 ms; `weighted` 5.2, 2.1, 0.75, 0.27, 0.084, 0.54 ms. In units of one linearised
/// vehicle-draw in the same run (0.067 µs from N = 50 on): `linearized` 1 per vehicle;
/// `centroid` about 2 per vehicle (exact intersection plus the realised noise); `weighted`
/// 13 000, 25 000, 11 000, 4 000, 1 300 and 8 100 (4 per vehicle at N = 2 000, where the
/// expansion fast path runs; the fixed part is the adaptive cubature at N ≤ 12, where the
/// posterior is far from Gaussian). The model (`weighted` 30 000 + 5·N) is an upper bound of
/// those measurements at every N measured, with a margin of 1.2× at N = 12.
pub fn draw_cost_model(estimator: Estimator) -> (u64, u64) {
    match estimator {
        Estimator::Linearized => (0, 1),
        Estimator::Centroid => (20, 2),
        Estimator::Weighted => (30_000, 5),
    }
}

/// Cost of one draw with N = `n` vehicles, vehicle-draws (see [`draw_cost_model`]).
pub fn draw_cost(params: &PredictParams, n: u64) -> u64 {
    let (fixed, per_vehicle) = draw_cost_model(params.estimator);
    if n < 3 {
        return 1;
    }
    fixed.saturating_add(per_vehicle.saturating_mul(n))
}

/// `E_bin`: the expected equipped vehicles over the whole time bin, an upper bound of the
/// in-range sum of any location (every in-range cell is a cell of the bin).
pub fn bin_vehicle_bound(table: &TimeBin) -> f64 {
    table.cells.iter().map(|c| c.mean_vehicles.max(0.0)).sum()
}

/// `N_bound`: `n` when given, else `min(max_n, round(E_bin / penetration))`.
pub fn n_bound(table: &TimeBin, n: Option<u64>, penetration: f64, max_n: u64) -> u64 {
    match n {
        Some(n) => n,
        None => {
            let derived = (bin_vehicle_bound(table) / penetration).round();
            if derived.is_finite() && derived < max_n as f64 {
                derived as u64
            } else {
                max_n
            }
        }
    }
}

/// The cost of one prediction: `K × draw_cost(N_bound)`, vehicle-draws (K is the most
/// draws: the adaptive K may stop earlier, but admission prices the worst case).
pub fn prediction_cost(params: &PredictParams, n_bound: u64) -> u64 {
    u64::from(params.k).saturating_mul(draw_cost(params, n_bound))
}

/// What a request is, for the hint of [`QueryError::TooExpensive`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RequestShape {
    /// One `GET /accuracy` query.
    Single,
    /// A `POST /accuracy` batch of `queries` uncached queries.
    Batch { queries: u64 },
    /// A map of `cells` cells of side `cell_m` metres over a box of `extent_m` (east, north)
    /// metres.
    Map {
        cells: u64,
        cell_m: f64,
        extent_m: (f64, f64),
    },
}

/// Cells of a map of `extent_m` (east, north) metres at `cell_m`, rounded up to whole cells
/// as [`super::map::map_grid`] does.
pub fn map_cells(extent_m: (f64, f64), cell_m: f64) -> u64 {
    map_side(extent_m.0, cell_m).saturating_mul(map_side(extent_m.1, cell_m))
}

/// Cells along one side of `length` metres: `max(1, ceil(length / cell_m))`.
pub fn map_side(length: f64, cell_m: f64) -> u64 {
    (length / cell_m).ceil().max(1.0) as u64
}

/// Largest accepted map cell side, metres.
pub const MAX_CELL_M: f64 = 10_000.0;

/// Refuses `cost` over `budget` with [`QueryError::TooExpensive`], naming what would fit.
/// `per_prediction` is the cost of one prediction (for the hints).
pub fn admit(
    shape: RequestShape,
    cost: u64,
    per_prediction: u64,
    k: u32,
    budget: u64,
) -> Result<(), QueryError> {
    if cost <= budget {
        return Ok(());
    }
    let per_draw = (per_prediction / u64::from(k.max(1))).max(1);
    let fits = match shape {
        RequestShape::Single => {
            let k_max = budget / per_draw;
            if k_max >= 1 {
                format!("k <= {k_max} would fit")
            } else {
                format!(
                    "even k = 1 does not fit; give n <= {} or a larger penetration",
                    budget.max(1)
                )
            }
        }
        RequestShape::Batch { queries } => {
            let average = (cost / queries.max(1)).max(1);
            let fit = budget / average;
            if fit >= 1 {
                format!(
                    "split the batch: about {fit} of these {queries} queries fit in one request"
                )
            } else {
                "even one of these queries does not fit; lower their k".to_string()
            }
        }
        RequestShape::Map {
            cells,
            cell_m,
            extent_m,
        } => {
            let k_max = budget / per_draw.saturating_mul(cells.max(1));
            let fits_at = |c: f64| map_cells(extent_m, c).saturating_mul(per_prediction) <= budget;
            let mut options = Vec::new();
            if k_max >= 1 {
                options.push(format!("k <= {k_max}"));
            }
            // The smallest whole-metre cell side that fits (cells never grow with cell_m).
            if fits_at(MAX_CELL_M) {
                let (mut lo, mut hi) = (cell_m.ceil() as u64, MAX_CELL_M as u64);
                while lo < hi {
                    let mid = lo + (hi - lo) / 2;
                    if fits_at(mid as f64) {
                        hi = mid;
                    } else {
                        lo = mid + 1;
                    }
                }
                options.push(format!("cell_m >= {lo}"));
            }
            options.push("a smaller bbox".to_string());
            format!("{} would fit", options.join(", or "))
        }
    };
    Err(QueryError::TooExpensive { cost, budget, fits })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(k: u32) -> PredictParams {
        PredictParams {
            k,
            estimator: Estimator::Linearized,
            ..PredictParams::default()
        }
    }

    #[test]
    fn cost_is_k_times_n_and_saturates() {
        assert_eq!(prediction_cost(&params(200), 1_000), 200_000);
        assert_eq!(prediction_cost(&params(u32::MAX), u64::MAX), u64::MAX);
        let empty = TimeBin::default();
        assert_eq!(n_bound(&empty, Some(42), 0.03, 20_000), 42);
        assert_eq!(n_bound(&empty, None, 0.03, 20_000), 0);
        let weighted = PredictParams {
            estimator: Estimator::Weighted,
            ..params(10)
        };
        assert_eq!(prediction_cost(&weighted, 1_000), 10 * (30_000 + 5_000));
        assert_eq!(prediction_cost(&weighted, 2), 10);
    }

    #[test]
    fn the_hints_fit_the_budget() {
        let budget = 1_000_000;
        // A map of 4 km × 4 km at 400 m: 100 cells, K = 50, N = 1 000: 5e6, five times the
        // budget.
        let per = prediction_cost(&params(50), 1_000);
        let extent_m = (4_000.0, 4_000.0);
        assert_eq!(map_cells(extent_m, 400.0), 100);
        let err = admit(
            RequestShape::Map {
                cells: 100,
                cell_m: 400.0,
                extent_m,
            },
            100 * per,
            per,
            50,
            budget,
        )
        .unwrap_err();
        let text = err.to_string();
        // k <= 10: 100 × 10 × 1 000 = 1e6 fits. 20 cells fit: ceil(4000/c)² <= 20 needs
        // ceil(4000/c) <= 4, so c >= 1000 m exactly (999 m gives 5 × 5 = 25 cells).
        assert!(text.contains("k <= 10,"), "{text}");
        assert!(text.contains("cell_m >= 1000,"), "{text}");
        assert!(map_cells(extent_m, 999.0) * per > budget);
        assert_eq!(err.code(), "too_expensive");
        // At the budget exactly: admitted.
        admit(RequestShape::Single, budget, budget, 1, budget).unwrap();
        let single = admit(RequestShape::Single, 2 * budget, 2 * budget, 1000, budget)
            .unwrap_err()
            .to_string();
        assert!(single.contains("k <= 500 would fit"), "{single}");
        let batch = admit(
            RequestShape::Batch { queries: 40 },
            4 * budget,
            budget / 10,
            200,
            budget,
        )
        .unwrap_err()
        .to_string();
        assert!(batch.contains("about 10 of these 40 queries"), "{batch}");
    }
}
