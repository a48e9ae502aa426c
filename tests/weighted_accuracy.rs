//! The weighted posterior against brute-force fine-grid integration of the same model, written
//! independently here (Φ from libm's erfc, not the estimator's log Φ, midpoint rule on a 1 200 × 1 200 grid over a box
//! found by a coarse scan). Requirement (issue 4): mean within 1 mm, covariance within 1 %.

use std::f64::consts::{FRAC_1_SQRT_2, PI};

use cmm_accuracy::cancel::CancelToken;
use cmm_accuracy::estimator::weighted::{
    estimate_weighted, estimate_weighted_mean_to, Prior, QuadratureRule, Tolerances,
    WeightedEstimate, WeightedParams, BROAD_CORRIDOR_M, SIGMA_FLOOR_M,
};
use cmm_accuracy::estimator::{estimate_centroid, Status, Vehicle, VehicleLimits, VehicleReport};
use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x * FRAC_1_SQRT_2)
}

/// Per-vehicle mixture likelihood `(1 − ε) L + ε c` and its outlier responsibility.
fn mixture(v: &Vehicle, eps: f64, tau: &Vector2<f64>) -> (f64, f64) {
    let sigma = v.sigma().max(SIGMA_FLOOR_M);
    let d = (v.fix() - tau - v.lane_point()).dot(&v.normal());
    let mut l = cdf((v.half_width() - d) / sigma);
    if v.two_sided() {
        l -= cdf((-v.half_width() - d) / sigma);
    }
    let c = (2.0 * v.half_width() / BROAD_CORRIDOR_M).min(1.0);
    let m = (1.0 - eps) * l + eps * c;
    (m, if m > 0.0 { eps * c / m } else { 1.0 })
}

fn log_density(vehicles: &[Vehicle], eps: f64, prior: &Prior, tau: &Vector2<f64>) -> f64 {
    let mut total = -0.5 * (tau - prior.mean).norm_squared() / prior.std_m.powi(2);
    for v in vehicles {
        total += mixture(v, eps, tau).0.ln();
    }
    total
}

struct Reference {
    mean: Vector2<f64>,
    covariance: Matrix2<f64>,
    outlier: Vec<f64>,
}

fn grid_moments(
    vehicles: &[Vehicle],
    eps: f64,
    prior: &Prior,
    low: Vector2<f64>,
    high: Vector2<f64>,
    n: usize,
    with_outliers: bool,
) -> (Reference, Vec<(Vector2<f64>, f64)>) {
    let h = (high - low) / n as f64;
    let mut points = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            let tau = low + Vector2::new((i as f64 + 0.5) * h.x, (j as f64 + 0.5) * h.y);
            points.push((tau, log_density(vehicles, eps, prior, &tau)));
        }
    }
    let top = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    assert!(top.is_finite(), "reference density underflowed everywhere");
    let (mut mass, mut first, mut second) = (0.0, Vector2::zeros(), Matrix2::zeros());
    let mut outlier = vec![0.0; vehicles.len()];
    for (tau, l) in &points {
        let w = (l - top).exp();
        mass += w;
        first += tau * w;
        second += tau * tau.transpose() * w;
        if with_outliers && w > 1e-18 {
            for (k, v) in vehicles.iter().enumerate() {
                outlier[k] += w * mixture(v, eps, tau).1;
            }
        }
    }
    let mean = first / mass;
    let covariance = second / mass - mean * mean.transpose();
    let outlier = outlier.iter().map(|o| o / mass).collect();
    (
        Reference {
            mean,
            covariance,
            outlier,
        },
        points,
    )
}

/// Two passes: a coarse scan of `[−scan, scan]²` locates the `max − 40` level set, then a fine
/// grid over its bounding box (widened by two coarse cells).
fn brute_force(vehicles: &[Vehicle], eps: f64, prior: &Prior, scan: f64) -> Reference {
    brute_force_around(vehicles, eps, prior, Vector2::zeros(), scan, 300, 1200)
}

