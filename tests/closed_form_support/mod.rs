//! Closed forms shared by the geometry tests.

use std::f64::consts::PI;

use cmm_accuracy::estimator::Vehicle;
use nalgebra::Vector2;

/// The unit vector at `angle` radians.
pub fn unit(angle: f64) -> Vector2<f64> {
    Vector2::new(angle.cos(), angle.sin())
}

/// The angles (radians) and σ² of Ω₀'s edge normals for one-sided lanes: Ω₀'s half-planes
/// are `−n_i·τ < w`, so the normals are `−n_i`. The input of [`circumscribed_closed_form`].
pub fn outward_angles(vehicles: &[Vehicle]) -> Vec<(f64, f64)> {
    vehicles
        .iter()
        .map(|v| {
            let n = -v.normal();
            (n.y.atan2(n.x), v.sigma() * v.sigma())
        })
        .collect()
}

/// The polygon circumscribing the circle of radius `w` with edge normals at these angles
/// (radians, with weights), in closed form from the sorted distinct angles: edge k touches
/// the circle at `w u(θ_k)` and runs `w tan(Δ_{k−1}/2)` back and `w tan(Δ_k/2)` on along the
/// tangent, so `S = Σ w L_k / 2` and `c = Σ (w L_k / 2)(2 m_k / 3) / S`. Returns the area, the
/// centroid, the edge count and `Σ weight_k |∂c/∂b_k|²` with `∂c/∂b_k = L_k (m_k − c) / S`
/// (of equal angles, the first one's weight counts).
pub fn circumscribed_closed_form(
    mut angles: Vec<(f64, f64)>,
    w: f64,
) -> (f64, Vector2<f64>, usize, f64) {
    angles.sort_by(|a, b| a.0.total_cmp(&b.0));
    angles.dedup_by(|b, a| a.0 == b.0);
    let m = angles.len();
    let gap = |k: usize| {
        let next = if k + 1 == m {
            angles[0].0 + 2.0 * PI
        } else {
            angles[k + 1].0
        };
        next - angles[k].0
    };
    let (mut area, mut moment) = (0.0, Vector2::zeros());
    let mut edges = Vec::with_capacity(m);
    for (k, &(angle, weight)) in angles.iter().enumerate() {
        let (back, on) = ((gap((k + m - 1) % m) / 2.0).tan(), (gap(k) / 2.0).tan());
        let (u, t) = (unit(angle), unit(angle + PI / 2.0));
        let length = w * (back + on);
        let midpoint = w * u + t * (w * (on - back) / 2.0);
        area += w * length / 2.0;
        moment += midpoint * (w * length / 2.0 * 2.0 / 3.0);
        edges.push((length, midpoint, weight));
    }
    let centroid = moment / area;
    let noise = edges
        .iter()
        .map(|(l, mid, weight)| weight * ((mid - centroid) * (l / area)).norm_squared())
        .sum();
    (area, centroid, m, noise)
}
