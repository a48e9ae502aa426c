//! Centroid estimate plus covariance for N = 4 … 65 536 vehicles on uniformly random roads.
//!
//! `cargo bench --bench estimate`. The README reports time per call and the ratio
//! t(N) / (N log N) normalised to N = 256, which is flat for O(N log N) scaling.

use std::f64::consts::PI;
use std::hint::black_box;

use cmm_accuracy::estimator::{estimate_centroid, Vehicle, VehicleLimits};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn vehicles(n: usize, seed: u64) -> Vec<Vehicle> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let a: f64 = rng.random_range(0.0..2.0 * PI);
            let lane = [
                rng.random_range(-800.0..800.0),
                rng.random_range(-800.0..800.0),
            ];
            let offset = rng.random_range(-1.5..1.5);
            let fix = [
                lane[0] + 1.2 + offset * a.cos(),
                lane[1] - 0.7 + offset * a.sin(),
            ];
            Vehicle::new(
                i,
                fix,
                lane,
                [a.cos(), a.sin()],
                2.0,
                0.3,
                false,
                &VehicleLimits::default(),
            )
            .expect("valid vehicle")
        })
        .collect()
}

fn bench_estimate(c: &mut Criterion) {
    let mut group = c.benchmark_group("centroid_estimate_with_covariance");
    for n in [4usize, 16, 256, 4096, 65_536] {
        // Resample until Ω is bounded so every N measures the full path (the small N need it).
        let input = (0..)
            .map(|seed| vehicles(n, seed))
            .find(|v| estimate_centroid(v).status == cmm_accuracy::estimator::Status::Ok)
            .expect("a bounded configuration");
        group.throughput(Throughput::Elements(n as u64));
        if n >= 4096 {
            group.sample_size(20);
        }
        group.bench_with_input(BenchmarkId::from_parameter(n), &input, |b, v| {
            b.iter(|| black_box(estimate_centroid(black_box(v))))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_estimate);
criterion_main!(benches);
