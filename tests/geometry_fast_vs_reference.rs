//! The near-linear half-plane intersection (`intersect_half_planes`, with pruning, bucket sort
//! and the tangent-circle case) against the classic O(N log N) angle sort and deque sweep it
//! replaced (`intersect_half_planes_reference`), and `estimate_centroid` against an estimate
//! assembled here from the reference polygon: seeded proptests on random configurations,
//! including degenerate ones (parallel and duplicate constraints, empty and unbounded Ω,
//! areas near `MIN_AREA_M2`, equal offsets, far-away polygons).

use std::collections::HashMap;
use std::f64::consts::PI;

use cmm_accuracy::estimator::centroid::MIN_AREA_M2;
use cmm_accuracy::estimator::{
    estimate_centroid, linearized_error_for, Status, Vehicle, VehicleLimits, VehicleReport,
};
use cmm_accuracy::geometry::{
    intersect_half_planes, intersect_half_planes_reference, ConvexPolygon, HalfPlane, Intersection,
};
use nalgebra::{Matrix2, Vector2};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod closed_form_support;
mod proptest_support;
use closed_form_support::{circumscribed_closed_form, outward_angles};
use proptest_support::deterministic;

fn unit(angle: f64) -> Vector2<f64> {
    Vector2::new(angle.cos(), angle.sin())
}

/// Half-planes of one of eight kinds, from a ChaCha stream.
fn planes(kind: u8, n: usize, seed: u64) -> Vec<HalfPlane> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centre = Vector2::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
    let plane = |normal: Vector2<f64>, slack: f64, tag: usize| HalfPlane {
        normal,
        offset: slack + normal.dot(&centre),
        tag,
    };
    let mut out: Vec<HalfPlane> = Vec::with_capacity(n + 8);
    match kind {
        // Random directions and offsets about a random centre.
        0 => {
            for k in 0..n {
                out.push(plane(
                    unit(rng.random_range(0.0..2.0 * PI)),
                    rng.random_range(0.5..3.0),
                    k,
                ));
            }
        }
        // Like the estimator's noisy Ω at large N: slack w − noise, most lines redundant.
        1 => {
            for k in 0..n * 8 {
                out.push(plane(
                    unit(rng.random_range(0.0..2.0 * PI)),
                    2.0 - rng.random_range(-1.5..1.5),
                    k,
                ));
            }
        }
        // Equal offsets (tangents to one circle about the origin), with duplicate normals.
        2 => {
            let w = rng.random_range(0.1..10.0);
            for k in 0..n {
                let normal = if k > 2 && rng.random_bool(0.2) {
                    out[rng.random_range(0..k)].normal
                } else {
                    unit(rng.random_range(0.0..2.0 * PI))
                };
                out.push(HalfPlane {
                    normal,
                    offset: w,
                    tag: k,
                });
            }
        }
        // Few directions, several parallel offsets each, exact duplicates.
        3 => {
            let directions: Vec<Vector2<f64>> = (0..rng.random_range(3..8))
                .map(|_| unit(rng.random_range(0.0..2.0 * PI)))
                .collect();
            for k in 0..n {
                let normal = directions[k % directions.len()];
                let slack = [1.0, 1.5, rng.random_range(0.5..3.0)][rng.random_range(0..3)];
                out.push(plane(normal, slack, k));
            }
        }
        // Empty: random lines plus a strip of negative width.
        4 => {
            for k in 0..n {
                out.push(plane(
                    unit(rng.random_range(0.0..2.0 * PI)),
                    rng.random_range(0.5..3.0),
                    k,
                ));
            }
            let normal = unit(rng.random_range(0.0..2.0 * PI));
            let gap = [0.0, 1e-9, 0.3][rng.random_range(0..3)];
            out.push(plane(normal, 0.2, n));
            out.push(plane(-normal, -0.2 - gap, n + 1));
        }
        // Unbounded: every normal in a half-circle (closed, when an end is hit exactly).
        5 => {
            let start = rng.random_range(0.0..2.0 * PI);
            for k in 0..n {
                let a = if k < 2 {
                    start + PI * k as f64
                } else {
                    start + rng.random_range(0.0..PI)
                };
                out.push(plane(unit(a), rng.random_range(0.5..3.0), k));
            }
        }
        // A square of side near 1e-6 (area near 1e-12) among redundant lines.
        6 => {
            let side = 1e-6 * rng.random_range(0.99..1.01);
            let turn = rng.random_range(0.0..PI);
            for k in 0..4 {
                out.push(plane(unit(turn + PI / 2.0 * k as f64), side / 2.0, k));
            }
            for k in 4..n.max(4) {
                out.push(plane(
                    unit(rng.random_range(0.0..2.0 * PI)),
                    rng.random_range(1e-6..3.0),
                    k,
                ));
            }
        }
        // Far from the origin: offsets near 1e5, polygon of size 1.
        _ => {
            let far = Vector2::new(1e5, -7e4);
            for k in 0..n {
                let normal = unit(rng.random_range(0.0..2.0 * PI));
                out.push(HalfPlane {
                    normal,
                    offset: rng.random_range(0.5..3.0) + normal.dot(&far),
                    tag: k,
                });
            }
        }
    }
    out
}

