//! Throughput benches with baselines measured in the same run:
//!
//! - `ingest`: BsmP1 ingest (all cores) against `wc -l` on the same file; target ratio ≥ 1/4.
//!   Two files, written once into the temp dir:
//!   - *sparse*: the shared trip-starts CSV repeated 4× (≈ 92 MB). Every row is a new
//!     vehicle-hour, so the output is large for the input and the merge and build phases
//!     weigh most: the worst case.
//!   - *dense*: the shared 1 Hz State/Huron traces repeated 16× (≈ 103 MB), continuous
//!     traces as the full SPMD table holds.
//!
//!   Without the shared data, a generated file stands in for both.
//! - `accuracy`: cached `GET /accuracy` against `GET /healthz`, both through the full service
//!   router (`cmm_accuracy::api::router`, with its middleware); target p50 ratio ≤ 2.
//!   `GET /accuracy/cache` (cache statistics, no computation) is reported too. Uncached
//!   prediction at K = 500, N = 200; the whole Ann Arbor map (400 m cells, K = 64) for one hour.
//!
//! Run: `cargo bench --bench ingest`. Ratios are printed after criterion's own output;
//! `cargo bench --bench ingest -- ratios-only` (a filter matching no criterion bench) prints
//! only the ratios; `-- accuracy-only` only the `/accuracy` ones, and what the API layer's
//! byte cache saves per hit (serialising a cached result against reading its stored bytes).

use std::hint::black_box;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::Request;
use cmm_accuracy::api::accuracy::schema::AccuracyResult as AccuracyResultBody;
use cmm_accuracy::api::pool::ComputePool;
use cmm_accuracy::api::state::{AppState, Limits};
use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::traffic::bsmp1::{ingest_files, IngestConfig, PhaseTimes};
use cmm_accuracy::traffic::map::compute_map;
use cmm_accuracy::traffic::predict::PredictParams;
use cmm_accuracy::traffic::{AccuracyQuery, AccuracyService};
use criterion::{criterion_group, Criterion};
use tower::ServiceExt;

/// A shared BsmP1 file repeated `copies` times into the temp dir, or a generated stand-in.
fn bench_file(shared_name: &str, copies: usize) -> PathBuf {
    let out = std::env::temp_dir().join(format!("cmm-bench-{copies}x-{shared_name}"));
    if out.exists() {
        return out;
    }
    let shared = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/spmd")
        .join(shared_name);
    let partial = out.with_extension("partial");
    let mut f = std::fs::File::create(&partial).unwrap();
    if let Ok(bytes) = std::fs::read(&shared) {
        for _ in 0..copies {
            f.write_all(&bytes).unwrap();
        }
    } else {
        eprintln!("shared data absent: generating a synthetic BsmP1 file");
        for i in 0..600_000u64 {
            writeln!(
                f,
                "{},{},{},{},1,2,3,{:.6},{:.6},250.0,9.5,{:.3},0.1,0.2,0.0,0.3,5.0,3276.7,50",
                i % 900,
                i / 50,
                i % 900,
                293_255_069_548_232 + i * 1_000_003,
                42.22 + (i % 997) as f64 * 1e-4,
                -83.80 + (i % 991) as f64 * 1.3e-4,
                (i * 7 % 360) as f64
            )
            .unwrap();
        }
    }
    drop(f);
    std::fs::rename(&partial, &out).unwrap();
    out
}

const SPARSE: (&str, usize) = ("bsmp1-trip-starts-2013-04.csv", 4);
const DENSE: (&str, usize) = ("bsmp1-state-huron-2013-04-1hz.csv", 16);

fn wc_l(path: &Path) {
    let out = Command::new("wc").arg("-l").arg(path).output().unwrap();
    black_box(out.stdout);
}

fn ingest(path: &Path) -> PhaseTimes {
    let config = IngestConfig::default();
    let out = ingest_files(&[path.to_path_buf()], &config, |_, _| {}).unwrap();
    black_box(out.counts.accepted);
    out.phases
}

fn median_time(mut f: impl FnMut(), runs: usize) -> Duration {
    let mut times: Vec<Duration> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    times.sort();
    times[runs / 2]
}

