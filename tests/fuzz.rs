//! A deterministic fuzz harness on the stable toolchain (issue 10): a ChaCha8-driven byte and
//! structure mutator over valid seeds, for
//! - the JSON request types: `POST /cmm/estimate` through [`estimate_json`] (all three
//!   methods), and `POST /accuracy` and `POST /theory/expected-error` through the in-process
//!   router;
//! - the half-plane intersection ([`intersect_half_planes`]);
//! - the weighted posterior ([`estimate_weighted`]) on random, partly extreme, vehicles;
//! - the BsmP1 line parser ([`parse_row`]); it parses `1e999` as ±inf, which the ingest's row
//!   filters refuse, so such rows are counted rather than failed.
//!
//! Properties for every input: no panic (caught and reported with the input), no non-finite
//! number in a success (the body parses as JSON and every number in it is finite; bounded
//! polygons have finite vertices and area; `Ok` posteriors are finite), and bounded time:
//! [`CHEAP_LIMIT`] for the parsers and the geometry, [`COSTLY_LIMIT`] for inputs that may run
//! an estimator (the weighted posterior's full adaptive budget is 1–3 s on extreme inputs;
//! router requests are cut by a 2 s request timeout).
//!
//! `cargo test --test fuzz` runs [`SHORT_RUN`] inputs; the long run is ignored:
//! `FUZZ_INPUTS=1000000 cargo test --release --test fuzz -- --ignored --nocapture`.

mod http_support;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

use axum::http::Method;
use cmm_accuracy::api::estimate::estimate_json;
use cmm_accuracy::api::state::Limits;
use cmm_accuracy::estimator::weighted::{estimate_weighted, Prior, WeightedParams};
use cmm_accuracy::estimator::{Vehicle, VehicleLimits, VehicleReport};
use cmm_accuracy::geometry::{intersect_half_planes, HalfPlane, Intersection};
use cmm_accuracy::traffic::bsmp1::row::parse_row;
use http_support::*;
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};

const SHORT_RUN: usize = 2_000;

/// The message and location of the last panic caught in [`run`].
static LAST_PANIC: std::sync::Mutex<String> = std::sync::Mutex::new(String::new());
const CHEAP_LIMIT: Duration = Duration::from_secs(1);
const COSTLY_LIMIT: Duration = Duration::from_secs(5);

/// Values that have broken numeric code before, or sit on a documented bound.
const INTERESTING: [f64; 22] = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    1.75,
    5e-324,
    1e-320,
    1e-200,
    1e-160,
    1e-12,
    1e-6,
    1e-3,
    1e4,
    1.0001e4,
    1e7,
    1.0000001e7,
    1e300,
    1.7976931348623157e308,
    -1e308,
    4.294967296e9,
    0.999,
];
const TOKENS: [&[u8]; 16] = [
    b"\"",
    b"{",
    b"}",
    b"[",
    b"]",
    b",",
    b":",
    b"1e999",
    b"-0",
    b"5e-324",
    b"null",
    b"NaN",
    b"\\u0000",
    b"true",
    b"18446744073709551616",
    b"\xff\xfe",
];

fn pick<'a, T>(rng: &mut ChaCha8Rng, items: &'a [T]) -> &'a T {
    &items[rng.random_range(0..items.len())]
}

fn interesting_number(rng: &mut ChaCha8Rng) -> f64 {
    let v = *pick(rng, &INTERESTING);
    if rng.random_bool(0.5) {
        -v
    } else {
        v
    }
}

/// Byte-level mutation: 1–4 of flip, insert token, delete range, duplicate range, truncate.
fn mutate_bytes(seed: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut out = seed.to_vec();
    for _ in 0..rng.random_range(1..5) {
        let len = out.len().max(1);
        let at = rng.random_range(0..len).min(out.len());
        match rng.random_range(0..5) {
            0 if !out.is_empty() => {
                let i = rng.random_range(0..out.len());
                out[i] ^= 1 << rng.random_range(0..8);
            }
            1 => {
                let token = *pick(rng, &TOKENS);
                out.splice(at..at, token.iter().copied());
            }
            2 => {
                let end = (at + rng.random_range(0..16)).min(out.len());
                out.drain(at..end);
            }
            3 => {
                let end = (at + rng.random_range(0..32)).min(out.len());
                let piece = out[at..end].to_vec();
                out.splice(at..at, piece);
            }
            _ => out.truncate(at),
        }
    }
    out
}