/// `∂c/∂b` summed per group of identical half-planes (which of them carries an edge is
/// unspecified), keyed by the group's smallest tag.
fn jacobian_by_group(
    planes: &[HalfPlane],
    polygon: &ConvexPolygon,
) -> HashMap<usize, Vector2<f64>> {
    let mut group: HashMap<usize, usize> = HashMap::new();
    let mut first: HashMap<(u64, u64, u64), usize> = HashMap::new();
    for h in planes {
        let key = (
            h.normal.x.to_bits(),
            h.normal.y.to_bits(),
            h.offset.to_bits(),
        );
        let leader = *first.entry(key).or_insert(h.tag);
        group.insert(h.tag, leader);
    }
    let mut sums: HashMap<usize, Vector2<f64>> = HashMap::new();
    for (tag, j) in polygon.centroid_offset_jacobian() {
        *sums.entry(group[&tag]).or_insert_with(Vector2::zeros) += j;
    }
    sums
}

/// Compares the two algorithms. Areas and centroids agree to 1e-9 of the polygon's size (plus
/// the rounding of its coordinates); per-edge Jacobians to `jacobian_tol` × the largest, and
/// always `Σ |∂c/∂b|²` (eq. 24's noise term) to 1e-6. Nearly parallel neighbours make single
/// edges ill-conditioned (a vertex moves by ε / angle), so at large N the sum is the test.
fn compare(planes: &[HalfPlane], jacobian_tol: Option<f64>) -> Result<(), TestCaseError> {
    let fast = intersect_half_planes(planes);
    let reference = intersect_half_planes_reference(planes);
    match (&fast, &reference) {
        (Intersection::Bounded(f), Intersection::Bounded(r)) => {
            let size = r
                .vertices
                .iter()
                .map(|v| (v - r.centroid()).norm())
                .fold(0.0, f64::max);
            let tol = 1e-9 * size + 1e-12 * (1.0 + r.centroid().norm());
            prop_assert!(
                (f.area() - r.area()).abs() <= 1e-9 * r.area() + tol * size,
                "area {} against {}",
                f.area(),
                r.area()
            );
            prop_assert!(
                (f.centroid() - r.centroid()).norm() <= tol,
                "centroid {:?} against {:?}",
                f.centroid(),
                r.centroid()
            );
            let (jf, jr) = (jacobian_by_group(planes, f), jacobian_by_group(planes, r));
            let largest = jr.values().map(|j| j.norm()).fold(0.0, f64::max);
            let square_sum = |j: &HashMap<usize, Vector2<f64>>| -> f64 {
                j.values().map(|j| j.norm_squared()).sum()
            };
            prop_assert!(
                (square_sum(&jf) - square_sum(&jr)).abs() <= 1e-6 * square_sum(&jr),
                "noise terms {} against {}",
                square_sum(&jf),
                square_sum(&jr)
            );
            let Some(jacobian_tol) = jacobian_tol else {
                return Ok(());
            };
            for tag in jf.keys().chain(jr.keys()) {
                let a = jf.get(tag).copied().unwrap_or_else(Vector2::zeros);
                let b = jr.get(tag).copied().unwrap_or_else(Vector2::zeros);
                prop_assert!(
                    (a - b).norm() <= jacobian_tol * largest,
                    "tag {tag}: {a:?} against {b:?}"
                );
            }
        }
        (f, r) => prop_assert_eq!(f, r),
    }
    Ok(())
}

/// How [`vehicles`] picks half-widths and σ.
#[derive(Debug, Clone, Copy)]
struct Widths {
    /// All half-widths 2 m (Ω₀ circumscribes a circle) instead of 0.5 to 3 m.
    equal: bool,
    /// All σ 0.3 m instead of 0.3 m or 0.1 to 1 m.
    common_sigma: bool,
}