fn bench_ingest(c: &mut Criterion) {
    let path = bench_file(SPARSE.0, SPARSE.1);
    let mut g = c.benchmark_group("ingest");
    g.sample_size(10);
    g.bench_function("wc -l", |b| b.iter(|| wc_l(&path)));
    g.bench_function("ingest bsmp1", |b| b.iter(|| ingest(&path)));
    g.finish();
}

fn state() -> AppState {
    AppState::with_pool(
        Limits::default(),
        ComputePool::new(64, 1),
        Some(Arc::new(AccuracyService::embedded_default().unwrap())),
    )
}

async fn call(app: &axum::Router, uri: &str) {
    let resp = app
        .clone()
        .oneshot(Request::get(uri).body(Body::empty()).unwrap())
        .await
        .unwrap();
    assert!(resp.status().is_success(), "{uri}: {}", resp.status());
    black_box(resp);
}

const CACHED: &str =
    "/accuracy?lat=42.2808&lon=-83.7430&time=2013-04-15T08:30:00-04:00&k=50&seed=1";

/// The query of [`CACHED`].
fn cached_query() -> AccuracyQuery {
    AccuracyQuery {
        lat: 42.2808,
        lon: -83.7430,
        time: "2013-04-15T08:30:00-04:00".into(),
        n: None,
        params: PredictParams {
            k: 50,
            seed: 1,
            ..PredictParams::default()
        },
    }
}

fn uncached_query() -> AccuracyQuery {
    AccuracyQuery {
        lat: 42.2808,
        lon: -83.7430,
        time: "2013-04-15T08:30:00-04:00".into(),
        n: Some(200),
        params: PredictParams {
            k: 500,
            ..PredictParams::default()
        },
    }
}

fn bench_accuracy(c: &mut Criterion) {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let st = state();
    let app = cmm_accuracy::api::router(st.clone());
    rt.block_on(call(&app, CACHED)); // warm the cache
    let mut g = c.benchmark_group("accuracy");
    g.bench_function("GET /healthz (baseline)", |b| {
        b.iter(|| rt.block_on(call(&app, "/healthz")))
    });
    g.bench_function("GET /accuracy/cache", |b| {
        b.iter(|| rt.block_on(call(&app, "/accuracy/cache")))
    });
    g.bench_function("GET /accuracy cached", |b| {
        b.iter(|| rt.block_on(call(&app, CACHED)))
    });
    g.sample_size(10);
    let service = st.traffic.clone().unwrap();
    // A fresh service per iteration would measure generation; instead vary the seed.
    let mut seed = 0u64;
    g.bench_function("predict uncached K=500 N=200", |b| {
        b.iter(|| {
            seed += 1;
            let mut q = uncached_query();
            q.params.seed = seed;
            black_box(service.predict(&q, &CancelToken::never()).unwrap());
        })
    });
    g.finish();
}

/// Ratios from medians measured here, one after the other.
fn ratios(only_accuracy: bool) {
    if !only_accuracy {
        ingest_ratios();
    }
    accuracy_ratios(only_accuracy);
}

fn ingest_ratios() {
    for (label, (name, copies)) in [("sparse", SPARSE), ("dense", DENSE)] {
        let path = bench_file(name, copies);
        // Interleaved, so that both see the same machine; medians of 9.
        let mut wc_times = Vec::new();
        let mut ingest_times = Vec::new();
        let mut phases = Vec::new();
        for _ in 0..9 {
            let t = Instant::now();
            wc_l(&path);
            wc_times.push(t.elapsed());
            let t = Instant::now();
            phases.push(ingest(&path));
            ingest_times.push(t.elapsed());
        }
        wc_times.sort();
        ingest_times.sort();
        phases.sort_by(|a, b| a.scan_s.total_cmp(&b.scan_s));
        let (wc, ing, phase) = (wc_times[4], ingest_times[4], phases[4]);
        let mb = std::fs::metadata(&path).unwrap().len() as f64 / 1e6;
        println!(
            "ingest ({label}: {name} x{copies}, {mb:.0} MB): wc -l {:.1} ms ({:.0} MB/s), \
             ingest {:.1} ms ({:.0} MB/s; scan {:.1}, merge {:.1}, build {:.1} ms); \
             ingest/wc throughput ratio = {:.2} (target >= 0.25)",
            wc.as_secs_f64() * 1e3,
            mb / wc.as_secs_f64(),
            ing.as_secs_f64() * 1e3,
            mb / ing.as_secs_f64(),
            phase.scan_s * 1e3,
            phase.merge_s * 1e3,
            phase.build_s * 1e3,
            wc.as_secs_f64() / ing.as_secs_f64()
        );
    }
}