/// [`brute_force`] over `center ± scan` with the given coarse and fine resolutions.
fn brute_force_around(
    vehicles: &[Vehicle],
    eps: f64,
    prior: &Prior,
    center: Vector2<f64>,
    scan: f64,
    coarse_n: usize,
    fine_n: usize,
) -> Reference {
    let (_, points) = grid_moments(
        vehicles,
        eps,
        prior,
        center - Vector2::repeat(scan),
        center + Vector2::repeat(scan),
        coarse_n,
        false,
    );
    let top = points.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
    let cell = 2.0 * scan / coarse_n as f64;
    let mut low = Vector2::repeat(f64::INFINITY);
    let mut high = Vector2::repeat(f64::NEG_INFINITY);
    for (tau, l) in &points {
        if *l > top - 40.0 {
            low = low.inf(tau);
            high = high.sup(tau);
        }
    }
    low -= Vector2::repeat(2.0 * cell);
    high += Vector2::repeat(2.0 * cell);
    grid_moments(vehicles, eps, prior, low, high, fine_n, eps > 0.0).0
}

fn random_vehicles(
    rng: &mut ChaCha8Rng,
    count: usize,
    sigma: f64,
    two_sided: bool,
    truth: Vector2<f64>,
) -> Vec<Vehicle> {
    let w = 2.0;
    (0..count)
        .map(|i| {
            let angle: f64 = rng.random_range(0.0..2.0 * PI);
            let normal = Vector2::new(angle.cos(), angle.sin());
            let lane_point =
                Vector2::new(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0));
            let inside: f64 = rng.random_range(-w..w);
            let noise: f64 = sigma * rng.sample::<f64, _>(rand_distr::StandardNormal);
            let fix = lane_point + normal * (inside + noise) + truth;
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix: [fix.x, fix.y],
                    lane_point: [lane_point.x, lane_point.y],
                    normal: [normal.x, normal.y],
                    half_width: w,
                    sigma,
                    two_sided,
                },
                &VehicleLimits::default(),
            )
            .unwrap()
        })
        .collect()
}

fn check(name: &str, vehicles: &[Vehicle], eps: f64, prior: Prior, scan: f64) {
    let reference = brute_force(vehicles, eps, &prior, scan);
    check_against(name, vehicles, eps, prior, &reference);
}

/// Runs the estimator and checks it against `reference`; returns the estimate.
fn check_against(
    name: &str,
    vehicles: &[Vehicle],
    eps: f64,
    prior: Prior,
    reference: &Reference,
) -> WeightedEstimate {
    let params = WeightedParams {
        prior,
        outlier_probability: eps,
        vehicle_outlier_probability: Vec::new(),
    };
    let estimate = estimate_weighted(vehicles, &params).unwrap();
    let mean_error = (estimate.common_error - reference.mean).norm();
    let covariance_error =
        (estimate.covariance - reference.covariance).norm() / reference.covariance.norm();
    println!(
        "{name}: rule {:?}, mean error {:.2e} m, covariance error {:.2e}, reported {:.1e} m / {:.1e}",
        estimate.diagnostics.rule,
        mean_error,
        covariance_error,
        estimate.diagnostics.mean_error_estimate_m,
        estimate.diagnostics.covariance_relative_error_estimate
    );
    println!(
        "{name}: ours {:?} {:?} mode {:?}; reference {:?} {:?}",
        estimate.common_error,
        estimate.covariance,
        estimate.diagnostics.mode,
        reference.mean,
        reference.covariance
    );
    assert!(
        mean_error < 1e-3,
        "{name}: mean {:?} vs {:?}",
        estimate.common_error,
        reference.mean
    );
    assert!(
        covariance_error < 0.01,
        "{name}: covariance {:?} vs {:?}",
        estimate.covariance,
        reference.covariance
    );
    if eps > 0.0 {
        for (k, (got, want)) in estimate
            .outlier_probability
            .iter()
            .zip(&reference.outlier)
            .enumerate()
        {
            assert!(
                (got - want).abs() < 2e-3,
                "{name}: vehicle {k} outlier {got} vs {want}"
            );
        }
    }
    estimate
}