const MIXED: Widths = Widths {
    equal: false,
    common_sigma: false,
};

/// One-sided and two-sided vehicles whose half-planes are those of `planes(kind, ..)` (tags
/// follow the vehicle order), σ from 0.1 to 1 m.
fn vehicles(kind: u8, n: usize, seed: u64, two_sided: bool, widths: Widths) -> Vec<Vehicle> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    planes(kind, n, seed)
        .into_iter()
        .map(|h| {
            // −n·τ < w − d with n = −h.normal: w − d = h.offset.
            let normal = -h.normal;
            let w = rng.random_range(0.5..3.0);
            let w = if widths.equal { 2.0 } else { w };
            let d = w - h.offset;
            let lane = [
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
            ];
            let fix = [lane[0] + d * normal.x, lane[1] + d * normal.y];
            let sigma = if rng.random_bool(0.5) || widths.common_sigma {
                0.3
            } else {
                rng.random_range(0.1..1.0)
            };
            Vehicle::from_report(
                0,
                &VehicleReport {
                    fix,
                    lane_point: lane,
                    normal: [normal.x, normal.y],
                    half_width: w,
                    sigma,
                    two_sided: two_sided && rng.random_bool(0.3),
                },
                &VehicleLimits::default(),
            )
            .expect("valid vehicle")
        })
        .collect()
}

/// The half-planes of the vehicles, as the paper writes Ω (eq. 4), or Ω₀ with `d_i = 0`: side
/// `s = −1` is `−n_i·τ < w_i − d_i` (tag `2i`), side `s = +1` of a two-sided lane
/// `n_i·τ < w_i + d_i` (tag `2i + 1`), i.e. `s n_i·τ < w_i + s d_i`.
fn vehicle_planes(vehicles: &[Vehicle], noise_free: bool) -> Vec<HalfPlane> {
    let mut out = Vec::new();
    for (i, v) in vehicles.iter().enumerate() {
        let d = if noise_free {
            0.0
        } else {
            (v.fix() - v.lane_point()).dot(&v.normal())
        };
        let sides: &[f64] = if v.two_sided() { &[-1.0, 1.0] } else { &[-1.0] };
        out.extend(sides.iter().map(|&s| HalfPlane {
            normal: v.normal() * s,
            offset: v.half_width() + s * d,
            tag: 2 * i + usize::from(s > 0.0),
        }));
    }
    out
}

/// Per-vehicle `∂c/∂d_i` on the reference polygon: `−∂c/∂b_{2i} + ∂c/∂b_{2i+1}`.
fn reference_jacobians(polygon: &ConvexPolygon, count: usize) -> Vec<Vector2<f64>> {
    let mut j = vec![Vector2::zeros(); count];
    for (tag, g) in polygon.centroid_offset_jacobian() {
        if tag % 2 == 0 {
            j[tag / 2] -= g;
        } else {
            j[tag / 2] += g;
        }
    }
    j
}

/// True when two vehicles give identical half-planes (their Jacobians may be swapped).
fn has_duplicates(planes: &[HalfPlane]) -> bool {
    let mut seen = std::collections::HashSet::new();
    !planes.iter().all(|h| {
        seen.insert((
            h.normal.x.to_bits(),
            h.normal.y.to_bits(),
            h.offset.to_bits(),
        ))
    })
}