fn accuracy_ratios(only_accuracy: bool) {
    let rt = tokio::runtime::Runtime::new().unwrap();
    let st = state();
    let app = cmm_accuracy::api::router(st.clone());
    rt.block_on(call(&app, CACHED));
    let per_call = |uri: &str| {
        let mut times: Vec<Duration> = (0..2000)
            .map(|_| {
                let t = Instant::now();
                rt.block_on(call(&app, uri));
                t.elapsed()
            })
            .collect();
        times.sort();
        times[times.len() / 2]
    };
    let base = per_call("/healthz");
    let stats = per_call("/accuracy/cache");
    let cached = per_call(CACHED);
    println!(
        "accuracy (full router): p50 cached /accuracy {:.1} µs vs baseline /healthz {:.1} µs: \
         ratio {:.2} (target <= 2); /accuracy/cache {:.1} µs (ratio {:.2})",
        cached.as_secs_f64() * 1e6,
        base.as_secs_f64() * 1e6,
        cached.as_secs_f64() / base.as_secs_f64(),
        stats.as_secs_f64() * 1e6,
        stats.as_secs_f64() / base.as_secs_f64()
    );
    let service = st.traffic.clone().unwrap();
    // What the API layer's byte cache saves on each hit: serialising the cached result.
    let query = cached_query();
    let hit = service.cached(&query).unwrap().unwrap();
    let serialise = median_time(
        || {
            let body = AccuracyResultBody::from(&*hit);
            black_box(serde_json::to_vec(&body).unwrap());
        },
        2001,
    );
    let stored = median_time(
        || drop(black_box(st.accuracy_json.json(&hit).unwrap())),
        2001,
    );
    println!(
        "accuracy: serialising a cached result {:.2} µs ({:.2} of /healthz) against {:.2} µs \
         for its stored bytes",
        serialise.as_secs_f64() * 1e6,
        serialise.as_secs_f64() / base.as_secs_f64(),
        stored.as_secs_f64() * 1e6
    );
    if only_accuracy {
        return;
    }
    let mut seed = 1000;
    let uncached = median_time(
        || {
            seed += 1;
            let mut q = uncached_query();
            q.params.seed = seed;
            black_box(service.predict(&q, &CancelToken::never()).unwrap());
        },
        7,
    );
    println!(
        "accuracy: uncached K=500 N=200 p50 {:.1} ms = {:.0}× the cached p50",
        uncached.as_secs_f64() * 1e3,
        uncached.as_secs_f64() / cached.as_secs_f64()
    );
    let d = service.distribution();
    let table = &d.hour_of_week[8];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let t = Instant::now();
    let map = compute_map(
        &service,
        table,
        None,
        &d.metadata.coverage,
        400.0,
        &PredictParams {
            k: 64,
            ..PredictParams::default()
        },
        threads,
        &CancelToken::never(),
    )
    .unwrap();
    let png = cmm_accuracy::render::png::map_png(
        &map,
        &cmm_accuracy::render::png::MapPngOptions {
            px_per_cell: None,
            scale: cmm_accuracy::render::ColourScale::auto(&map),
            estimator: None,
        },
    )
    .unwrap();
    println!(
        "map: Ann Arbor, Monday 08:00, {}×{} cells of 400 m, K = 64: {:.2} s ({} PNG bytes)",
        map.cols,
        map.rows,
        t.elapsed().as_secs_f64(),
        png.len()
    );
}

criterion_group!(benches, bench_ingest, bench_accuracy);

fn main() {
    // `cargo bench --bench ingest -- accuracy-only`: the /accuracy ratios alone (seconds).
    let only_accuracy = std::env::args().any(|a| a == "accuracy-only");
    benches();
    Criterion::default().configure_from_args().final_summary();
    ratios(only_accuracy);
}
