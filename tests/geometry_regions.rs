//! Ω₀'s moments from the sort by regions (`estimate_centroid` of one-sided lanes of one
//! half-width, from 32 768 lanes on) against the closed form of the circumscribed polygon
//! and against `linearized_error_for` (one counting sort over all lines): crowded buckets
//! (equal normals, around the 32 lines up to which one insertion pass orders a region),
//! regions of thousands of lines (normals in four narrow clusters), σ per lane and one σ,
//! and each side of the switch to regions.

use std::f64::consts::PI;

use cmm_accuracy::estimator::{
    estimate_centroid, linearized_error_for, Vehicle, VehicleLimits, VehicleReport,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod closed_form_support;
use closed_form_support::{circumscribed_closed_form, outward_angles};

/// Half-width of every lane, metres.
const W: f64 = 2.0;

/// One-sided lanes of half-width [`W`] with outward normals at these angles (radians) and
/// these σ; fixes on their lane points, so that Ω is Ω₀.
fn lanes(angles: &[f64], sigmas: &[f64]) -> Vec<Vehicle> {
    let mut rng = ChaCha8Rng::seed_from_u64(angles.len() as u64);
    angles
        .iter()
        .zip(sigmas)
        .map(|(&angle, &sigma)| {
            let lane = [
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
            ];
            let report = VehicleReport {
                fix: lane,
                lane_point: lane,
                normal: [angle.cos(), angle.sin()],
                half_width: W,
                sigma,
                two_sided: false,
            };
            Vehicle::from_report(0, &report, &VehicleLimits::default()).expect("valid vehicle")
        })
        .collect()
}

/// `predicted_rms_m` of `estimate_centroid` against the closed form (Ω₀'s half-planes are
/// `−n_i·τ < w`: normals `−n_i`, and `rms² = |c|² + Σ σ_i² |J_i|²`), and against
/// [`linearized_error_for`]; `area_tol` is the closed form's relative tolerance on the area.
fn check(vehicles: &[Vehicle], area_tol: f64, case: &str) {
    let angles = outward_angles(vehicles);
    let (area, centroid, _, noise) = circumscribed_closed_form(angles, W);
    let lin = linearized_error_for(vehicles).expect("bounded");
    assert!((lin.area_m2 - area).abs() < area_tol * area, "{case}");
    let expected = (centroid.norm_squared() + noise).sqrt();
    let predicted = estimate_centroid(vehicles)
        .predicted_rms_m
        .expect("bounded");
    assert!(
        (predicted - expected).abs() < 1e-9 * expected,
        "{case}: {predicted} against {expected}"
    );
    let global = lin.mean_square_m2().sqrt();
    assert!(
        (predicted - global).abs() < 1e-12 * global,
        "{case}: {predicted} against {global}"
    );
}

/// σ per lane (0.1 to 1 m) or one σ (0.3 m).
fn sigmas(n: usize, common: bool, rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..n)
        .map(|_| {
            if common {
                0.3
            } else {
                rng.random_range(0.1..1.0)
            }
        })
        .collect()
}

/// Uniformly random directions, the first `k` of them equal (one crowded bucket, whose
/// first lane in input order carries the edge's σ), in input order and reversed.
#[test]
fn a_crowded_bucket_matches_the_closed_form() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for n in [32_767usize, 32_768, 40_000] {
        for k in [1usize, 31, 32, 33, 40, 3000] {
            for common in [true, false] {
                let mut angles: Vec<f64> =
                    (0..n).map(|_| rng.random_range(0.0..2.0 * PI)).collect();
                let first = angles[0];
                angles[..k].fill(first);
                let sigmas = sigmas(n, common, &mut rng);
                let mut vehicles = lanes(&angles, &sigmas);
                let case = format!("n = {n}, k = {k}, one σ: {common}");
                check(&vehicles, 1e-12, &case);
                vehicles.reverse();
                check(&vehicles, 1e-12, &format!("{case}, reversed"));
            }
        }
    }
}

/// Normals in four clusters 1e-6 rad wide (2e-10 rad apart, far above the 1e-12 at which
/// keys merge), in random order: each cluster's region holds a quarter of the lanes, in
/// many blocks, and its buckets are crowded. Edges 2e-10 rad long are computed from the
/// cross product of nearly parallel normals (absolute error ~1e-16 each), hence 1e-10 on
/// the area.
#[test]
fn regions_of_thousands_of_lines_match_the_closed_form() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for n in [32_768usize, 40_000] {
        for common in [true, false] {
            let mut angles: Vec<f64> = (0..n)
                .map(|i| (i % 4) as f64 * PI / 2.0 + 0.3 + (i / 4) as f64 * 2e-10)
                .collect();
            for i in (1..n).rev() {
                angles.swap(i, rng.random_range(0..=i));
            }
            let sigmas = sigmas(n, common, &mut rng);
            check(
                &lanes(&angles, &sigmas),
                1e-10,
                &format!("n = {n}, one σ: {common}"),
            );
        }
    }
}
