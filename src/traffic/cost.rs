//! Admission control for `/accuracy`: the cost of a request, estimated before it runs.
//!
//! **Unit: vehicle-draws**, the time of one vehicle in one draw of the linearised eq. 24 with
//! exact geometry ([`crate::estimator::linearized_error`], about 0.07 µs in the release
//! build; from N = 200 to 20 000 the time per vehicle-draw grows by about 1.5×, measured
//! through `GET /accuracy`, README "Reliability"). One prediction makes at most K draws of N
//! road angles and evaluates each with the estimator it names. So
//!
//! ```text
//! cost = Σ over predictions of K × draw_cost(N)
//! ```
//!
//! - a prediction is one `GET /accuracy`, one uncached query of a batch, one cell of a map;
//! - `N`: a query's `n` when given. Otherwise a query or batch prices the bound
//!   `N_bound = min(max_n, round(E_bin / penetration))`, where `E_bin` sums the expected
//!   equipped vehicles over the whole time bin ([`bin_vehicle_bound`]) instead of those
//!   within range: one pass over the bin's cells instead of a neighbourhood. It is loose by
//!   the share of the city's vehicles that lie within one radio range (the embedded city has
//!   336 equipped vehicles present at its busiest hour, downtown has about 65 within range:
//!   about 5×), and it is priced with the most a draw can cost up to that N
//!   ([`draw_cost_up_to`]). A map prices each cell with its own N, the one its prediction
//!   will use ([`super::in_range`]: the same in-range sum, indexed once per map);
//! - the per-draw cost [`draw_cost`] depends on the estimator the draws run: the linearised
//!   eq. 24 costs 1 per vehicle, the realised centroid about 2, the realised weighted
//!   posterior 12 000 below 20 vehicles (the adaptive cubature), less from there, and 6 per
//!   vehicle from N = 400.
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
/// Chosen from measurement (README, "Reliability"): priced with each cell's own N, the
/// default whole-coverage map of the embedded distribution (400 m cells, K = 64, the
/// weighted posterior) costs at most 5.9·10⁸ (Saturday 02:30; night cells of 3 to 50
/// vehicles take the adaptive cubature) and 3.1·10⁸ in the morning rush, its eq. 24 twin
/// 3.6·10⁷, and the eq. 24 map with N at `max_n` in every cell (the worst case of any
/// distribution on the paper's Ann Arbor box) 899 × 64 × 20 000 = 1.15·10⁹; the budget
/// admits them, and every default query (K = 200: at most 200 × 60 000 with the weighted
/// bound at N = 10 000). It refuses the weighted map with N at `max_n` everywhere
/// (899 × 64 × 120 000 = 6.9·10⁹, minutes of CPU) and the hostile map of issue 10
/// (`penetration=1e-12&cell_m=100&k=5000`: 13 794 cells × 5 000 × 20 000 = 1.38·10¹² with
/// eq. 24, six times that weighted) by a factor of 1 000 or more. An admitted request is not
/// guaranteed to finish within the request timeout: the release build evaluates about 10⁷
/// vehicle-draws per second on 2 idle cores at N ≈ 200 and about 1.5× fewer at
/// N = 20 000; the timeout and cancellation bound such requests.
pub const DEFAULT_MAX_COST: u64 = 1_200_000_000;

/// Cost of one draw of `estimator` with exactly N = `n` vehicles, vehicle-draws.
///
/// - `linearized`: N (the unit);
/// - `centroid`: 20 + 2N (exact intersection plus the realised noise);
/// - `weighted`: by ranges of N ([`WEIGHTED_DRAW_COST`]), then 6N from N = 400. Below about
///   20 vehicles the posterior is a soft polygon, far from Gaussian, and takes the adaptive
///   cubature (about 10 000 evaluations at the draws' tolerances,
///   [`crate::estimator::weighted::Tolerances::PREDICTION`]); up to about 50 it often does;
///   from 50 to about 300 the Gauss–Hermite ladder or the expansion with many sharp
///   vehicles; beyond, the expansion fast path.
///
/// Measured with `cargo bench --bench prediction` (`realised::one_draw` on one thread, 64
/// draws each after one warm-up draw, uniform headings, σ² = 0.5 m², w = 2 m, the release
/// build, 2026-12-22, load average 1.0 rising to 2.5), in units of one linearised
/// vehicle-draw of the same run (0.099 µs, the mean from N = 50 on): `weighted` 5 700 to
/// 9 600 from N = 3 to 12, 3 100 to 3 600 at 20 and 30, 1 100 to 1 300 at 50 and 64, 1 500
/// to 3 200 from 80 to 200, 1 000 at 250 and 300, 1 900 at 600, 5 200 at 1 300, 7 800 at
/// 2 000 and 20 600 at 5 000 (4.1 per vehicle); `centroid` 15 to 39 up to N = 20, then 2 to 3
/// per vehicle. Every range's cost is an upper bound of its measurements with a margin of at
/// least 1.25× (README "Speed of a prediction" has the table). The model holds for the
/// default σ and w; with a much smaller σ a weighted draw at large N can cost far more,
/// which the request timeout bounds.
pub fn draw_cost(params: &PredictParams, n: u64) -> u64 {
    if n < 3 {
        return 1;
    }
    match params.estimator {
        Estimator::Linearized => n,
        Estimator::Centroid => 20u64.saturating_add(n.saturating_mul(2)),
        Estimator::Weighted => WEIGHTED_DRAW_COST
            .iter()
            .find(|(below, _)| n < *below)
            .map(|(_, cost)| *cost)
            .unwrap_or_else(|| n.saturating_mul(WEIGHTED_PER_VEHICLE)),
    }
}

