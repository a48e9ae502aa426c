//! Centroid against weighted posterior in the same run.
//!
//! - `estimate/*`: N = 16, 256, 4 096 (issue 4 target: weighted ≤ 30× centroid at N = 256),
//!   uniform one-sided roads, σ = 1 m, w = 2 m, lanes at random offsets.
//! - `realised/*`: the draws `/accuracy` makes with its defaults (`traffic::realised`:
//!   uniform headings, σ² = 0.5 m², w = 2 m, vehicles on their lane centres, τ from the
//!   prior), N = 256 and 2 000 (issue 9 targets: weighted ≤ 10× centroid at N = 256 and
//!   ≤ 1 ms at N = 2 000). Each iteration runs the next of 16 fixed draws, so the time is a
//!   mean over draws, and the quadrature rule each draw took is printed.
//!
//! The weighted estimator runs with its default parameters (`WeightedParams::default()`).
//! `cargo bench --bench weighted`; the ratios are printed after the criterion output.

use std::time::Instant;

use cmm_accuracy::estimator::study::{simulate, RoadLayout, Scenario};
use cmm_accuracy::estimator::weighted::{estimate_weighted, WeightedParams};
use cmm_accuracy::estimator::{estimate_centroid, Vehicle};
use cmm_accuracy::traffic::distribution::HEADING_BINS;
use cmm_accuracy::traffic::predict::PredictParams;
use cmm_accuracy::traffic::realised::{draw_normals, draw_vehicles, heading_cdf};
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const COUNTS: [usize; 3] = [16, 256, 4096];
const REALISED_COUNTS: [usize; 2] = [256, 2000];
const REALISED_DRAWS: u64 = 16;

/// The `/accuracy` draws for N vehicles: 16 seeds, uniform headings, default parameters.
fn realised_draws(n: usize) -> Vec<Vec<Vehicle>> {
    let cdf = heading_cdf(&[1.0; HEADING_BINS]);
    let params = PredictParams::default();
    let mut normals = Vec::new();
    (0..REALISED_DRAWS)
        .map(|seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            draw_normals(&mut rng, &cdf, n, params.within_bin, &mut normals);
            draw_vehicles(&mut rng, &normals, &params, 10.0).unwrap().0
        })
        .collect()
}

fn snapshot(n: usize) -> Vec<Vehicle> {
    let scenario = Scenario {
        vehicles: n,
        layout: RoadLayout::Uniform,
        sigma_m: 1.0,
        half_width_m: 2.0,
        two_sided: false,
        wrong_lane_fraction: 0.0,
    };
    simulate(&scenario, &mut ChaCha8Rng::seed_from_u64(n as u64)).0
}

fn bench(c: &mut Criterion) {
    let params = WeightedParams::default();
    let mut group = c.benchmark_group("estimate");
    for n in COUNTS {
        let vehicles = snapshot(n);
        group.bench_with_input(BenchmarkId::new("centroid", n), &vehicles, |b, v| {
            b.iter(|| estimate_centroid(black_box(v)))
        });
        group.bench_with_input(BenchmarkId::new("weighted", n), &vehicles, |b, v| {
            b.iter(|| estimate_weighted(black_box(v), &params).unwrap())
        });
    }
    group.finish();
    let mut group = c.benchmark_group("realised");
    for n in REALISED_COUNTS {
        let draws = realised_draws(n);
        let mut next = 0;
        group.bench_with_input(BenchmarkId::new("centroid", n), &draws, |b, d| {
            b.iter(|| {
                next = (next + 1) % d.len();
                estimate_centroid(black_box(&d[next]))
            })
        });
        group.bench_with_input(BenchmarkId::new("weighted", n), &draws, |b, d| {
            b.iter(|| {
                next = (next + 1) % d.len();
                estimate_weighted(black_box(&d[next]), &params).unwrap()
            })
        });
    }
    group.finish();
    for n in REALISED_COUNTS {
        let draws = realised_draws(n);
        let mean_time = |f: &dyn Fn(&[Vehicle])| {
            let mut best = f64::INFINITY;
            for _ in 0..5 {
                let start = Instant::now();
                for d in &draws {
                    f(d);
                }
                best = best.min(start.elapsed().as_secs_f64() / draws.len() as f64);
            }
            best
        };
        let centroid = mean_time(&|v| {
            black_box(estimate_centroid(black_box(v)));
        });
        let weighted = mean_time(&|v| {
            black_box(estimate_weighted(black_box(v), &params).unwrap());
        });
        let rules: Vec<String> = draws
            .iter()
            .map(|v| {
                format!(
                    "{:?}",
                    estimate_weighted(v, &params).unwrap().diagnostics.rule
                )
            })
            .collect();
        println!(
            "realised N = {n:5}: centroid {:9.1} µs, weighted {:9.1} µs, ratio {:6.1}; rules {}",
            centroid * 1e6,
            weighted * 1e6,
            weighted / centroid,
            rules.join(", ")
        );
    }
    // Ratio from interleaved timings measured in this same run.
    for n in COUNTS {
        let vehicles = snapshot(n);
        let time = |f: &dyn Fn()| {
            let repeats = (200_000 / n).max(20);
            let mut best = f64::INFINITY;
            for _ in 0..5 {
                let start = Instant::now();
                for _ in 0..repeats {
                    f();
                }
                best = best.min(start.elapsed().as_secs_f64() / repeats as f64);
            }
            best
        };
        let centroid = time(&|| {
            black_box(estimate_centroid(black_box(&vehicles)));
        });
        let weighted = time(&|| {
            black_box(estimate_weighted(black_box(&vehicles), &params).unwrap());
        });
        let rule = estimate_weighted(&vehicles, &params)
            .unwrap()
            .diagnostics
            .rule;
        println!(
            "N = {n:5}: centroid {:9.1} µs, weighted {:9.1} µs, ratio {:6.1} ({rule:?})",
            centroid * 1e6,
            weighted * 1e6,
            weighted / centroid
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
