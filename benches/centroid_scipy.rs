//! The Rust side of `benches/centroid_vs_scipy.sh`: the centroid estimate timed on the very
//! configurations that `benches/centroid_vs_scipy.py` gives to `scipy.spatial.HalfspaceIntersection`.
//!
//! Not a criterion bench (`harness = false`); the Python script drives it:
//! - `centroid_scipy write DIR`: for each N in [`COUNTS`], writes [`CONFIGS_PER_N`] bounded
//!   configurations (`benches/support/random_roads.rs`) as `DIR/n{N}_k{K}.f64`: one row
//!   `(a_x, a_y, b)` per half-plane `a·τ < b` of Ω (paper eq. 4), little-endian f64. Beside
//!   them `DIR/configs.json` lists, per file, N, the ChaCha seed, the interior point handed to
//!   Qhull (the true common error, at least 0.5 m inside every constraint) and our centroid.
//! - `centroid_scipy time N`: rebuilds the same configurations of size N and prints one JSON
//!   line with the median time per `estimate_centroid` call (exact Ω, centroid, Jacobians,
//!   covariance and Ω₀ for `predicted_rms_m`), over 15 batches cycling through the configurations.

use std::hint::black_box;
use std::io::Write;
use std::path::Path;
use std::time::Instant;

use cmm_accuracy::estimator::{estimate_centroid, Vehicle};

#[path = "support/random_roads.rs"]
mod random_roads;

/// The vehicle counts compared, 16 to 65 536.
const COUNTS: [usize; 7] = [16, 64, 256, 1024, 4096, 16_384, 65_536];
/// Configurations per N: each is checked against scipy, and the timings cycle through them.
const CONFIGS_PER_N: usize = 4;
/// Timed batches per N; the median batch is reported.
const BATCHES: usize = 15;
/// Wall time one batch aims at, seconds.
const BATCH_SECONDS: f64 = 0.02;

fn configurations(n: usize) -> Vec<(u64, Vec<Vehicle>)> {
    let mut next_seed = 1000 * n as u64;
    (0..CONFIGS_PER_N)
        .map(|_| {
            let (seed, vehicles) = random_roads::bounded_vehicles(n, next_seed);
            next_seed = seed + 1;
            (seed, vehicles)
        })
        .collect()
}

/// The half-planes `a·τ < b` of Ω for one-sided lanes: `a = −n_i`, `b = w_i − d_i`.
fn half_plane_rows(vehicles: &[Vehicle]) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(vehicles.len() * 24);
    for v in vehicles {
        assert!(!v.two_sided(), "the generator makes one-sided lanes");
        for x in [-v.normal().x, -v.normal().y, v.half_width() - v.offset()] {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    }
    bytes
}

fn write(dir: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut entries = Vec::new();
    for n in COUNTS {
        for (k, (seed, vehicles)) in configurations(n).into_iter().enumerate() {
            let file = format!("n{n}_k{k}.f64");
            std::fs::write(dir.join(&file), half_plane_rows(&vehicles))?;
            let estimate = estimate_centroid(&vehicles);
            let c = estimate.common_error.expect("bounded configurations only");
            entries.push(format!(
                "{{\"n\": {n}, \"k\": {k}, \"seed\": {seed}, \"file\": \"{file}\", \
                 \"interior\": [{:?}, {:?}], \"centroid\": [{:?}, {:?}], \"area_m2\": {:?}}}",
                random_roads::TRUE_COMMON_ERROR[0],
                random_roads::TRUE_COMMON_ERROR[1],
                c.x,
                c.y,
                estimate.area_m2.unwrap_or(f64::NAN),
            ));
        }
    }
    let mut out = std::fs::File::create(dir.join("configs.json"))?;
    writeln!(out, "[\n  {}\n]", entries.join(",\n  "))
}

/// Median over [`BATCHES`] of the mean time per call, seconds.
fn time(n: usize) -> (f64, usize) {
    let configs: Vec<Vec<Vehicle>> = configurations(n).into_iter().map(|(_, v)| v).collect();
    let start = Instant::now();
    let mut calls = 0usize;
    while start.elapsed().as_secs_f64() < BATCH_SECONDS && calls < 1_000_000 {
        black_box(estimate_centroid(black_box(
            &configs[calls % configs.len()],
        )));
        calls += 1;
    }
    let per_batch = calls.max(configs.len());
    let mut samples: Vec<f64> = (0..BATCHES)
        .map(|_| {
            let start = Instant::now();
            for i in 0..per_batch {
                black_box(estimate_centroid(black_box(&configs[i % configs.len()])));
            }
            start.elapsed().as_secs_f64() / per_batch as f64
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    (samples[BATCHES / 2], per_batch)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    // `cargo bench` passes `--bench`; ignore flags.
    let args: Vec<&str> = args
        .iter()
        .map(String::as_str)
        .filter(|a| !a.starts_with("--"))
        .collect();
    match args.as_slice() {
        ["write", dir] => write(Path::new(dir)).expect("write the configurations"),
        ["time", n] => {
            let n: usize = n.parse().expect("N is an integer");
            let (median, calls) = time(n);
            println!("{{\"n\": {n}, \"median_s\": {median:e}, \"calls_per_batch\": {calls}}}");
        }
        _ => {
            eprintln!(
                "usage: centroid_scipy write DIR | centroid_scipy time N \
                 (run benches/centroid_vs_scipy.sh for the comparison)"
            );
        }
    }
}
