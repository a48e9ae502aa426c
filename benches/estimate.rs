//! Centroid estimate plus covariance for N = 4 … 65 536 vehicles on uniformly random roads.
//!
//! `cargo bench --bench estimate`. The README reports time per call and the ratio
//! t(N) / (N log N) normalised to N = 256, which is flat for O(N log N) scaling.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

#[path = "support/random_roads.rs"]
mod random_roads;

fn bench_estimate(c: &mut Criterion) {
    let mut group = c.benchmark_group("centroid_estimate_with_covariance");
    for n in [4usize, 16, 256, 4096, 65_536] {
        // Resample until Ω is bounded so every N measures the full path (the small N need it).
        let (_, input) = random_roads::bounded_vehicles(n, 0);
        group.throughput(Throughput::Elements(n as u64));
        if n >= 4096 {
            group.sample_size(20);
        }
        group.bench_with_input(BenchmarkId::from_parameter(n), &input, |b, v| {
            b.iter(|| black_box(cmm_accuracy::estimator::estimate_centroid(black_box(v))))
        });
    }
    group.finish();
}

criterion_group!(benches, bench_estimate);
criterion_main!(benches);