fn random_leaf(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..8) {
        0..=3 => json!(interesting_number(rng)),
        4 => json!(u64::MAX),
        5 => json!(*pick(
            rng,
            &["", "weighted", "particle", "centroid", "wgs84", "x"]
        )),
        6 => json!(rng.random_bool(0.5)),
        _ => Value::Null,
    }
}

/// Structure-level mutation: replace a random node by an interesting leaf, delete or add a
/// key, or duplicate an array element, 1–3 times.
fn mutate_json(seed: &Value, rng: &mut ChaCha8Rng) -> Value {
    let mut value = seed.clone();
    for _ in 0..rng.random_range(1..4) {
        let depth = rng.random_range(0..6);
        mutate_node(&mut value, depth, rng);
    }
    value
}

fn mutate_node(node: &mut Value, depth: usize, rng: &mut ChaCha8Rng) {
    if depth > 0 {
        match node {
            Value::Object(map) if !map.is_empty() => {
                let i = rng.random_range(0..map.len());
                let child = map.values_mut().nth(i).unwrap();
                return mutate_node(child, depth - 1, rng);
            }
            Value::Array(items) if !items.is_empty() => {
                let i = rng.random_range(0..items.len());
                return mutate_node(&mut items[i], depth - 1, rng);
            }
            _ => {}
        }
    }
    match (rng.random_range(0..4), &mut *node) {
        (0, Value::Object(map)) if !map.is_empty() => {
            let key = map
                .keys()
                .nth(rng.random_range(0..map.len()))
                .cloned()
                .unwrap();
            map.remove(&key);
        }
        (1, Value::Object(map)) => {
            let key = pick(rng, &["prior", "std_m", "sigma", "two_sided", "seed", "zz"]);
            map.insert(key.to_string(), random_leaf(rng));
        }
        (2, Value::Array(items)) if !items.is_empty() && items.len() < 64 => {
            let i = rng.random_range(0..items.len());
            let copy = items[i].clone();
            items.push(copy);
        }
        _ => *node = random_leaf(rng),
    }
}

fn estimate_seeds() -> Vec<Value> {
    let mut weighted = square_request(1.75, [0.2, -0.1, 0.0, 0.3], 0.3);
    weighted["method"] = json!("weighted");
    weighted["prior"] = json!({"mean": [0.5, 0.0], "std_m": 3.0});
    weighted["outlier_probability"] = json!(0.05);
    let mut particle = square_request(2.0, [0.1, 0.1, -0.2, 0.0], 0.5);
    particle["method"] = json!("particle");
    particle["particle"] = json!({"particles": 200, "half_width_m": 10.0, "seed": 3});
    let wgs84 = json!({
        "frame": "wgs84", "origin": {"lat": 42.28, "lon": -83.74},
        "vehicles": [
            {"fix": [42.2801, -83.7401], "lane_point": [42.2801, -83.7401], "normal": [1, 0], "half_width": 1.75},
            {"fix": [42.2802, -83.7399], "lane_point": [42.2802, -83.7399], "normal": [0, 1], "half_width": 1.75, "two_sided": true}
        ]
    });
    let mut hanging = json!({"method": "weighted", "vehicles": [
        {"fix": [1, 0], "lane_point": [0, 0], "normal": [1, 0], "half_width": 1.75, "two_sided": true}
    ]});
    hanging["prior"] = json!({"std_m": 10.0});
    vec![
        square_request(1.0, [0.2, -0.1, 0.0, 0.3], 0.3),
        weighted,
        particle,
        wgs84,
        hanging,
    ]
}

