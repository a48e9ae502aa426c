//! Exact geometry checked against independent values: closed forms for known shapes,
//! brute-force grid integration, and central finite differences for the Jacobian.

use std::f64::consts::PI;

use cmm_accuracy::geometry::{intersect_half_planes, ConvexPolygon, HalfPlane, Intersection};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn hp(angle: f64, offset: f64, tag: usize) -> HalfPlane {
    HalfPlane {
        normal: Vector2::new(angle.cos(), angle.sin()),
        offset,
        tag,
    }
}

fn bounded(planes: &[HalfPlane]) -> ConvexPolygon {
    match intersect_half_planes(planes) {
        Intersection::Bounded(p) => p,
        other => panic!("expected a bounded polygon, got {other:?}"),
    }
}

/// Half-planes whose boundaries are the edges of a counter-clockwise polygon.
fn planes_from_ccw_vertices(vertices: &[Vector2<f64>]) -> Vec<HalfPlane> {
    let n = vertices.len();
    (0..n)
        .map(|k| {
            let (a, b) = (vertices[k], vertices[(k + 1) % n]);
            let edge = b - a;
            let normal = Vector2::new(edge.y, -edge.x).normalize(); // outward for CCW
            HalfPlane {
                normal,
                offset: normal.dot(&a),
                tag: k,
            }
        })
        .collect()
}

#[test]
fn axis_aligned_rectangle_closed_form() {
    // x < 3, -x < 1, y < 2, -y < 0.5: the rectangle [-1, 3] x [-0.5, 2].
    let planes = [
        hp(0.0, 3.0, 0),
        hp(PI, 1.0, 1),
        hp(PI / 2.0, 2.0, 2),
        hp(-PI / 2.0, 0.5, 3),
    ];
    let p = bounded(&planes);
    assert_eq!(p.len(), 4);
    assert!((p.area() - 4.0 * 2.5).abs() < 1e-12);
    let c = p.centroid();
    assert!(
        (c.x - 1.0).abs() < 1e-12 && (c.y - 0.75).abs() < 1e-12,
        "{c:?}"
    );
    // Rectangle [l, r] x [b, t]: c_x = (r + l)/2 with l = -offset_1, so dc_x/d(offset_0) = 1/2.
    for (tag, j) in p.centroid_offset_jacobian() {
        let expected = match tag {
            0 => Vector2::new(0.5, 0.0),
            1 => Vector2::new(-0.5, 0.0),
            2 => Vector2::new(0.0, 0.5),
            3 => Vector2::new(0.0, -0.5),
            _ => unreachable!(),
        };
        assert!((j - expected).norm() < 1e-12, "tag {tag}: {j:?}");
    }
}

#[test]
fn regular_polygons_circumscribing_a_circle() {
    // n tangent lines at distance r: area n r² tan(π/n), centroid at the centre.
    for n in [3usize, 4, 5, 7, 12, 100, 1000] {
        let r = 2.0;
        let rotation = 0.3;
        let centre = Vector2::new(5.0, -7.0);
        let planes: Vec<HalfPlane> = (0..n)
            .map(|k| {
                let a = rotation + 2.0 * PI * k as f64 / n as f64;
                let normal = Vector2::new(a.cos(), a.sin());
                HalfPlane {
                    normal,
                    offset: r + normal.dot(&centre),
                    tag: k,
                }
            })
            .collect();
        let p = bounded(&planes);
        assert_eq!(p.len(), n);
        let expected_area = n as f64 * r * r * (PI / n as f64).tan();
        assert!(
            (p.area() - expected_area).abs() < 1e-9 * expected_area,
            "n={n}"
        );
        assert!((p.centroid() - centre).norm() < 1e-9, "n={n}");
        // Each edge: L = 2 r tan(π/n), |m - c| = r, so |∂c/∂b| = L r / S = 2/n.
        for (_, j) in p.centroid_offset_jacobian() {
            assert!((j.norm() - 2.0 / n as f64).abs() < 1e-9, "n={n}");
        }
    }
}

#[test]
fn random_triangles_match_vertex_formulas() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..500 {
        let mut v: Vec<Vector2<f64>> = (0..3)
            .map(|_| Vector2::new(rng.random_range(-10.0..10.0), rng.random_range(-10.0..10.0)))
            .collect();
        let twice = (v[1] - v[0]).perp(&(v[2] - v[0]));
        if twice.abs() < 1.0 {
            continue;
        }
        if twice < 0.0 {
            v.swap(1, 2);
        }
        let p = bounded(&planes_from_ccw_vertices(&v));
        let area = 0.5 * twice.abs();
        let centroid = (v[0] + v[1] + v[2]) / 3.0;
        assert!((p.area() - area).abs() < 1e-9 * area.max(1.0));
        assert!((p.centroid() - centroid).norm() < 1e-9);
    }
}

