//! Properties of the weighted posterior on random (including extreme) input: it never fails,
//! its outputs are well formed, and it is equivariant under translations and rotations of the
//! whole scene (a metamorphic check independent of the quadrature).

use cmm_accuracy::estimator::weighted::{estimate_weighted, Prior, WeightedParams};
use cmm_accuracy::estimator::{Vehicle, VehicleLimits, VehicleReport};
use nalgebra::{Rotation2, Vector2};
use proptest::prelude::*;

mod proptest_support;
use proptest_support::deterministic;

#[derive(Debug, Clone)]
struct Report {
    fix: [f64; 2],
    lane: [f64; 2],
    angle: f64,
    half_width: f64,
    sigma: f64,
    two_sided: bool,
}

fn report() -> impl Strategy<Value = Report> {
    (
        prop::array::uniform2(-60.0..60.0f64),
        prop::array::uniform2(-50.0..50.0f64),
        0.0..std::f64::consts::TAU,
        0.2..5.0f64,
        prop_oneof![Just(0.0), 0.0..3.0f64],
        any::<bool>(),
    )
        .prop_map(|(fix, lane, angle, half_width, sigma, two_sided)| Report {
            fix,
            lane,
            angle,
            half_width,
            sigma,
            two_sided,
        })
}

fn build(reports: &[Report], shift: Vector2<f64>, rotation: f64) -> Vec<Vehicle> {
    let r = Rotation2::new(rotation);
    reports
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let fix = r * Vector2::from(p.fix) + shift;
            let lane = r * Vector2::from(p.lane);
            let normal = r * Vector2::new(p.angle.cos(), p.angle.sin());
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix: [fix.x, fix.y],
                    lane_point: [lane.x, lane.y],
                    normal: [normal.x, normal.y],
                    half_width: p.half_width,
                    sigma: p.sigma,
                    two_sided: p.two_sided,
                },
                &VehicleLimits::default(),
            )
            .unwrap()
        })
        .collect()
}

proptest! {
    #![proptest_config(deterministic(40, 23))]

    #[test]
    fn never_fails_and_is_well_formed(
        reports in prop::collection::vec(report(), 1..12),
        std_m in prop_oneof![0.1..5.0f64, 5.0..1000.0f64],
        mean in prop::array::uniform2(-20.0..20.0f64),
        eps in prop_oneof![Just(0.0), 0.0..0.5f64],
    ) {
        let vehicles = build(&reports, Vector2::zeros(), 0.0);
        let params = WeightedParams {
            prior: Prior { mean: Vector2::from(mean), std_m },
            outlier_probability: eps,
            vehicle_outlier_probability: Vec::new(),
        };
        let estimate = estimate_weighted(&vehicles, &params).unwrap();
        prop_assert!(estimate.common_error.iter().all(|v| v.is_finite()));
        let c = estimate.covariance;
        prop_assert!(c[(0, 0)] > 0.0 && c[(1, 1)] > 0.0 && c.determinant() >= -1e-12 * c.norm_squared());
        prop_assert!((c[(0, 1)] - c[(1, 0)]).abs() <= 1e-12 * c.norm());
        prop_assert_eq!(estimate.outlier_probability.len(), vehicles.len());
        for p in &estimate.outlier_probability {
            prop_assert!((0.0..=1.0).contains(p));
            if eps == 0.0 { prop_assert_eq!(*p, 0.0); }
        }
    }

    #[test]
    fn equivariant_under_translation_and_rotation(
        reports in prop::collection::vec(report(), 1..8),
        shift in prop::array::uniform2(-10.0..10.0f64),
        rotation in 0.0..std::f64::consts::TAU,
        eps in prop_oneof![Just(0.0), 0.01..0.2f64],
    ) {
        check_equivariance(&reports, shift, rotation, eps).map_err(TestCaseError::fail)?;
    }
}