fn prior(std_m: f64) -> Prior {
    Prior {
        mean: Vector2::zeros(),
        std_m,
    }
}

#[test]
fn few_vehicles_one_sided() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let vehicles = random_vehicles(&mut rng, 3, 1.0, false, Vector2::new(1.0, -0.5));
    check("three one-sided", &vehicles, 0.0, prior(3.0), 20.0);
}

#[test]
fn single_vehicle_unbounded() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let vehicles = random_vehicles(&mut rng, 1, 0.5, false, Vector2::new(0.5, 0.5));
    check("one vehicle", &vehicles, 0.0, prior(2.0), 15.0);
}

#[test]
fn many_vehicles_uniform_roads() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let vehicles = random_vehicles(&mut rng, 64, 1.0, false, Vector2::new(-2.0, 1.0));
    check("64 one-sided", &vehicles, 0.0, prior(10.0), 15.0);
}

#[test]
fn two_sided_lanes() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let vehicles = random_vehicles(&mut rng, 8, 0.5, true, Vector2::new(1.5, 2.0));
    check("8 two-sided", &vehicles, 0.0, prior(10.0), 15.0);
}

#[test]
fn sharp_constraints_flat_prior() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let vehicles = random_vehicles(&mut rng, 8, 0.05, false, Vector2::zeros());
    // Bounded Ω, so that the flat-prior posterior lies inside the reference's scan box.
    let centroid = estimate_centroid(&vehicles);
    println!(
        "sharp: centroid {:?} area {:?}",
        centroid.common_error, centroid.area_m2
    );
    assert_eq!(centroid.status, Status::Ok);
    check("8 sharp", &vehicles, 0.0, prior(100.0), 30.0);
}

#[test]
fn infeasible_constraints() {
    // Two opposite lanes whose constraints contradict by 1 m, plus two cross roads.
    let limits = VehicleLimits::default();
    let make = |i, fix: [f64; 2], normal: [f64; 2]| {
        Vehicle::from_report(
            i,
            &VehicleReport {
                fix,
                lane_point: [0.0, 0.0],
                normal,
                half_width: 2.0,
                sigma: 0.3,
                two_sided: false,
            },
            &limits,
        )
        .unwrap()
    };
    let vehicles = vec![
        make(0, [2.5, 0.0], [1.0, 0.0]),
        make(1, [-2.5, 0.0], [-1.0, 0.0]),
        make(2, [0.0, 0.3], [0.0, 1.0]),
        make(3, [0.0, -0.2], [0.0, -1.0]),
    ];
    let estimate = estimate_weighted(&vehicles, &WeightedParams::default()).unwrap();
    assert!(!estimate.feasible);
    check("infeasible", &vehicles, 0.0, prior(10.0), 15.0);
}

#[test]
fn wrong_lane_outliers() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut vehicles = random_vehicles(&mut rng, 12, 0.3, true, Vector2::new(0.5, 0.0));
    for v in vehicles.iter_mut().take(2) {
        let lane = v.lane_point() - v.normal() * 4.0; // matched to the neighbouring lane
        let report = VehicleReport {
            lane_point: [lane.x, lane.y],
            ..v.to_report()
        };
        *v = Vehicle::from_report(0, &report, &VehicleLimits::default()).unwrap();
    }
    check("outliers eps=0.05", &vehicles, 0.05, prior(10.0), 15.0);
    check("outliers eps=0", &vehicles, 0.0, prior(10.0), 15.0);
}

#[test]
fn adaptive_path_is_exercised() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let vehicles = random_vehicles(&mut rng, 8, 0.05, false, Vector2::zeros());
    let params = WeightedParams {
        prior: prior(100.0),
        outlier_probability: 0.0,
        vehicle_outlier_probability: Vec::new(),
    };
    let estimate = estimate_weighted(&vehicles, &params).unwrap();
    assert!(matches!(
        estimate.diagnostics.rule,
        QuadratureRule::Adaptive { .. }
    ));
    assert!(estimate.diagnostics.converged);
}

