//! The centroid estimator against closed forms, simulation of the real estimator, and
//! property tests (translation, rotation, permutation, redundant constraints).

use std::f64::consts::PI;

use cmm_accuracy::estimator::{
    estimate_centroid, linearized_error, Status, Vehicle, VehicleLimits, VehicleReport,
};
use nalgebra::{Matrix2, Rotation2, Vector2};
use proptest::prelude::*;

mod proptest_support;
use proptest_support::deterministic;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn vehicle(
    fix: [f64; 2],
    lane_point: [f64; 2],
    normal: [f64; 2],
    w: f64,
    sigma: f64,
    two_sided: bool,
) -> Vehicle {
    Vehicle::from_report(
        0,
        &VehicleReport {
            fix,
            lane_point,
            normal,
            half_width: w,
            sigma,
            two_sided,
        },
        &VehicleLimits::default(),
    )
    .unwrap()
}

/// Vehicles on roads with the given normal angles, true common error `tau`, lane offsets and
/// fix noise along the normal drawn from the rng.
fn scene(
    angles: &[f64],
    tau: Vector2<f64>,
    w: f64,
    sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Vehicle> {
    let noise = Normal::new(0.0, sigma.max(1e-300)).unwrap();
    angles
        .iter()
        .map(|&a| {
            let n = Vector2::new(a.cos(), a.sin());
            let lane_point = Vector2::new(
                rng.random_range(-500.0..500.0),
                rng.random_range(-500.0..500.0),
            );
            // True position inside the lane (offset along n in (−w, w)), then error.
            let inside = rng.random_range(-w..w) * 0.999;
            let along = Vector2::new(-n.y, n.x) * rng.random_range(-50.0..50.0);
            let truth = lane_point + n * inside + along;
            let fix = truth + tau + n * if sigma > 0.0 { noise.sample(rng) } else { 0.0 };
            vehicle(
                [fix.x, fix.y],
                [lane_point.x, lane_point.y],
                [n.x, n.y],
                w,
                sigma,
                false,
            )
        })
        .collect()
}

#[test]
fn two_perpendicular_two_sided_lanes_give_a_rectangle() {
    // Lane A: normal north, fix 0.7 m north of centre → τ_y ∈ (0.7 − 2, 0.7 + 2), centre 0.7.
    // Lane B: normal east, fix −0.4 m → τ_x centre −0.4. Area 4 × 6.
    let a = vehicle([10.0, 5.7], [3.0, 5.0], [0.0, 2.0], 2.0, 0.3, true);
    let b = vehicle([-0.4, 9.0], [0.0, 1.0], [5.0, 0.0], 3.0, 0.5, true);
    let e = estimate_centroid(&[a, b]);
    assert_eq!(e.status, Status::Ok);
    let c = e.common_error.unwrap();
    assert!((c - Vector2::new(-0.4, 0.7)).norm() < 1e-12, "{c:?}");
    assert!((e.area_m2.unwrap() - 24.0).abs() < 1e-9);
    // ∂c/∂d_A = (0, 1), ∂c/∂d_B = (1, 0): covariance diag(σ_B², σ_A²).
    let expected = Matrix2::new(0.25, 0.0, 0.0, 0.09);
    assert!((e.covariance.unwrap() - expected).norm() < 1e-12);
    // Corrected fixes land exactly on the lane centres' lines.
    assert!((a.fix().y - c.y - 5.0).abs() < 1e-12 && (b.fix().x - c.x).abs() < 1e-12);
}

#[test]
fn predicted_rms_matches_regular_polygon_closed_form() {
    // Ω₀ is a regular n-gon about the origin: e₀ = 0 and |J_i| = 2/n, so
    // E[e²] = n σ² (2/n)² = 4σ²/n.
    for n in [3usize, 4, 8, 50] {
        let normals: Vec<Vector2<f64>> = (0..n)
            .map(|k| {
                let a = 0.2 + 2.0 * PI * k as f64 / n as f64;
                Vector2::new(a.cos(), a.sin())
            })
            .collect();
        let lin = linearized_error(&normals, 2.0, 0.3, false).unwrap();
        assert!(lin.bias.norm() < 1e-12);
        assert!(
            (lin.mean_square_m2() - 4.0 * 0.09 / n as f64).abs() < 1e-12,
            "n={n}"
        );
    }
    // Two normals only: Ω₀ unbounded, no prediction.
    let two = [Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)];
    assert!(linearized_error(&two, 2.0, 0.3, false).is_none());
}

