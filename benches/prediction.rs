//! What a prediction costs: one realised draw per estimator and N, and whole-coverage maps.
//!
//! 1. **Per draw** (`traffic::realised::one_draw` on one thread, 64 draws after one warm-up,
//!    uniform headings, the default σ² = 0.5 m² and w = 2 m) for N = 3 to 5 000, each
//!    estimator, in milliseconds and in units of one linearised vehicle-draw of the same run
//!    (the mean time per vehicle of `linearized` from N = 50 on). These calibrate the cost
//!    model of admission control (`traffic::cost::draw_cost`), whose value is printed beside
//!    the measurement: every measured cost should be under it.
//! 2. **Whole-coverage maps** of the embedded distribution at 400 m, Monday 08:30 (and the
//!    weighted one at 03:30 with `--night`), with the service's threads and default map
//!    parameters, the budget lifted. The ratio is to the `linearized` map of the same run.
//!
//! 3. With `--sigma`, the weighted draw for σ = 0.71 down to 0.3 m (w = 2 m) and N = 50 to
//!    2 000, 8 draws each: below about σ = 0.6 m the posterior turns flat-topped at some N
//!    and every draw takes the adaptive cubature (the cost model holds for the default σ).
//!
//! `cargo bench --bench prediction` (add `-- --night` for the night map, about a minute, and
//! `-- --sigma` for the sweep over σ, about a minute).

use std::time::Instant;

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::traffic::cost::draw_cost;
use cmm_accuracy::traffic::distribution::HEADING_BINS;
use cmm_accuracy::traffic::map::{default_map_params, MapQuery, DEFAULT_MAP_CELL_M};
use cmm_accuracy::traffic::predict::{draw_seed, PredictParams};
use cmm_accuracy::traffic::realised::{heading_cdf, one_draw, Estimator};
use cmm_accuracy::traffic::AccuracyService;

const COUNTS: [usize; 19] = [
    3, 5, 8, 12, 20, 30, 50, 64, 80, 100, 130, 160, 200, 250, 300, 600, 1300, 2000, 5000,
];
const DRAWS: u64 = 64;

/// Mean milliseconds of one draw of `estimator` with N vehicles.
fn per_draw_ms(estimator: Estimator, n: usize) -> f64 {
    let cdf = heading_cdf(&[1.0 / HEADING_BINS as f64; HEADING_BINS]);
    let params = PredictParams {
        estimator,
        ..PredictParams::default()
    };
    let mut normals = Vec::new();
    let never = CancelToken::never();
    std::hint::black_box(one_draw(
        &cdf,
        n,
        &params,
        draw_seed(7, 999),
        &mut normals,
        &never,
    ));
    let start = Instant::now();
    for k in 0..DRAWS {
        std::hint::black_box(one_draw(
            &cdf,
            n,
            &params,
            draw_seed(7, k),
            &mut normals,
            &never,
        ));
    }
    start.elapsed().as_secs_f64() * 1e3 / DRAWS as f64
}

/// Mean milliseconds of one weighted draw with N vehicles and noise σ (metres), 8 draws.
fn weighted_ms(n: usize, sigma_m: f64) -> f64 {
    let cdf = heading_cdf(&[1.0 / HEADING_BINS as f64; HEADING_BINS]);
    let params = PredictParams {
        estimator: Estimator::Weighted,
        sigma2_m2: sigma_m * sigma_m,
        ..PredictParams::default()
    };
    let mut normals = Vec::new();
    let never = CancelToken::never();
    let start = Instant::now();
    for k in 0..8 {
        std::hint::black_box(one_draw(
            &cdf,
            n,
            &params,
            draw_seed(3, k),
            &mut normals,
            &never,
        ));
    }
    start.elapsed().as_secs_f64() * 1e3 / 8.0
}

fn main() {
    let night = std::env::args().any(|a| a == "--night");
    if std::env::args().any(|a| a == "--sigma") {
        println!("weighted draw, ms (w = 2 m, 8 draws each):");
        for sigma in [0.71, 0.6, 0.5, 0.45, 0.4, 0.3] {
            let row: Vec<String> = [50, 100, 300, 1000, 2000]
                .iter()
                .map(|&n| format!("N {n}: {:7.2}", weighted_ms(n, sigma)))
                .collect();
            println!("  sigma {sigma:4} m | {}", row.join(" | "));
        }
        return;
    }
    let rows: Vec<(usize, [f64; 3])> = COUNTS
        .iter()
        .map(|&n| {
            let times = Estimator::ALL.map(|e| per_draw_ms(e, n));
            (n, times)
        })
        .collect();
    let linear: Vec<f64> = rows
        .iter()
        .filter(|(n, _)| *n >= 50)
        .map(|(n, t)| t[2] / *n as f64)
        .collect();
    let unit_ms = linear.iter().sum::<f64>() / linear.len() as f64;
    println!(
        "per draw, one thread; unit = one linearised vehicle-draw = {:.4} µs",
        unit_ms * 1e3
    );
    println!("    N | weighted ms  centroid ms  linearized ms | weighted units (model) | centroid units (model)");
    for (n, [weighted, centroid, linearized]) in &rows {
        let model = |estimator| {
            draw_cost(
                &PredictParams {
                    estimator,
                    ..PredictParams::default()
                },
                *n as u64,
            )
        };
        println!(
            "{n:5} | {weighted:11.4} {centroid:12.4} {linearized:14.4} | {:8.0} ({:6}) | {:8.0} ({:6})",
            weighted / unit_ms,
            model(Estimator::Weighted),
            centroid / unit_ms,
            model(Estimator::Centroid),
        );
    }

    let service = AccuracyService::embedded_default().expect("embedded distribution");
    let mut limits = *service.limits();
    limits.max_cost = u64::MAX;
    let service = service.with_limits(limits);
    let map_seconds = |estimator: Estimator, time: &str| {
        let query = MapQuery {
            time: time.into(),
            bbox: None,
            cell_m: DEFAULT_MAP_CELL_M,
            params: PredictParams {
                estimator,
                ..default_map_params()
            },
        };
        let price = service.plan_map(&query).expect("valid map").cost;
        let start = Instant::now();
        let map = service.map(&query, &CancelToken::never()).expect("map");
        let seconds = start.elapsed().as_secs_f64();
        let observable = map.cells.iter().filter(|c| c.observable).count();
        (seconds, price, observable, map.cells.len())
    };
    let rush = "2013-04-15T08:30:00-04:00";
    println!(
        "whole-coverage maps at {} m, {} threads:",
        DEFAULT_MAP_CELL_M,
        service.threads()
    );
    // The first map of a process pays for its warm-up (page faults, thread start): run the
    // baseline twice and keep the second.
    map_seconds(Estimator::Linearized, rush);
    let (baseline, ..) = map_seconds(Estimator::Linearized, rush);
    let mut cases = vec![
        (Estimator::Linearized, rush),
        (Estimator::Centroid, rush),
        (Estimator::Weighted, rush),
    ];
    if night {
        cases.push((Estimator::Weighted, "2013-04-15T03:30:00-04:00"));
    }
    for (estimator, time) in cases {
        let (seconds, price, observable, cells) = map_seconds(estimator, time);
        println!(
            "  {:10} {time}: {seconds:6.2} s ({:5.1}× linearized), priced {price:.2e}, {observable} of {cells} cells observable",
            estimator.name(),
            seconds / baseline,
        );
    }
}