/// A realised draw as `/accuracy` makes it (`traffic::realised`, rewritten here): the common
/// error τ from the prior N(0, (10 m)² I), uniform normals, each vehicle on its lane centre
/// with noise σ along its normal, one-sided lanes with w = 2 m.
fn realised_vehicles(
    rng: &mut ChaCha8Rng,
    count: usize,
    sigma: f64,
) -> (Vec<Vehicle>, Vector2<f64>) {
    let normal_draw = |rng: &mut ChaCha8Rng| rng.sample::<f64, _>(rand_distr::StandardNormal);
    let truth = Vector2::new(10.0 * normal_draw(rng), 10.0 * normal_draw(rng));
    let vehicles = (0..count)
        .map(|i| {
            let angle: f64 = rng.random_range(0.0..2.0 * PI);
            let normal = Vector2::new(angle.cos(), angle.sin());
            let fix = truth + normal * (sigma * normal_draw(rng));
            Vehicle::from_report(
                i,
                &VehicleReport {
                    fix: [fix.x, fix.y],
                    lane_point: [0.0, 0.0],
                    normal: [normal.x, normal.y],
                    half_width: 2.0,
                    sigma,
                    two_sided: false,
                },
                &VehicleLimits::default(),
            )
            .unwrap()
        })
        .collect();
    (vehicles, truth)
}

/// The expansion fast path (many vehicles, σ² = 0.5 m²: the default `/accuracy` draw) against
/// brute force, with and without outliers; it must be the path taken there.
#[test]
fn many_vehicle_realised_draws_take_the_expansion_path() {
    for (seed, count, eps) in [
        (11, 2000, 0.01),
        (12, 2000, 0.0),
        (13, 1000, 0.01),
        (15, 500, 0.0),
        (16, 256, 0.01),
        (17, 256, 0.0),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (vehicles, truth) = realised_vehicles(&mut rng, count, 0.5f64.sqrt());
        let reference = brute_force_around(&vehicles, eps, &prior(10.0), truth, 3.0, 120, 240);
        let name = format!("realised N = {count}, eps = {eps}");
        let estimate = check_against(&name, &vehicles, eps, prior(10.0), &reference);
        assert!(
            matches!(estimate.diagnostics.rule, QuadratureRule::Expansion { .. }),
            "{name}: {:?}",
            estimate.diagnostics.rule
        );
    }
}

/// Realised draws with few to moderately many vehicles (N = 8 to 150, σ² = 0.5 m²), where
/// the posterior is not near-Gaussian and the exact Gauss–Hermite ladder or the adaptive
/// cells run, with every factor read from its table (`weighted/table.rs`: all vehicles share
/// w, σ and ε): against brute force, which evaluates Φ with libm's erfc directly.
#[test]
fn tabulated_factors_match_brute_force_at_small_and_moderate_n() {
    for (seed, count, eps) in [
        (21, 8, 0.01),
        (22, 12, 0.01),
        (23, 12, 0.0),
        (24, 30, 0.01),
        (25, 50, 0.01),
        (26, 50, 0.0),
        (27, 100, 0.01),
        (28, 150, 0.01),
        (29, 160, 0.01),
        (30, 200, 0.01),
        (31, 200, 0.0),
        (32, 250, 0.01),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (vehicles, truth) = realised_vehicles(&mut rng, count, 0.5f64.sqrt());
        let reference = brute_force_around(&vehicles, eps, &prior(10.0), truth, 6.0, 120, 300);
        let name = format!("realised N = {count}, eps = {eps}");
        check_against(&name, &vehicles, eps, prior(10.0), &reference);
    }
}

