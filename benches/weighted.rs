//! Centroid against weighted posterior at N = 16, 256, 4 096 in the same run (issue 4 target:
//! weighted ≤ 30× centroid at N = 256). Uniform one-sided roads, σ = 1 m, w = 2 m, the
//! weighted estimator with its default parameters.
//!
//! `cargo bench --bench weighted`; the ratio is printed after the criterion output.

use std::time::Instant;

use cmm_accuracy::estimator::study::{simulate, RoadLayout, Scenario};
use cmm_accuracy::estimator::weighted::{estimate_weighted, WeightedParams};
use cmm_accuracy::estimator::{estimate_centroid, Vehicle};
use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const COUNTS: [usize; 3] = [16, 256, 4096];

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