#[test]
fn bias_matches_triangle_closed_form() {
    // Normals at 90°, 210°, 330° plus one at 0° moves nothing symmetric; use an isosceles
    // right triangle instead: normals (1,0), (0,1), (−1,−1)/√2 with w = 1.
    // Ω₀' = {τ': τ'·n_i < 1}: x < 1, y < 1, x + y > −√2. Vertices (1,1), (1, −1−√2), (−1−√2, 1).
    let s = 2f64.sqrt();
    let normals = [
        Vector2::new(1.0, 0.0),
        Vector2::new(0.0, 1.0),
        Vector2::new(-1.0, -1.0) / s,
    ];
    let lin = linearized_error(&normals, 1.0, 0.0, false).unwrap();
    let centroid =
        (Vector2::new(1.0, 1.0) + Vector2::new(1.0, -1.0 - s) + Vector2::new(-1.0 - s, 1.0)) / 3.0;
    assert!(
        (lin.bias - centroid).norm() < 1e-12,
        "{:?} vs {centroid:?}",
        lin.bias
    );
    assert!((lin.area_m2 - 0.5 * (2.0 + s).powi(2)).abs() < 1e-12);
}

#[test]
fn covariance_matches_simulation_of_the_real_estimator() {
    // Small noise: the linearised covariance Σσ²JJᵀ must match the empirical covariance of
    // the nonlinear estimator over repeated noise draws.
    let angles: Vec<f64> = (0..12).map(|k| 0.37 * k as f64 * k as f64).collect();
    let tau = Vector2::new(1.5, -0.8);
    let sigma = 1e-3;
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let base = scene(&angles, tau, 2.0, 0.0, &mut rng);
    let reference = estimate_centroid(&base);
    assert_eq!(reference.status, Status::Ok);
    let c0 = reference.common_error.unwrap();
    let cov = reference.jacobians.iter().fold(Matrix2::zeros(), |m, j| {
        m + j * j.transpose() * sigma * sigma
    });
    let noise = Normal::new(0.0, sigma).unwrap();
    let draws = 4000;
    let mut samples = Vec::with_capacity(draws);
    for _ in 0..draws {
        let noisy: Vec<Vehicle> = base
            .iter()
            .map(|v| {
                let fix = v.fix() + v.normal() * noise.sample(&mut rng);
                let report = VehicleReport {
                    fix: [fix.x, fix.y],
                    sigma,
                    ..v.to_report()
                };
                Vehicle::from_report(0, &report, &VehicleLimits::default()).unwrap()
            })
            .collect();
        samples.push(estimate_centroid(&noisy).common_error.unwrap() - c0);
    }
    let mean: Vector2<f64> = samples.iter().sum::<Vector2<f64>>() / draws as f64;
    let empirical = samples.iter().fold(Matrix2::zeros(), |m, s| {
        m + (s - mean) * (s - mean).transpose()
    }) / (draws as f64 - 1.0);
    // Sampling error of a variance estimate is ~ sqrt(2/draws) ≈ 2.2%; allow 4 standard errors.
    let rel = (empirical - cov).norm() / cov.norm();
    assert!(
        rel < 0.09,
        "empirical {empirical:?} vs linearised {cov:?} (rel {rel})"
    );
}