/// Fewer than 8 vehicles: the posterior's only class is tabulated too (its largest class
/// always is), and the adaptive cubature reads every factor from the table. Brute force over
/// a box of ±60 m, where the prior N(0, (10 m)²) has fallen by 18 nats.
#[test]
fn tabulated_factors_match_brute_force_with_few_vehicles() {
    for (seed, count, eps) in [(41, 3, 0.01), (42, 5, 0.01), (43, 7, 0.0)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (vehicles, _) = realised_vehicles(&mut rng, count, 0.5f64.sqrt());
        check(
            &format!("realised N = {count}, eps = {eps}"),
            &vehicles,
            eps,
            prior(10.0),
            60.0,
        );
    }
}

/// The looser tolerances of the `/accuracy` draws ([`Tolerances::PREDICTION`]: 1 mm between
/// rules, an adaptive stop at 1e-4 of the mass) on realised draws with N = 3 to 50, where the
/// adaptive cubature and the Gauss–Hermite ladder run: the mean within 1 cm of brute force
/// (measured worst 4.5 mm against the estimate's own tolerances, over 64 draws per N), and
/// the adaptive path taken at the smallest N.
#[test]
fn prediction_tolerances_keep_the_mean_within_a_centimetre() {
    let mut adaptive = 0;
    for (seed, count) in [
        (51, 3),
        (52, 5),
        (53, 8),
        (54, 12),
        (55, 20),
        (56, 30),
        (57, 50),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (vehicles, _) = realised_vehicles(&mut rng, count, 0.5f64.sqrt());
        let params = WeightedParams::default();
        let reference = brute_force(&vehicles, params.outlier_probability, &params.prior, 60.0);
        let estimate = estimate_weighted_mean_to(
            &vehicles,
            &params,
            &Tolerances::PREDICTION,
            &CancelToken::never(),
        )
        .unwrap();
        let error = (estimate.common_error - reference.mean).norm();
        println!(
            "prediction tolerances, N = {count}: rule {:?}, mean error {error:.2e} m, reported {:.1e} m",
            estimate.diagnostics.rule, estimate.diagnostics.mean_error_estimate_m
        );
        assert!(
            error < 1e-2,
            "N = {count}: mean {:?} vs {:?}",
            estimate.common_error,
            reference.mean
        );
        if matches!(estimate.diagnostics.rule, QuadratureRule::Adaptive { .. }) {
            adaptive += 1;
        }
    }
    assert!(
        adaptive >= 3,
        "the adaptive path ran in only {adaptive} cases"
    );
}

/// One sharp vehicle (σ = 2 cm) whose lane edge passes through the posterior of 2 000 soft
/// ones: the fast path must evaluate it exactly (or refuse), never smooth it over.
#[test]
fn expansion_keeps_a_sharp_vehicle_exact() {
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let (mut vehicles, truth) = realised_vehicles(&mut rng, 2000, 0.5f64.sqrt());
    let soft = brute_force_around(&vehicles, 0.01, &prior(10.0), truth, 3.0, 120, 240);
    // A one-sided lane facing east whose edge (d = w) lies 1 cm east of the soft mean: it
    // cuts the posterior in half.
    let normal = Vector2::new(1.0, 0.0);
    let edge = soft.mean.x + 0.01;
    let fix = Vector2::new(edge + 2.0, soft.mean.y);
    vehicles.push(
        Vehicle::from_report(
            vehicles.len(),
            &VehicleReport {
                fix: [fix.x, fix.y],
                lane_point: [0.0, 0.0],
                normal: [normal.x, normal.y],
                half_width: 2.0,
                sigma: 0.02,
                two_sided: false,
            },
            &VehicleLimits::default(),
        )
        .unwrap(),
    );
    let reference = brute_force_around(&vehicles, 0.01, &prior(10.0), truth, 3.0, 120, 400);
    assert!(
        (reference.mean - soft.mean).norm() > 5e-3,
        "the sharp lane must move the mean: {:?} vs {:?}",
        reference.mean,
        soft.mean
    );
    let estimate = check_against("one sharp lane", &vehicles, 0.01, prior(10.0), &reference);
    if let QuadratureRule::Expansion { sharp, .. } = estimate.diagnostics.rule {
        assert!(sharp >= 1, "the sharp lane was expanded");
    }
}