/// Midpoint-rule integration over a fine grid: area and centroid of ∩ {a·t < b}.
fn brute_force(
    planes: &[HalfPlane],
    lo: Vector2<f64>,
    hi: Vector2<f64>,
    cells: usize,
) -> (f64, Vector2<f64>) {
    let (dx, dy) = ((hi.x - lo.x) / cells as f64, (hi.y - lo.y) / cells as f64);
    let mut area = 0.0;
    let mut moment = Vector2::zeros();
    for i in 0..cells {
        for j in 0..cells {
            let t = Vector2::new(lo.x + (i as f64 + 0.5) * dx, lo.y + (j as f64 + 0.5) * dy);
            if planes.iter().all(|h| h.normal.dot(&t) < h.offset) {
                area += dx * dy;
                moment += t * (dx * dy);
            }
        }
    }
    (area, moment / area)
}

/// Random half-planes (uniform directions, offsets 0.5..3) drawn until they bound a polygon.
fn random_bounded(
    rng: &mut ChaCha8Rng,
    count: std::ops::Range<usize>,
) -> (Vec<HalfPlane>, ConvexPolygon) {
    loop {
        let n = rng.random_range(count.clone());
        let planes: Vec<HalfPlane> = (0..n)
            .map(|k| {
                hp(
                    rng.random_range(0.0..2.0 * PI),
                    rng.random_range(0.5..3.0),
                    k,
                )
            })
            .collect();
        if let Intersection::Bounded(p) = intersect_half_planes(&planes) {
            return (planes, p);
        }
    }
}

#[test]
fn random_polygons_match_brute_force_grid_integration() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..20 {
        let (planes, p) = random_bounded(&mut rng, 3..9);
        let lo = p
            .vertices
            .iter()
            .fold(Vector2::repeat(f64::MAX), |m, v| m.inf(v));
        let hi = p
            .vertices
            .iter()
            .fold(Vector2::repeat(f64::MIN), |m, v| m.sup(v));
        let (area, centroid) = brute_force(&planes, lo, hi, 1500);
        let extent = (hi - lo).norm();
        // Grid error is O(perimeter × cell size) for the area.
        assert!(
            (p.area() - area).abs() < 3e-3 * extent * extent,
            "area {} vs grid {}",
            p.area(),
            area
        );
        assert!((p.centroid() - centroid).norm() < 2e-3 * extent);
        // Every vertex satisfies every constraint (within rounding) and lies on two lines.
        for v in &p.vertices {
            for h in &planes {
                assert!(h.normal.dot(v) <= h.offset + 1e-9);
            }
        }
    }
}

#[test]
fn jacobian_matches_central_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for _ in 0..200 {
        let (planes, p) = random_bounded(&mut rng, 3..30);
        let n = planes.len();
        let analytic = p.centroid_offset_jacobian();
        let h = 1e-6;
        for k in 0..n {
            let mut plus = planes.clone();
            let mut minus = planes.clone();
            plus[k].offset += h;
            minus[k].offset -= h;
            let fd = (bounded(&plus).centroid() - bounded(&minus).centroid()) / (2.0 * h);
            let exact = analytic
                .iter()
                .find(|(tag, _)| *tag == k)
                .map(|(_, j)| *j)
                .unwrap_or_else(Vector2::zeros);
            assert!(
                (fd - exact).norm() < 1e-6 * (1.0 + exact.norm()),
                "constraint {k}: fd {fd:?} vs exact {exact:?}"
            );
        }
    }
}