fn router_seeds() -> Vec<(&'static str, Value)> {
    vec![
        (
            "/accuracy",
            json!({"queries": [
                {"lat": 42.2808, "lon": -83.7430, "time": "2013-04-13T14:00:00-04:00", "n": 50, "k": 100},
                {"lat": 95, "lon": 0, "time": "2013-04-13T14:00:00Z"}
            ]}),
        ),
        (
            "/theory/expected-error",
            json!({"roads": {"kind": "uniform"}, "n": 50, "sigma": 0.3, "half_width": 2.0, "samples": 400, "seed": 7}),
        ),
        (
            "/theory/expected-error",
            json!({"roads": {"kind": "angles", "normals_deg": [0, 72, 144, 216, 288]}, "sigma": 0.3, "samples": 400, "seed": 7}),
        ),
    ]
}

const BSM_LINE: &[u8] = b"6822,2818576,6822,293255069548232,5373,13,3500,42.25531,-83.726051,222.2,14.72,151.425,0.2,-9.0000004E-2,-0.14,-0.28999999,3.0,-1377.2,44";

/// Every number in a JSON value is finite.
fn all_finite(value: &Value) -> bool {
    match value {
        Value::Number(n) => n.as_f64().is_some_and(f64::is_finite),
        Value::Array(items) => items.iter().all(all_finite),
        Value::Object(map) => map.values().all(all_finite),
        _ => true,
    }
}

fn check_success_body(bytes: &[u8]) -> Result<(), String> {
    let value: Value =
        serde_json::from_slice(bytes).map_err(|e| format!("success body is not JSON: {e}"))?;
    if all_finite(&value) {
        Ok(())
    } else {
        Err("non-finite number in a success body".into())
    }
}

fn random_planes(rng: &mut ChaCha8Rng) -> Vec<HalfPlane> {
    (0..rng.random_range(0..12))
        .map(|tag| {
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            // The documented domain: unit normals, |offset| ≤ 1e150 (beyond it the area of a
            // bounded result may overflow, which the function documents).
            let offset = if rng.random_bool(0.3) {
                interesting_number(rng).clamp(-1e150, 1e150)
            } else {
                rng.random_range(-10.0..10.0)
            };
            let normal = if rng.random_bool(0.1) {
                // Nearly parallel or antiparallel normals.
                let tiny = interesting_number(rng).clamp(-1e-3, 1e-3);
                Vector2::new((tiny).cos(), (tiny).sin())
                    * if rng.random_bool(0.5) { 1.0 } else { -1.0 }
            } else {
                Vector2::new(angle.cos(), angle.sin())
            };
            HalfPlane {
                normal,
                offset,
                tag,
            }
        })
        .collect()
}

/// `normal`, or with probability 0.1 an interesting magnitude.
fn value(rng: &mut ChaCha8Rng, normal: f64) -> f64 {
    if rng.random_bool(0.1) {
        interesting_number(rng).abs()
    } else {
        normal
    }
}

fn random_weighted(rng: &mut ChaCha8Rng) -> (Vec<Vehicle>, WeightedParams) {
    let n = rng.random_range(1..7);
    let mut vehicles = Vec::new();
    for i in 0..n {
        let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let fix = [rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0)];
        let fix = [value(rng, fix[0]), fix[1]];
        let half_width = rng.random_range(0.2..3.0);
        let half_width = value(rng, half_width);
        let sigma = rng.random_range(0.0..2.0);
        let sigma = value(rng, sigma);
        if let Ok(v) = Vehicle::from_report(
            i,
            &VehicleReport {
                fix,
                lane_point: [0.0, 0.0],
                normal: [angle.cos(), angle.sin()],
                half_width,
                sigma,
                two_sided: rng.random_bool(0.5),
            },
            &VehicleLimits::default(),
        ) {
            vehicles.push(v);
        }
    }
    let std_m = rng.random_range(0.5..20.0);
    let eps = *pick(rng, &[0.0, 0.01, 0.1]);
    let params = WeightedParams {
        prior: Prior {
            mean: Vector2::new(value(rng, 0.0), 0.0),
            std_m: value(rng, std_m),
        },
        outlier_probability: value(rng, eps),
        vehicle_outlier_probability: Vec::new(),
    };
    (vehicles, params)
}