#[test]
fn degenerate_configurations() {
    let v =
        |n: [f64; 2], fix: [f64; 2], two_sided| vehicle(fix, [0.0, 0.0], n, 2.0, 0.3, two_sided);
    // One vehicle, two vehicles (one-sided): unbounded.
    assert_eq!(
        estimate_centroid(&[v([0.0, 1.0], [0.0, 0.0], false)]).status,
        Status::Unbounded
    );
    let two = [
        v([0.0, 1.0], [0.0, 0.0], false),
        v([1.0, 0.0], [0.0, 0.0], false),
    ];
    assert_eq!(estimate_centroid(&two).status, Status::Unbounded);
    // Parallel roads (all normals ±east, two-sided): a strip, unbounded.
    let parallel: Vec<Vehicle> = (0..10)
        .map(|k| {
            v(
                [if k % 2 == 0 { 1.0 } else { -1.0 }, 0.0],
                [0.1 * k as f64, 0.0],
                true,
            )
        })
        .collect();
    assert_eq!(estimate_centroid(&parallel).status, Status::Unbounded);
    // All normals within one half-plane: unbounded.
    let fan: Vec<Vehicle> = (0..20)
        .map(|k| {
            let a = PI * k as f64 / 20.0;
            v([a.cos(), a.sin()], [0.0, 0.0], false)
        })
        .collect();
    assert_eq!(estimate_centroid(&fan).status, Status::Unbounded);
    // Exactly opposite constraints that touch: fixes 2 m outside each lane in opposite
    // directions make τ_x < 0 and τ_x > 0 exactly → Ω empty (it is open).
    let touching = [
        v([1.0, 0.0], [2.0, 0.0], false),   // (2 − τ_x) < 2 → τ_x > 0
        v([-1.0, 0.0], [2.0, 0.0], false),  // −(2 − τ_x) < 2 → τ_x < 4
        v([-1.0, 0.0], [-2.0, 0.0], false), // (2 + τ_x)... → −(−2 − τ_x) < 2 → τ_x < 0
        v([0.0, 1.0], [0.0, 0.0], true),
    ];
    let e = estimate_centroid(&touching);
    assert_eq!(e.status, Status::Infeasible);
    assert!(e.common_error.is_none() && e.covariance.is_none());
}

fn arb_angles() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(0.0..2.0 * PI, 4..40)
}

fn check_translation(angles: &[f64], seed: u64, vx: f64, vy: f64) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let vehicles = scene(angles, Vector2::new(0.5, 1.0), 2.0, 0.3, &mut rng);
    let base = estimate_centroid(&vehicles);
    prop_assume!(base.status == Status::Ok);
    let shift = Vector2::new(vx, vy);
    let moved: Vec<Vehicle> = vehicles
        .iter()
        .map(|v| {
            let fix = v.fix() + shift;
            let report = VehicleReport {
                fix: [fix.x, fix.y],
                ..v.to_report()
            };
            Vehicle::from_report(0, &report, &VehicleLimits::default()).unwrap()
        })
        .collect();
    let e = estimate_centroid(&moved);
    prop_assert_eq!(e.status, Status::Ok);
    let diff = e.common_error.unwrap() - base.common_error.unwrap() - shift;
    prop_assert!(diff.norm() < 1e-7 * (1.0 + shift.norm()), "diff {:?}", diff);
    let cov = base.covariance.unwrap();
    prop_assert!(
        (e.covariance.unwrap() - cov).norm() < 1e-7 * (1.0 + cov.norm()) * (1.0 + shift.norm())
    );
    Ok(())
}

fn check_rotation(angles: &[f64], seed: u64, phi: f64) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let vehicles = scene(angles, Vector2::new(-0.5, 0.2), 2.0, 0.3, &mut rng);
    let base = estimate_centroid(&vehicles);
    prop_assume!(base.status == Status::Ok);
    let r = Rotation2::new(phi);
    let rotated: Vec<Vehicle> = vehicles
        .iter()
        .map(|v| {
            let [fix, lane_point, normal] = [v.fix(), v.lane_point(), v.normal()].map(|p| {
                let q = r * p;
                [q.x, q.y]
            });
            let report = VehicleReport {
                fix,
                lane_point,
                normal,
                ..v.to_report()
            };
            Vehicle::from_report(0, &report, &VehicleLimits::default()).unwrap()
        })
        .collect();
    let e = estimate_centroid(&rotated);
    prop_assert_eq!(e.status, Status::Ok);
    let expected = r * base.common_error.unwrap();
    prop_assert!((e.common_error.unwrap() - expected).norm() < 1e-8);
    let rm = r.matrix();
    let expected_cov = rm * base.covariance.unwrap() * rm.transpose();
    prop_assert!(
        (e.covariance.unwrap() - expected_cov).norm() < 1e-9 * (1.0 + expected_cov.norm())
    );
    Ok(())
}