#[test]
fn unbounded_and_empty_are_classified() {
    // One half-plane, two, all normals in a half-circle: unbounded.
    assert_eq!(
        intersect_half_planes(&[hp(0.0, 1.0, 0)]),
        Intersection::Unbounded
    );
    assert_eq!(
        intersect_half_planes(&[hp(0.0, 1.0, 0), hp(2.0, 1.0, 1)]),
        Intersection::Unbounded
    );
    let fan: Vec<HalfPlane> = (0..50)
        .map(|k| hp(0.9 * PI * k as f64 / 49.0, 1.0, k))
        .collect();
    assert_eq!(intersect_half_planes(&fan), Intersection::Unbounded);
    // Normals spanning exactly a closed half-circle (0 and π): a strip, unbounded.
    let strip = [hp(0.0, 1.0, 0), hp(PI, 1.0, 1), hp(PI / 2.0, 1.0, 2)];
    assert_eq!(intersect_half_planes(&strip), Intersection::Unbounded);
    // Opposite constraints with a gap: empty; touching exactly: zero area, empty.
    assert_eq!(
        intersect_half_planes(&[
            hp(0.0, -1.0, 0),
            hp(PI, -1.0, 1),
            hp(PI / 2.0, 1.0, 2),
            hp(-PI / 2.0, 1.0, 3)
        ]),
        Intersection::Empty
    );
    assert_eq!(
        intersect_half_planes(&[
            hp(0.0, 0.5, 0),
            hp(PI, -0.5, 1),
            hp(PI / 2.0, 1.0, 2),
            hp(-PI / 2.0, 1.0, 3)
        ]),
        Intersection::Empty
    );
    // Unbounded directions but contradictory constraints: empty beats unbounded.
    assert_eq!(
        intersect_half_planes(&[hp(0.0, -1.0, 0), hp(PI, -1.0, 1)]),
        Intersection::Empty
    );
    // Empty input: the whole plane.
    assert_eq!(intersect_half_planes(&[]), Intersection::Unbounded);
}

#[test]
fn duplicates_parallels_and_near_parallels() {
    let square = [
        hp(0.0, 1.0, 0),
        hp(PI / 2.0, 1.0, 1),
        hp(PI, 1.0, 2),
        hp(1.5 * PI, 1.0, 3),
    ];
    let reference = bounded(&square);
    // Exact duplicates and looser parallel copies change nothing.
    let mut more = square.to_vec();
    more.extend(square.iter().map(|h| HalfPlane {
        tag: h.tag + 10,
        ..*h
    }));
    more.extend(square.iter().map(|h| HalfPlane {
        offset: h.offset + 0.5,
        tag: h.tag + 20,
        ..*h
    }));
    let p = bounded(&more);
    assert!((p.area() - reference.area()).abs() < 1e-12);
    assert!((p.centroid() - reference.centroid()).norm() < 1e-12);
    // A tighter parallel copy wins.
    let mut tighter = square.to_vec();
    tighter.push(hp(0.0, 0.0, 9));
    let p = bounded(&tighter);
    assert!((p.area() - 2.0).abs() < 1e-12);
    assert!((p.centroid() - Vector2::new(-0.5, 0.0)).norm() < 1e-12);
    // Nearly parallel pairs (1e-9 rad apart) still give the right square to ~1e-9.
    let mut near = square.to_vec();
    near.extend(square.iter().map(|h| {
        let a = h.normal.y.atan2(h.normal.x) + 1e-9;
        hp(a, h.offset, h.tag + 30)
    }));
    let p = bounded(&near);
    assert!((p.area() - 4.0).abs() < 1e-7, "{}", p.area());
    assert!(p.centroid().norm() < 1e-8);
}

#[test]
fn huge_and_tiny_scales() {
    for scale in [1e-9, 1e-3, 1.0, 1e3, 1e9] {
        let planes: Vec<HalfPlane> = (0..7)
            .map(|k| hp(2.0 * PI * k as f64 / 7.0 + 0.1, scale, k))
            .collect();
        let p = bounded(&planes);
        let expected = 7.0 * scale * scale * (PI / 7.0).tan();
        assert!(
            (p.area() - expected).abs() < 1e-9 * expected,
            "scale {scale}"
        );
        assert!(p.centroid().norm() < 1e-9 * scale);
    }
}

#[test]
fn large_n_is_bounded_and_close_to_the_circle() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let planes: Vec<HalfPlane> = (0..100_000)
        .map(|k| hp(rng.random_range(0.0..2.0 * PI), 2.0, k))
        .collect();
    let p = bounded(&planes);
    // Circumscribed about the circle of radius 2: area slightly above 4π.
    assert!(
        p.area() > 4.0 * PI && p.area() < 4.0 * PI * 1.0001,
        "{}",
        p.area()
    );
    assert!(p.centroid().norm() < 1e-3);
}

#[test]
fn non_finite_input_never_panics() {
    let planes = [hp(0.0, f64::NAN, 0), hp(1.0, 1.0, 1), hp(3.0, 1.0, 2)];
    assert_eq!(intersect_half_planes(&planes), Intersection::Empty);
    let planes = [hp(0.0, f64::INFINITY, 0), hp(2.0, 1.0, 1), hp(4.0, 1.0, 2)];
    assert_eq!(intersect_half_planes(&planes), Intersection::Empty);
}