/// The metamorphic check: translating and rotating the whole scene (and the prior mean) moves
/// and rotates the posterior mean and covariance alike. Both runs carry independent quadrature
/// errors, each bounded by the documented tolerances (0.05 mm for Gauss–Hermite; for the
/// adaptive rule its a-posteriori estimate, ~1e-4 m here), so 1 mm and 1 % leave a wide margin.
fn check_equivariance(
    reports: &[Report],
    shift: [f64; 2],
    rotation: f64,
    eps: f64,
) -> Result<(), String> {
    let params = WeightedParams {
        prior: Prior {
            mean: Vector2::zeros(),
            std_m: 8.0,
        },
        outlier_probability: eps,
        vehicle_outlier_probability: Vec::new(),
    };
    let base = estimate_weighted(&build(reports, Vector2::zeros(), 0.0), &params).unwrap();
    let shift = Vector2::from(shift);
    let moved_params = WeightedParams {
        prior: Prior {
            mean: shift,
            ..params.prior
        },
        ..params.clone()
    };
    let moved = estimate_weighted(&build(reports, shift, rotation), &moved_params).unwrap();
    let r = Rotation2::new(rotation);
    let expected_mean = r * base.common_error + shift;
    let expected_cov = r.matrix() * base.covariance * r.matrix().transpose();
    let mean_error = (moved.common_error - expected_mean).norm();
    if mean_error >= 1e-3 {
        return Err(format!(
            "mean {:?} vs {:?} ({mean_error:e} m)",
            moved.common_error, expected_mean
        ));
    }
    if (moved.covariance - expected_cov).norm() > 0.01 * expected_cov.norm() {
        return Err(format!(
            "covariance {:?} vs {:?}",
            moved.covariance, expected_cov
        ));
    }
    Ok(())
}

fn one_sided(
    fix: [f64; 2],
    lane: [f64; 2],
    angle: f64,
    half_width: f64,
    sigma: f64,
    two_sided: bool,
) -> Report {
    Report {
        fix,
        lane,
        angle,
        half_width,
        sigma,
        two_sided,
    }
}

/// The cases proptest once saved in `weighted_properties.proptest-regressions` (the file is no
/// longer read: persistence is off), kept as explicit checks. The third is the CI failure of
/// issue 10 item 11: 5 mm apart before a sharp constraint clipping a cell outside its nodes was
/// detected (`hidden_step` in the adaptive rule); now they agree to ~1e-5 m.
#[test]
fn formerly_failing_cases_are_equivariant() {
    let cases = [
        (
            vec![
                one_sided(
                    [0.0, 41.59071521978996],
                    [0.0, 0.0],
                    2.1742373391667584,
                    4.93057642431999,
                    0.0,
                    false,
                ),
                one_sided(
                    [-48.93560112551378, 0.0],
                    [0.0, -15.042288549687402],
                    4.734056575392609,
                    0.2,
                    0.0,
                    true,
                ),
            ],
            0.05342671598257507,
            0.0,
        ),
        (
            vec![
                one_sided(
                    [0.0, 0.0],
                    [45.05798516450602, -41.2586152820134],
                    0.0,
                    0.2,
                    0.0,
                    true,
                ),
                one_sided(
                    [41.16920704466344, 10.910804611973544],
                    [-35.33779368762578, 43.2105869563948],
                    0.6636193437938783,
                    0.2,
                    1.4768498499666929,
                    false,
                ),
            ],
            5.4855405008352776,
            0.01,
        ),
        (
            vec![
                one_sided(
                    [-8.533230788715843, 21.666174963386254],
                    [43.93645561740902, -13.644792241167027],
                    0.911363783912456,
                    0.2,
                    0.0,
                    false,
                ),
                one_sided(
                    [25.00249620856088, 0.0],
                    [8.14758782993128, 33.3156750377687],
                    2.7825746505881135,
                    0.2,
                    0.0,
                    false,
                ),
            ],
            0.8643881403853025,
            0.0,
        ),
    ];
    // Found by a run with PROPTEST_RNG_SEED=106: a one-sided lane 3.9 prior σ from the mean
    // was outside every node of Gauss–Hermite orders 4 and 6, which then agreed on the prior
    // alone (1.9 mm off); `hermite_blind` now refuses such a pair.
    let far_lane = (
        vec![one_sided(
            [-44.60957049650973, 50.07967062819025],
            [-5.712798665863912, 28.666693725442226],
            4.9713436137583145,
            0.2,
            0.0,
            false,
        )],
        6.1523488021594215,
        0.0,
    );
    for (reports, rotation, eps) in cases.into_iter().chain([far_lane]) {
        check_equivariance(&reports, [0.0, 0.0], rotation, eps).unwrap();
    }
}

