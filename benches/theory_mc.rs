//! Exact centroid (half-plane intersection) against the paper's MC integration (10 000 uniform
//! points in a box), on the same draws: time per draw for each, their ratio, and the MC error.
//!
//! Run: `cargo bench --bench theory_mc`. The summary line with the ratio and the MC error is
//! printed to stderr at the end, measured in the same run as the baseline.

use std::hint::black_box;
use std::time::Instant;

use cmm_accuracy::estimator::estimate_centroid;
use cmm_accuracy::theory::mc_integration::{mc_centroid, PAPER_POINTS_PER_SAMPLE};
use cmm_accuracy::theory::simulate::draw_vehicles;
use cmm_accuracy::theory::{sample_seed, RoadModel};
use criterion::{criterion_group, Criterion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const N: usize = 30;
const DRAWS: usize = 64;

fn draws() -> Vec<Vec<cmm_accuracy::estimator::Vehicle>> {
    (0..DRAWS as u64)
        .map(|k| {
            let mut rng = ChaCha8Rng::seed_from_u64(sample_seed(1, k, 0));
            let normals = RoadModel::Uniform.draw_normals(N, &mut rng);
            draw_vehicles(&normals, 0.3, 2.0, &mut rng).unwrap()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let draws = draws();
    let mut group = c.benchmark_group("centroid_per_draw_uniform_n30");
    group.bench_function("exact_half_plane", |b| {
        let mut k = 0;
        b.iter(|| {
            k = (k + 1) % DRAWS;
            black_box(estimate_centroid(&draws[k]))
        })
    });
    group.sample_size(20);
    group.bench_function("paper_mc_integration_10000", |b| {
        let mut k = 0;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        b.iter(|| {
            k = (k + 1) % DRAWS;
            black_box(mc_centroid(
                &draws[k],
                4.0,
                PAPER_POINTS_PER_SAMPLE,
                &mut rng,
            ))
        })
    });
    group.finish();
}

/// Same-run ratio and MC error, printed after the criterion groups.
fn ratio_summary() {
    let draws = draws();
    let start = Instant::now();
    let exact: Vec<_> = draws
        .iter()
        .map(|d| black_box(estimate_centroid(d)).common_error)
        .collect();
    let exact_s = start.elapsed().as_secs_f64() / DRAWS as f64;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let start = Instant::now();
    let mc: Vec<_> = draws
        .iter()
        .map(|d| black_box(mc_centroid(d, 4.0, PAPER_POINTS_PER_SAMPLE, &mut rng)))
        .collect();
    let mc_s = start.elapsed().as_secs_f64() / DRAWS as f64;
    let (mut sum, mut count) = (0.0, 0);
    for (e, m) in exact.iter().zip(&mc) {
        if let (Some(e), Some(m)) = (e, m) {
            sum += (e - m).norm_squared();
            count += 1;
        }
    }
    eprintln!(
        "theory_mc: exact {:.2} us/draw, MC integration {:.1} us/draw, ratio MC/exact = {:.0}, \
         MC centroid RMS error = {:.4} m over {count} draws (N = {N}, sigma = 0.3 m, w = 2 m)",
        exact_s * 1e6,
        mc_s * 1e6,
        mc_s / exact_s,
        (sum / count.max(1) as f64).sqrt()
    );
}

criterion_group!(benches, bench);

fn main() {
    benches();
    ratio_summary();
    Criterion::default().configure_from_args().final_summary();
}