/// Runs `inputs` seeded inputs and returns a summary line.
fn run(inputs: usize, seed: u64) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let estimates = estimate_seeds();
    let routed = router_seeds();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let app = cmm_accuracy::api::router(state(limits(1_000, 1 << 20, 2_000), 2));
    let limits = Limits::default();
    let names = ["estimate", "router", "halfplane", "weighted", "bsmp1"];
    let mut counts = [0usize; 5];
    let mut slowest = [Duration::ZERO; 5];
    let non_finite_rows = std::cell::Cell::new(0usize);
    let mut failures: Vec<String> = Vec::new();
    let mut failed = 0usize;
    let mut failed_by_target = [0usize; 5];
    // Panics are caught per input; the hook keeps their message and location for the report
    // instead of printing a backtrace for each.
    let previous_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|info| {
        if let Ok(mut last) = LAST_PANIC.lock() {
            *last = info.to_string();
        }
    }));
    let started = Instant::now();
    for index in 0..inputs {
        // Costly targets are rarer, so a long run stays long in count rather than in time.
        let target = match rng.random_range(0..100) {
            0..=34 => 0,
            35..=39 => 1,
            40..=64 => 2,
            65..=69 => 3,
            _ => 4,
        };
        let case_seed: u64 = rng.random();
        let mut case_rng = ChaCha8Rng::seed_from_u64(case_seed);
        let case_rng = &mut case_rng;
        let input = std::cell::RefCell::new(String::new());
        let record =
            |bytes: &[u8]| *input.borrow_mut() = String::from_utf8_lossy(bytes).into_owned();
        let begun = Instant::now();
        let outcome = catch_unwind(AssertUnwindSafe(|| -> Result<(), String> {
            match target {
                0 => {
                    let seed = pick(case_rng, &estimates);
                    let body = if case_rng.random_bool(0.5) {
                        serde_json::to_vec(&mutate_json(seed, case_rng)).unwrap()
                    } else {
                        mutate_bytes(&serde_json::to_vec(seed).unwrap(), case_rng)
                    };
                    record(&body);
                    match estimate_json(&body, &limits) {
                        Ok((bytes, _)) => check_success_body(&bytes),
                        Err(e) if e.code.is_empty() || e.message.is_empty() => {
                            Err("error without code or message".into())
                        }
                        Err(_) => Ok(()),
                    }
                }
                1 => {
                    let (path, seed) = pick(case_rng, &routed);
                    let body = if case_rng.random_bool(0.5) {
                        serde_json::to_vec(&mutate_json(seed, case_rng)).unwrap()
                    } else {
                        mutate_bytes(&serde_json::to_vec(seed).unwrap(), case_rng)
                    };
                    record(&body);
                    let reply = runtime.block_on(send(
                        &app,
                        Method::POST,
                        path,
                        Some("application/json"),
                        body,
                    ));
                    if reply.status.is_success() {
                        check_success_body(reply.text.as_bytes())
                    } else if reply.json["error"]["code"]
                        .as_str()
                        .is_none_or(str::is_empty)
                    {
                        Err(format!("non-JSON error {}: {}", reply.status, reply.text))
                    } else {
                        Ok(())
                    }
                }
                2 => {
                    let planes = random_planes(case_rng);
                    record(format!("{planes:?}").as_bytes());
                    match intersect_half_planes(&planes) {
                        Intersection::Bounded(polygon) => {
                            let finite = polygon
                                .vertices
                                .iter()
                                .all(|v| v.x.is_finite() && v.y.is_finite());
                            let area = polygon.area();
                            if finite && area.is_finite() && area >= 0.0 {
                                Ok(())
                            } else {
                                Err(format!("bounded polygon not finite: {polygon:?}"))
                            }
                        }
                        _ => Ok(()),
                    }
                }
                3 => {
                    let (vehicles, params) = random_weighted(case_rng);
                    record(format!("{vehicles:?} {params:?}").as_bytes());
                    match estimate_weighted(&vehicles, &params) {
                        Ok(e) => {
                            let finite = e
                                .common_error
                                .iter()
                                .chain(e.covariance.iter())
                                .chain(&e.outlier_probability)
                                .all(|v| v.is_finite());
                            if finite {
                                Ok(())
                            } else {
                                Err(format!("non-finite posterior {e:?}"))
                            }
                        }
                        Err(_) => Ok(()),
                    }
                }
                _ => {
                    let line = mutate_bytes(BSM_LINE, case_rng);
                    record(&line);
                    // The parser only parses: `1e999` is a decimal and becomes ±inf, which the
                    // ingest's row filters then refuse (`bad_heading` for heading and speed,
                    // the coverage check for the position; see `traffic::bsmp1`). Such rows
                    // are counted, not failed.
                    if let Ok(Ok(row)) = parse_row(&line) {
                        let finite = [row.lat, row.lon, row.speed, row.heading]
                            .iter()
                            .all(|v| v.is_finite());
                        if !finite {
                            non_finite_rows.set(non_finite_rows.get() + 1);
                        }
                    }
                    Ok(())
                }
            }
        }));
        let took = begun.elapsed();
        let limit = if matches!(target, 2 | 4) {
            CHEAP_LIMIT
        } else {
            COSTLY_LIMIT
        };
        let failure = match outcome {
            Err(_) => Some(format!(
                "panicked: {}",
                LAST_PANIC.lock().map(|m| m.clone()).unwrap_or_default()
            )),
            Ok(Err(message)) => Some(message),
            Ok(Ok(())) if took >= limit => Some(format!("took {took:?} (limit {limit:?})")),
            Ok(Ok(())) => None,
        };
        if let Some(message) = failure {
            // Keep going, so one run reports every kind of failure with its input.
            failed_by_target[target] += 1;
            // The first three of each target, so a frequent failure does not hide the others.
            if failed_by_target[target] <= 3 {
                let report = format!(
                    "input {index} ({}, case seed {case_seed}): {message}\n    input: {:?}",
                    names[target],
                    input.borrow()
                );
                println!("FAILURE {report}");
                failures.push(report);
            }
            failed += 1;
        }
        counts[target] += 1;
        slowest[target] = slowest[target].max(took);
        if (index + 1) % 100_000 == 0 {
            println!(
                "{} inputs, {:?}, {failed} failed {failed_by_target:?}, counts {counts:?}, \
                 slowest {slowest:?}",
                index + 1,
                started.elapsed()
            );
        }
    }
    std::panic::set_hook(previous_hook);
    assert!(
        failures.is_empty(),
        "{failed} of {inputs} inputs failed (by target {names:?}: {failed_by_target:?}); the \
         first of each:\n{}",
        failures.join("\n")
    );
    let per_target: Vec<String> = (0..5)
        .map(|t| format!("{} {} (slowest {:?})", names[t], counts[t], slowest[t]))
        .collect();
    format!(
        "{inputs} inputs in {:?}, no failure: {}; BsmP1 rows with a non-finite field (left to \
         the ingest filters): {}",
        started.elapsed(),
        per_target.join(", "),
        non_finite_rows.get()
    )
}

#[test]
fn short_fuzz_run() {
    println!("{}", run(SHORT_RUN, 10));
}

/// `FUZZ_INPUTS` inputs (default 1 000 000); `FUZZ_SEED` picks another stream (default 10).
#[test]
#[ignore = "long: FUZZ_INPUTS=1000000 cargo test --release --test fuzz -- --ignored --nocapture"]
fn long_fuzz_run() {
    let inputs = std::env::var("FUZZ_INPUTS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1_000_000);
    let seed = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    println!("{}", run(inputs, seed));
}