/// `estimate_centroid` and `linearized_error_for` against the reference polygons;
/// `predicted_rms_m` to `rms_tol` relative. With `duplicates_agree` (one-sided lanes with one
/// σ), eq. 24 does not depend on which of identical half-planes carries an edge, so it is
/// compared even with duplicates.
fn compare_estimates(
    vehicles: &[Vehicle],
    duplicates_agree: bool,
    rms_tol: f64,
) -> Result<(), TestCaseError> {
    let estimate = estimate_centroid(vehicles);
    let omega = vehicle_planes(vehicles, false);
    let omega0 = vehicle_planes(vehicles, true);
    // Ω₀: eq. 24 with exact geometry, from the reference polygon.
    let predicted = match intersect_half_planes_reference(&omega0) {
        Intersection::Bounded(p) => {
            let j = reference_jacobians(&p, vehicles.len());
            let noise: f64 = vehicles
                .iter()
                .zip(&j)
                .map(|(v, j)| v.sigma() * v.sigma() * j.norm_squared())
                .sum();
            Some((p.centroid().norm_squared() + noise).sqrt())
        }
        _ => None,
    };
    let alone = linearized_error_for(vehicles).map(|e| e.mean_square_m2().sqrt());
    prop_assert_eq!(alone, estimate.predicted_rms_m);
    match (estimate.predicted_rms_m, predicted) {
        (Some(a), Some(b)) if duplicates_agree || !has_duplicates(&omega0) => {
            prop_assert!((a - b).abs() <= rms_tol * b, "predicted {a} against {b}")
        }
        (Some(_), Some(_)) => {}
        (a, b) => prop_assert_eq!(a, b),
    }
    let expected_status = match intersect_half_planes_reference(&omega) {
        Intersection::Bounded(p) if p.area() >= MIN_AREA_M2 => {
            let j = reference_jacobians(&p, vehicles.len());
            let c = p.centroid();
            let size = p
                .vertices
                .iter()
                .map(|v| (v - c).norm())
                .fold(0.0, f64::max);
            let got = estimate.common_error.expect("Ok has a centroid");
            prop_assert!(
                (got - c).norm() <= 1e-9 * size + 1e-12 * (1.0 + c.norm()),
                "{got:?} against {c:?}"
            );
            let area = estimate.area_m2.expect("Ok has an area");
            prop_assert!((area - p.area()).abs() <= 1e-9 * p.area());
            if !has_duplicates(&omega) {
                let covariance: Matrix2<f64> = vehicles
                    .iter()
                    .zip(&j)
                    .map(|(v, j)| j * j.transpose() * (v.sigma() * v.sigma()))
                    .sum();
                let got = estimate.covariance.expect("Ok has a covariance");
                prop_assert!(
                    (got - covariance).norm() <= 1e-8 * covariance.norm() + 1e-30,
                    "{got:?} against {covariance:?}"
                );
                for (a, b) in estimate.jacobians.iter().zip(&j) {
                    prop_assert!((a - b).norm() <= 1e-7 * (1.0 + b.norm()));
                }
            }
            Status::Ok
        }
        Intersection::Bounded(_) | Intersection::Empty => Status::Infeasible,
        Intersection::Unbounded => Status::Unbounded,
    };
    prop_assert_eq!(estimate.status, expected_status);
    Ok(())
}

proptest! {
    #![proptest_config(deterministic(400, 9))]

    #[test]
    fn fast_intersection_matches_the_reference(
        kind in 0u8..8,
        n in prop_oneof![3usize..20, 20usize..300, 300usize..3000],
        seed in any::<u64>(),
    ) {
        compare(&planes(kind, n, seed), Some(1e-7))?;
    }

    #[test]
    fn estimate_matches_one_built_on_the_reference_polygon(
        kind in 0u8..8,
        // From 1 024 one-sided lanes on, Ω's lines are filtered while streaming.
        n in prop_oneof![3usize..20, 20usize..300, 300usize..3000],
        seed in any::<u64>(),
        two_sided in any::<bool>(),
    ) {
        compare_estimates(&vehicles(kind, n, seed, two_sided, MIXED), false, 1e-8)?;
    }

    /// Equal half-widths on one-sided lanes: Ω₀ through its moments from the sorted normals,
    /// with duplicate and parallel normals (kinds 2 and 3), crowded sort buckets (kind 3),
    /// gaps of π or more (kind 5: unbounded), common and differing σ. (Two-sided lanes keep
    /// the polygon path, tested above; with equal widths their near-duplicate sides make the
    /// per-vehicle Jacobians ambiguous.)
    #[test]
    fn estimate_with_equal_half_widths_matches_the_reference(
        // Not kind 6: its Ω of area ~1e-12 m² is the other test's subject, and Ω₀'s
        // directions there are those of kind 0.
        kind in prop_oneof![0u8..6, Just(7u8)],
        n in prop_oneof![3usize..20, 20usize..300, 300usize..3000],
        seed in any::<u64>(),
        common_sigma in any::<bool>(),
    ) {
        let widths = Widths { equal: true, common_sigma };
        let vehicles = vehicles(kind, n, seed, false, widths);
        // Every line is an edge of Ω₀: from 2 000 on, the closest neighbours are ~1e-7 rad
        // apart and the reference's Cramer-rule vertices move by ε / gap along them (see the
        // closed-form test below for large N).
        let rms_tol = if vehicles.len() > 2000 { 1e-6 } else { 1e-8 };
        compare_estimates(&vehicles, common_sigma, rms_tol)?;
    }
}