#[test]
fn invalid_parameters_get_stable_codes() {
    let vehicles = build(
        &[Report {
            fix: [0.0, 0.0],
            lane: [0.0, 0.0],
            angle: 0.0,
            half_width: 2.0,
            sigma: 1.0,
            two_sided: false,
        }],
        Vector2::zeros(),
        0.0,
    );
    let code = |params: WeightedParams| estimate_weighted(&vehicles, &params).unwrap_err().code();
    let base = WeightedParams::default();
    for std_m in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let params = WeightedParams {
            prior: Prior {
                std_m,
                ..base.prior
            },
            ..base.clone()
        };
        assert_eq!(code(params), "invalid_prior");
    }
    let params = WeightedParams {
        prior: Prior {
            mean: Vector2::new(f64::NAN, 0.0),
            ..base.prior
        },
        ..base.clone()
    };
    assert_eq!(code(params), "invalid_prior");
    for eps in [-0.1, 1.0, 1.5, f64::NAN] {
        let params = WeightedParams {
            outlier_probability: eps,
            ..base.clone()
        };
        assert_eq!(code(params), "invalid_outlier_probability");
        let params = WeightedParams {
            vehicle_outlier_probability: vec![Some(eps)],
            ..base.clone()
        };
        assert_eq!(code(params), "invalid_outlier_probability");
    }
    let params = WeightedParams {
        vehicle_outlier_probability: vec![None, None],
        ..base.clone()
    };
    assert_eq!(code(params), "invalid_outlier_probability");
    assert_eq!(
        estimate_weighted(&[], &base).unwrap_err().code(),
        "no_vehicles"
    );
}

/// A per-vehicle override changes only that vehicle's mixture: with ε = 0 everywhere except a
/// far-off wrong-lane vehicle, that vehicle is flagged and its pull removed.
#[test]
fn per_vehicle_override_flags_a_bad_vehicle() {
    let square: Vec<Report> = [0.0, 0.5, 1.0, 1.5]
        .iter()
        .map(|k| {
            let angle = k * std::f64::consts::PI;
            Report {
                fix: [0.0, 0.0],
                lane: [0.0, 0.0],
                angle,
                half_width: 2.0,
                sigma: 0.3,
                two_sided: false,
            }
        })
        .collect();
    let mut reports = square.clone();
    // d = 8 − τ_x < 2 claims τ_x > 6 m: contradicts the square |τ| < 2 m.
    reports.push(Report {
        fix: [8.0, 0.0],
        lane: [0.0, 0.0],
        angle: 0.0,
        half_width: 2.0,
        sigma: 0.3,
        two_sided: false,
    });
    let vehicles = build(&reports, Vector2::zeros(), 0.0);
    let mut params = WeightedParams {
        outlier_probability: 0.0,
        ..WeightedParams::default()
    };
    let dragged = estimate_weighted(&vehicles, &params).unwrap();
    params.vehicle_outlier_probability = vec![None, None, None, None, Some(0.05)];
    let robust = estimate_weighted(&vehicles, &params).unwrap();
    let clean = estimate_weighted(
        &build(&square, Vector2::zeros(), 0.0),
        &WeightedParams {
            outlier_probability: 0.0,
            ..WeightedParams::default()
        },
    )
    .unwrap();
    assert!(
        robust.outlier_probability[4] > 0.99,
        "{:?}",
        robust.outlier_probability
    );
    assert!(robust.outlier_probability[..4].iter().all(|&p| p == 0.0));
    assert!((robust.common_error - clean.common_error).norm() < 0.01);
    assert!((dragged.common_error - clean.common_error).norm() > 1.0);
}
