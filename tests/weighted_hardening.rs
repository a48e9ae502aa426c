//! Issue 10, item 1: the weighted posterior never hangs. Two 140-byte requests used to spin a
//! pool thread for ever in the adaptive cell loop (a NaN integrand made no axis qualify for a
//! split). Now the input ranges are checked (422 with a stable code), every loop is bounded,
//! an unusable result is `not_converged`, and the computation stops on its cancel token.

mod http_support;

use std::time::{Duration, Instant};

use axum::http::StatusCode;
use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::estimator::weighted::{
    estimate_weighted, estimate_weighted_with, Prior, WeightedParams, MAX_PRIOR_STD_M,
    MIN_HALF_WIDTH_M, MIN_PRIOR_STD_M,
};
use cmm_accuracy::estimator::{EstimatorError, Vehicle, VehicleLimits, VehicleReport};
use http_support::*;
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The two requests of issue 10 that hung.
const HALF_WIDTH_5E_324: &str = r#"{"method":"weighted","vehicles":[{"fix":[1,0],"lane_point":[0,0],"normal":[1,0],"half_width":5e-324,"two_sided":true}]}"#;
const PRIOR_1E_200: &str = r#"{"method":"weighted","prior":{"std_m":1e-200},"vehicles":[{"fix":[0,0],"lane_point":[0,0],"normal":[1,0],"half_width":1.75}]}"#;

fn vehicle(fix: [f64; 2], normal: [f64; 2], half_width: f64, sigma: f64, two: bool) -> Vehicle {
    Vehicle::from_report(
        0,
        &VehicleReport {
            fix,
            lane_point: [0.0, 0.0],
            normal,
            half_width,
            sigma,
            two_sided: two,
        },
        &VehicleLimits::default(),
    )
    .unwrap()
}

fn prior(std_m: f64) -> WeightedParams {
    WeightedParams {
        prior: Prior {
            mean: Vector2::zeros(),
            std_m,
        },
        ..WeightedParams::default()
    }
}

/// Runs `f` on a thread and fails if it does not return within `limit` (a hang would
/// otherwise block the test binary for ever).
fn within<T: Send + 'static>(limit: Duration, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(limit)
        .unwrap_or_else(|_| panic!("did not return within {limit:?}"))
}

#[tokio::test]
async fn the_two_hanging_requests_get_a_422_quickly() {
    let app = app();
    for (body, code) in [
        (HALF_WIDTH_5E_324, "invalid_half_width"),
        (PRIOR_1E_200, "invalid_prior"),
    ] {
        let started = Instant::now();
        let reply = tokio::time::timeout(Duration::from_secs(5), estimate(&app, body))
            .await
            .expect("answered within 5 s");
        reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, code);
        assert!(started.elapsed() < Duration::from_secs(1), "{body}");
    }
    // Just outside the documented bounds as well, and the service is still fine.
    for std_m in [1e-160, MIN_PRIOR_STD_M * 0.999, MAX_PRIOR_STD_M * 1.001] {
        let body = PRIOR_1E_200.replace("1e-200", &format!("{std_m:e}"));
        estimate(&app, body)
            .await
            .assert_error(StatusCode::UNPROCESSABLE_ENTITY, "invalid_prior");
    }
    let body = HALF_WIDTH_5E_324.replace("5e-324", &format!("{:e}", MIN_HALF_WIDTH_M * 0.999));
    estimate(&app, body)
        .await
        .assert_error(StatusCode::UNPROCESSABLE_ENTITY, "invalid_half_width");
    assert_still_fine(&app).await;
}

#[test]
fn the_bounds_themselves_are_accepted_and_finite() {
    // One-sided, at the prior mean: the posterior is N(0, s₀²) truncated at n·τ > d − w.
    for std_m in [MIN_PRIOR_STD_M, 1.0, MAX_PRIOR_STD_M] {
        let v = vehicle([0.0, 0.0], [1.0, 0.0], 1.75, 0.0, false);
        let e = within(Duration::from_secs(5), move || {
            estimate_weighted(&[v], &prior(std_m))
        })
        .unwrap();
        assert!(e.common_error.iter().all(|x| x.is_finite()), "{std_m}");
        assert!(e.covariance.iter().all(|x| x.is_finite()), "{std_m}");
    }
    // The narrowest accepted two-sided lane: the likelihood is Gaussian in n·τ around the
    // offset (d = 1 m) with σ = 1 cm (the floor), so with a 10 m prior the posterior mean
    // along n is d · s₀²/(s₀² + σ²) and across n it is the prior mean, 0.
    let v = vehicle([1.0, 0.0], [1.0, 0.0], MIN_HALF_WIDTH_M, 0.0, true);
    let e = within(Duration::from_secs(5), move || {
        estimate_weighted(&[v], &prior(10.0))
    })
    .unwrap();
    let expected = 1.0 * 100.0 / (100.0 + 1e-4);
    assert!(
        (e.common_error.x - expected).abs() < 1e-4,
        "{:?}",
        e.common_error
    );
    assert!(e.common_error.y.abs() < 1e-4, "{:?}", e.common_error);
}