#[test]
fn large_noisy_configurations_match_the_reference() {
    for (kind, n) in [(1u8, 20_000usize), (0, 50_000), (3, 30_000)] {
        compare(&planes(kind, n, 77), None).unwrap();
    }
}

/// Large one-sided configurations, where Ω's lines are filtered while the vehicles are read
/// (from 1 024 on): in random order, and sorted by heading, so that the first seeds see the
/// normals in a half-circle (no filter: unbounded) and the later ones see them all.
#[test]
fn large_streamed_estimates_match_the_reference() {
    for (kind, n) in [(0u8, 20_000usize), (1, 8_000), (3, 30_000), (4, 5_000)] {
        let mut vehicles = vehicles(kind, n, 78, false, MIXED);
        compare_estimates(&vehicles, false, 1e-8).unwrap();
        vehicles.sort_by(|a, b| {
            let angle = |v: &Vehicle| v.normal().y.atan2(v.normal().x);
            angle(a).total_cmp(&angle(b))
        });
        compare_estimates(&vehicles, false, 1e-8).unwrap();
    }
}

/// 65 536 tangents to one circle (a fifth of them duplicates), against the closed form of the
/// circumscribed polygon ([`circumscribed_closed_form`]). Here the reference's Cramer-rule
/// vertices of nearly parallel neighbours (gaps of 1e-9 rad) are off by ε / gap and it drops
/// some edges, so the closed form, not the reference, is the independent value.
#[test]
fn large_tangent_configuration_matches_the_closed_form() {
    let p = planes(2, 65_536, 77);
    let w = p[0].offset;
    let Intersection::Bounded(polygon) = intersect_half_planes(&p) else {
        panic!("bounded")
    };
    let angles = p
        .iter()
        .map(|h| (h.normal.y.atan2(h.normal.x), 1.0))
        .collect();
    let (area, centroid, edges, noise) = circumscribed_closed_form(angles, w);
    assert_eq!(polygon.len(), edges, "every distinct direction is an edge");
    assert!((polygon.area() - area).abs() < 1e-12 * area);
    assert!((polygon.centroid() - centroid).norm() < 1e-12 * w);
    let ours: f64 = polygon
        .centroid_offset_jacobian()
        .iter()
        .map(|(_, j)| j.norm_squared())
        .sum();
    assert!(
        (ours - noise).abs() < 1e-9 * noise,
        "{ours} against {noise}"
    );
}

/// Eq. 24 of 65 536 one-sided lanes of one half-width (Ω₀'s moments from the sorted normals),
/// with σ per vehicle and with one σ, against the closed form. Ω₀'s half-planes are
/// `−n_i·τ < w`, so their normals are `−n_i`, and `predicted_rms_m² = |c|² + Σ σ_i² |J_i|²`.
#[test]
fn large_equal_width_estimate_matches_the_closed_form() {
    // 65 536, and each side of the counts' switch to two buckets per line (8 192 to 32 768).
    for n in [65_536usize, 8191, 8192, 32_768, 32_769] {
        for common_sigma in [false, true] {
            let widths = Widths {
                equal: true,
                common_sigma,
            };
            let vehicles = vehicles(0, n, 78, false, widths);
            let w = 2.0;
            let angles = outward_angles(&vehicles);
            let (area, centroid, edges, noise) = circumscribed_closed_form(angles, w);
            assert_eq!(edges, vehicles.len(), "distinct directions");
            let lin = linearized_error_for(&vehicles).expect("bounded");
            assert!((lin.area_m2 - area).abs() < 1e-12 * area);
            assert!((lin.bias + centroid).norm() < 1e-12 * w, "e₀ = −c");
            let sum = lin.noise_variance_m2;
            assert!((sum - noise).abs() < 1e-9 * noise, "{sum} against {noise}");
            let predicted = estimate_centroid(&vehicles)
                .predicted_rms_m
                .expect("bounded");
            let expected = (centroid.norm_squared() + noise).sqrt();
            assert!((predicted - expected).abs() < 1e-9 * expected, "n = {n}");
        }
    }
}