fn check_redundant(angles: &[f64], seed: u64, pick: usize) -> Result<(), TestCaseError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let vehicles = scene(angles, Vector2::new(0.3, -0.3), 2.0, 0.3, &mut rng);
    let base = estimate_centroid(&vehicles);
    prop_assume!(base.status == Status::Ok);
    // A copy of a vehicle with a wider lane is implied by the original.
    let mut more = vehicles.clone();
    more.push(vehicles[pick].widened(1.0).unwrap());
    let e = estimate_centroid(&more);
    prop_assert_eq!(e.status, Status::Ok);
    prop_assert!((e.common_error.unwrap() - base.common_error.unwrap()).norm() < 1e-12);
    let cov = base.covariance.unwrap();
    prop_assert!(
        (e.covariance.unwrap() - cov).norm() < 1e-12 * (1.0 + cov.norm()),
        "{:?} vs {:?}",
        e.covariance.unwrap(),
        cov
    );
    prop_assert_eq!(e.jacobians[vehicles.len()], Vector2::zeros());
    Ok(())
}

proptest! {
    #![proptest_config(deterministic(64, 22))]

    #[test]
    fn translating_every_fix_moves_the_estimate(angles in arb_angles(), seed in 0u64..1000,
                                                vx in -1e4..1e4f64, vy in -1e4..1e4f64) {
        check_translation(&angles, seed, vx, vy)?;
    }

    #[test]
    fn rotating_everything_rotates_the_estimate(angles in arb_angles(), seed in 0u64..1000, phi in 0.0..2.0 * PI) {
        check_rotation(&angles, seed, phi)?;
    }

    #[test]
    fn vehicle_order_does_not_matter(angles in arb_angles(), seed in 0u64..1000) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let vehicles = scene(&angles, Vector2::new(0.0, 0.0), 2.0, 0.3, &mut rng);
        let base = estimate_centroid(&vehicles);
        let mut reversed = vehicles.clone();
        reversed.reverse();
        let e = estimate_centroid(&reversed);
        prop_assert_eq!(e.status, base.status);
        if base.status == Status::Ok {
            prop_assert!((e.common_error.unwrap() - base.common_error.unwrap()).norm() < 1e-9);
            prop_assert!((e.area_m2.unwrap() - base.area_m2.unwrap()).abs() < 1e-9);
            // Jacobians follow their vehicles.
            let n = vehicles.len();
            for i in 0..n {
                prop_assert!((e.jacobians[n - 1 - i] - base.jacobians[i]).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn a_redundant_constraint_changes_nothing(angles in arb_angles(), seed in 0u64..1000, pick in 0usize..4) {
        check_redundant(&angles, seed, pick)?;
    }
}

#[test]
fn invalid_vehicles_are_rejected_with_stable_codes() {
    let limits = VehicleLimits::default();
    let make = |fix: [f64; 2], normal: [f64; 2], w: f64, sigma: f64| {
        Vehicle::from_report(
            3,
            &VehicleReport {
                fix,
                lane_point: [0.0, 0.0],
                normal,
                half_width: w,
                sigma,
                two_sided: false,
            },
            &limits,
        )
        .map_err(|e| e.code())
    };
    assert_eq!(make([0.0, 0.0], [0.0, 0.0], 2.0, 0.3), Err("zero_normal"));
    assert_eq!(
        make([f64::NAN, 0.0], [0.0, 1.0], 2.0, 0.3),
        Err("non_finite")
    );
    assert_eq!(
        make([0.0, 0.0], [f64::INFINITY, 1.0], 2.0, 0.3),
        Err("non_finite")
    );
    assert_eq!(
        make([0.0, 0.0], [0.0, 1.0], 0.0, 0.3),
        Err("invalid_half_width")
    );
    assert_eq!(
        make([0.0, 0.0], [0.0, 1.0], 2.0, -0.1),
        Err("invalid_sigma")
    );
    assert_eq!(make([1e8, 0.0], [0.0, 1.0], 2.0, 0.3), Err("out_of_range"));
    // Tiny and huge (finite) normals are normalised without underflow or overflow.
    let tiny = Vehicle::from_report(
        0,
        &VehicleReport {
            fix: [0.0, 0.0],
            lane_point: [0.0, 0.0],
            normal: [1e-300, 1e-300],
            half_width: 2.0,
            sigma: 0.3,
            two_sided: false,
        },
        &limits,
    )
    .unwrap();
    assert!((tiny.normal().norm() - 1.0).abs() < 1e-15);
    let huge = Vehicle::from_report(
        0,
        &VehicleReport {
            fix: [0.0, 0.0],
            lane_point: [0.0, 0.0],
            normal: [1e300, -1e300],
            half_width: 2.0,
            sigma: 0.3,
            two_sided: false,
        },
        &limits,
    )
    .unwrap();
    assert!((huge.normal().norm() - 1.0).abs() < 1e-15);
}

/// Issue 10 item 7: four lanes of half-width 5e-324 m bound a square of side 1e-323 m, whose
/// area underflows to 0. It used to be `ok` with `area_m2: 0`; zero or meaningless area
/// (below `MIN_AREA_M2` = 1e-12 m²) is `infeasible`, as the README defines it. Just above the
/// threshold the square is still `ok` with its exact area and centre.
#[test]
fn a_meaningless_polygon_is_infeasible() {
    use cmm_accuracy::estimator::centroid::MIN_AREA_M2;
    let limits = VehicleLimits::default();
    let square = |w: f64| -> Vec<Vehicle> {
        [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
            .iter()
            .enumerate()
            .map(|(i, n)| {
                Vehicle::from_report(
                    i,
                    &VehicleReport {
                        fix: [0.0, 0.0],
                        lane_point: [0.0, 0.0],
                        normal: *n,
                        half_width: w,
                        sigma: 0.0,
                        two_sided: false,
                    },
                    &limits,
                )
                .unwrap()
            })
            .collect()
    };
    for w in [5e-324, 1e-200, 1e-7, 0.49e-6] {
        let e = estimate_centroid(&square(w));
        assert_eq!(e.status, Status::Infeasible, "w = {w:e}");
        assert!(e.common_error.is_none() && e.area_m2.is_none(), "w = {w:e}");
    }
    // Side 2w: area 4w² = 1.21e-12 m² > MIN_AREA_M2.
    let w = 0.55e-6;
    let e = estimate_centroid(&square(w));
    assert_eq!(e.status, Status::Ok);
    let area = e.area_m2.unwrap();
    assert!((area - 4.0 * w * w).abs() <= 1e-9 * area && area > MIN_AREA_M2);
    assert!(e.common_error.unwrap().norm() < 1e-15);
}

/// The cases proptest once saved in `estimator_centroid.proptest-regressions` (the file is no
/// longer read: persistence is off), replayed; a case whose scene is not `ok` is skipped as
/// the property would (`prop_assume!`).
#[test]
fn formerly_saved_cases_still_hold() {
    let replay = |result: Result<(), TestCaseError>| match result {
        Ok(()) | Err(TestCaseError::Reject(_)) => {}
        Err(e) => panic!("{e}"),
    };
    let mut a = vec![0.0; 24];
    a[5] = 4.464382121824939;
    a[14] = 2.5454405157361712;
    replay(check_translation(&a, 201, 0.0, -1283.4529217296551));
    let mut a = vec![0.0; 29];
    for (i, v) in [
        (0, 2.2311118077268137),
        (1, 2.914136427543489),
        (3, 1.3967234603492766),
        (7, 5.62352931972285),
        (9, 0.1880437517229071),
        (16, 3.3160676733296226),
        (28, 2.979691819139952),
    ] {
        a[i] = v;
    }
    replay(check_redundant(&a, 868, 1));
    let mut a = vec![0.0; 33];
    for (i, v) in [
        (2, 2.509994289919764),
        (15, 2.0822869508726787),
        (30, 4.266149742003749),
        (32, 5.652333905101921),
    ] {
        a[i] = v;
    }
    replay(check_rotation(&a, 183, 4.1813715015299024));
}