/// The weighted draw's cost by range of N: `(N below, cost)`, vehicle-draws.
pub const WEIGHTED_DRAW_COST: [(u64, u64); 4] =
    [(20, 12_000), (48, 6_000), (80, 2_500), (400, 5_000)];
/// The weighted draw's cost per vehicle from N = 400, vehicle-draws.
pub const WEIGHTED_PER_VEHICLE: u64 = 6;

/// The most one draw can cost with at most `n_bound` vehicles (the draw cost is not
/// monotone in N for `weighted`): `max over 3 ≤ N ≤ n_bound of draw_cost(N)`.
pub fn draw_cost_up_to(params: &PredictParams, n_bound: u64) -> u64 {
    match params.estimator {
        Estimator::Weighted if n_bound >= 3 => {
            let largest_fixed = WEIGHTED_DRAW_COST
                .iter()
                .map(|(_, cost)| *cost)
                .max()
                .unwrap_or(0);
            largest_fixed.max(draw_cost(params, n_bound))
        }
        _ => draw_cost(params, n_bound),
    }
}

/// How many vehicles a prediction draws with: known exactly (the query's `n`, or a map
/// cell's own count) or only bounded (derived from the whole time bin).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VehicleCount {
    Exact(u64),
    AtMost(u64),
}

/// `E_bin`: the expected equipped vehicles over the whole time bin, an upper bound of the
/// in-range sum of any location (every in-range cell is a cell of the bin).
pub fn bin_vehicle_bound(table: &TimeBin) -> f64 {
    table.cells.iter().map(|c| c.mean_vehicles.max(0.0)).sum()
}

/// `N_bound`: exactly `n` when given, else at most `min(max_n, round(E_bin / penetration))`.
pub fn n_bound(table: &TimeBin, n: Option<u64>, penetration: f64, max_n: u64) -> VehicleCount {
    match n {
        Some(n) => VehicleCount::Exact(n),
        None => VehicleCount::AtMost(derived_n(bin_vehicle_bound(table), penetration, max_n).0),
    }
}

/// `min(max_n, round(equipped / penetration))`, the N a prediction derives from the expected
/// equipped vehicles in range, and whether `max_n` capped it (used by
/// [`super::AccuracyService`] for every prediction and by admission for its prices, so the
/// two cannot disagree).
pub fn derived_n(equipped: f64, penetration: f64, max_n: u64) -> (u64, bool) {
    let derived = (equipped / penetration).round();
    if derived.is_finite() && derived <= max_n as f64 {
        (derived as u64, false)
    } else {
        (max_n, true)
    }
}

/// The cost of one prediction: `K × draw_cost(N)` for an exact N, `K × draw_cost_up_to(N)`
/// for a bound, vehicle-draws (K is the most draws: the adaptive K may stop earlier, but
/// admission prices the worst case).
pub fn prediction_cost(params: &PredictParams, count: VehicleCount) -> u64 {
    let per_draw = match count {
        VehicleCount::Exact(n) => draw_cost(params, n),
        VehicleCount::AtMost(n) => draw_cost_up_to(params, n),
    };
    u64::from(params.k).saturating_mul(per_draw)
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
        use VehicleCount::{AtMost, Exact};
        assert_eq!(prediction_cost(&params(200), Exact(1_000)), 200_000);
        assert_eq!(prediction_cost(&params(200), AtMost(1_000)), 200_000);
        assert_eq!(
            prediction_cost(&params(u32::MAX), Exact(u64::MAX)),
            u64::MAX
        );
        let empty = TimeBin::default();
        assert_eq!(n_bound(&empty, Some(42), 0.03, 20_000), Exact(42));
        assert_eq!(n_bound(&empty, None, 0.03, 20_000), AtMost(0));
        assert_eq!(derived_n(1e9, 0.03, 20_000), (20_000, true));
        assert_eq!(derived_n(600.0, 0.03, 20_000), (20_000, false));
        assert_eq!(derived_n(3.0, 0.03, 20_000), (100, false));
        let weighted = PredictParams {
            estimator: Estimator::Weighted,
            ..params(10)
        };
        // By range: the adaptive cubature below 20 vehicles costs more than 6 per vehicle up
        // to N = 2 000, and a bound prices the dearest N below it.
        assert_eq!(prediction_cost(&weighted, Exact(12)), 10 * 12_000);
        assert_eq!(prediction_cost(&weighted, Exact(30)), 10 * 6_000);
        assert_eq!(prediction_cost(&weighted, Exact(60)), 10 * 2_500);
        assert_eq!(prediction_cost(&weighted, Exact(200)), 10 * 5_000);
        assert_eq!(prediction_cost(&weighted, Exact(1_000)), 10 * 6_000);
        assert_eq!(prediction_cost(&weighted, AtMost(1_000)), 10 * 12_000);
        assert_eq!(prediction_cost(&weighted, AtMost(10_000)), 10 * 60_000);
        assert_eq!(prediction_cost(&weighted, Exact(2)), 10);
        assert_eq!(prediction_cost(&weighted, AtMost(2)), 10);
        // The bound is the largest exact cost up to it, at every N.
        for bound in 0..400 {
            let most = (0..=bound).map(|n| draw_cost(&weighted, n)).max().unwrap();
            assert_eq!(draw_cost_up_to(&weighted, bound), most, "N ≤ {bound}");
        }
    }

    #[test]
    fn the_hints_fit_the_budget() {
        let budget = 1_000_000;
        // A map of 4 km × 4 km at 400 m: 100 cells, K = 50, N = 1 000: 5e6, five times the
        // budget.
        let per = prediction_cost(&params(50), VehicleCount::Exact(1_000));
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