/// A copy of `v` with the given `two_sided` flag and fix (same lane, width and σ).
fn relaid(v: &Vehicle, two_sided: bool, fix: Vector2<f64>) -> Vehicle {
    Vehicle::from_report(
        0,
        &VehicleReport {
            fix: [fix.x, fix.y],
            lane_point: [v.lane_point().x, v.lane_point().y],
            normal: [v.normal().x, v.normal().y],
            half_width: v.half_width(),
            sigma: v.sigma(),
            two_sided,
        },
        &VehicleLimits::default(),
    )
    .expect("valid vehicle")
}

/// The streaming pass gives up at the first two-sided lane (which may come after seeds and
/// filtered lines) and the two-sided path decides: one two-sided lane first, in the middle or
/// last, at and around the line counts where streaming starts (1 024) and where a seed falls
/// on the last line (4 096 = 256 · 16).
#[test]
fn a_late_two_sided_lane_matches_the_reference() {
    for n in [1023usize, 1024, 1025, 4095, 4096, 4097, 20_000] {
        let one_sided = vehicles(0, n, 91, false, MIXED);
        compare_estimates(&one_sided, false, 1e-8).unwrap();
        for at in [0, n / 2, n - 1] {
            let mut mixed = one_sided.clone();
            mixed[at] = relaid(&mixed[at], true, mixed[at].fix());
            assert!(mixed.iter().filter(|v| v.two_sided()).count() == 1);
            compare_estimates(&mixed, false, 1e-8).unwrap();
        }
    }
}

/// Equal offsets on Ω itself at streaming sizes (every fix on its lane's centre line, one
/// half-width: Ω = Ω₀, every line tangent to one circle), where the common offset is found
/// after the pass from the stored lines (none is filtered); and the same with one lane moved
/// outwards, so that its line is redundant, may be filtered, and the offsets differ.
#[test]
fn equal_offsets_at_streaming_sizes_match_the_reference() {
    for n in [1024usize, 1100, 2000] {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let widths = Widths {
            equal: true,
            common_sigma: true,
        };
        let mut tangent: Vec<Vehicle> = vehicles(0, n, 93, false, widths)
            .iter()
            .map(|v| relaid(v, false, v.lane_point()))
            .collect();
        compare_estimates(&tangent, true, 1e-6).unwrap();
        let at = rng.random_range(0..n);
        let v = tangent[at];
        // d = (x − p)·n = −1 m: the line −n·τ < w − d = 3 m lies outside the circle.
        tangent[at] = relaid(&v, false, v.lane_point() - v.normal());
        compare_estimates(&tangent, true, 1e-6).unwrap();
    }
}

/// Ω₀'s counting sort with one crowded bucket, around the size (32) up to which the
/// insertion pass over the whole array orders the buckets and above which each bucket is
/// sorted on its own: `k` lanes with the same normal, or with normals 1e-7 rad apart given
/// in decreasing angle (so the insertion pass moves each of them the most), among
/// equal-width one-sided lanes, with one σ and with σ per lane (then the first of equal
/// normals in input order carries the edge's weight).
#[test]
fn a_crowded_sort_bucket_matches_the_reference() {
    // (At 20 000 lanes the reference itself drifts by 1e-6 on some configurations: nearly
    // parallel neighbours, see `large_tangent_configuration_matches_the_closed_form`.)
    let cases = [2000usize, 5000].into_iter().flat_map(|n| {
        [8usize, 9, 31, 32, 33, 40].into_iter().flat_map(move |k| {
            [0.0, 1e-7]
                .into_iter()
                .flat_map(move |spread| [true, false].map(|common| (n, k, spread, common)))
        })
    });
    for (n, k, spread, common_sigma) in cases {
        let widths = Widths {
            equal: true,
            common_sigma,
        };
        let mut lanes = vehicles(0, n, 95 + k as u64, false, widths);
        let base = lanes[0].normal().y.atan2(lanes[0].normal().x);
        for (i, slot) in lanes.iter_mut().take(k).enumerate() {
            let angle = base - spread * i as f64;
            let report = VehicleReport {
                fix: [slot.lane_point().x, slot.lane_point().y],
                lane_point: [slot.lane_point().x, slot.lane_point().y],
                normal: [angle.cos(), angle.sin()],
                half_width: slot.half_width(),
                sigma: slot.sigma(),
                two_sided: false,
            };
            *slot =
                Vehicle::from_report(0, &report, &VehicleLimits::default()).expect("valid vehicle");
        }
        compare_estimates(&lanes, common_sigma, 1e-6).unwrap_or_else(|e| {
            panic!("n = {n}, k = {k}, spread = {spread}, one σ: {common_sigma}: {e}")
        });
    }
}