/// Random extreme inputs inside the accepted ranges: every call returns within 15 s (the full
/// adaptive budget, 20 000 cells × 49 points, is about 1–3 s at N ≤ 5 in an optimised build;
/// the margin is for a loaded CI machine), and an
/// `Ok` is finite (those that exhaust the adaptive budget say so in `diagnostics.converged`);
/// `not_converged` is allowed but not expected.
#[test]
fn extreme_inputs_inside_the_ranges_end_quickly() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    let pick = |rng: &mut ChaCha8Rng, values: &[f64]| values[rng.random_range(0..values.len())];
    for case in 0..40 {
        let n = rng.random_range(1..6);
        let vehicles: Vec<Vehicle> = (0..n)
            .map(|i| {
                let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let coordinate = pick(&mut rng, &[0.0, 1.0, 1e3, 1e6, 1e7]);
                Vehicle::from_report(
                    i,
                    &VehicleReport {
                        fix: [
                            coordinate * rng.random_range(-1.0..1.0),
                            rng.random_range(-5.0..5.0),
                        ],
                        lane_point: [0.0, 0.0],
                        normal: [angle.cos(), angle.sin()],
                        half_width: pick(&mut rng, &[MIN_HALF_WIDTH_M, 1e-3, 1.75, 1e4]),
                        sigma: pick(&mut rng, &[0.0, 1e-3, 0.7, 1e4]),
                        two_sided: rng.random_bool(0.5),
                    },
                    &VehicleLimits::default(),
                )
                .unwrap()
            })
            .collect();
        let params = WeightedParams {
            prior: Prior {
                mean: Vector2::new(pick(&mut rng, &[0.0, 1e7, -1e7]), 0.0),
                std_m: pick(&mut rng, &[MIN_PRIOR_STD_M, 10.0, MAX_PRIOR_STD_M]),
            },
            outlier_probability: pick(&mut rng, &[0.0, 0.01, 0.999]),
            vehicle_outlier_probability: Vec::new(),
        };
        let started = Instant::now();
        let result = within(Duration::from_secs(10), move || {
            estimate_weighted(&vehicles, &params)
        });
        let took = started.elapsed();
        println!(
            "case {case}: {took:?} {:?}",
            result
                .as_ref()
                .map(|e| (e.diagnostics.rule, e.diagnostics.converged))
        );
        assert!(took < Duration::from_secs(15), "case {case}: {took:?}");
        match result {
            Ok(e) => {
                assert!(e.common_error.iter().all(|x| x.is_finite()), "case {case}");
                assert!(e.covariance.iter().all(|x| x.is_finite()), "case {case}");
            }
            Err(err) => assert_eq!(err.code(), "not_converged", "case {case}: {err}"),
        }
    }
}

/// A scene that goes to the adaptive fallback (sharp constraints, conflicting outliers) and
/// takes a while at N = 2 000.
fn heavy_scene() -> (Vec<Vehicle>, WeightedParams) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let vehicles = (0..2000)
        .map(|i| {
            let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let offset = if i % 10 == 0 { 8.0 } else { 0.0 };
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix: [offset * angle.cos(), offset * angle.sin()],
                    lane_point: [0.0, 0.0],
                    normal: [angle.cos(), angle.sin()],
                    half_width: 1.75,
                    sigma: 0.0,
                    two_sided: false,
                },
                &VehicleLimits::default(),
            )
            .unwrap()
        })
        .collect();
    (
        vehicles,
        WeightedParams {
            outlier_probability: 0.05,
            ..WeightedParams::default()
        },
    )
}

#[test]
fn a_cancelled_token_stops_the_estimator() {
    let (vehicles, params) = heavy_scene();
    let token = CancelToken::new();
    token.cancel();
    assert_eq!(
        estimate_weighted_with(&vehicles, &params, &token),
        Err(EstimatorError::Cancelled)
    );
    assert_eq!(EstimatorError::Cancelled.code(), "request_timeout");

    // Cancelled mid-way: it stops within 100 ms of the deadline, well before it would finish.
    let started = Instant::now();
    let full = estimate_weighted(&vehicles, &params);
    let full_time = started.elapsed();
    assert!(full.is_ok());
    let deadline = full_time / 4;
    let started = Instant::now();
    let result = estimate_weighted_with(&vehicles, &params, &CancelToken::with_timeout(deadline));
    let took = started.elapsed();
    assert_eq!(
        result,
        Err(EstimatorError::Cancelled),
        "full run {full_time:?}"
    );
    assert!(
        took < deadline + Duration::from_millis(100),
        "stopped after {took:?}; deadline {deadline:?}, full run {full_time:?}"
    );
}
