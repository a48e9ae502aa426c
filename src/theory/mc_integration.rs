//! The paper's own numerical method (section 4), kept as a baseline: the centroid of Ω by
//! importance-sampling Monte Carlo integration with a uniform 2-D proposal over a box,
//! 10 000 points per sample.
//!
//! Estimator (self-normalised importance sampling with a uniform proposal q on the box B):
//! `ĉ = Σ_k 1_Ω(τ_k) τ_k / Σ_k 1_Ω(τ_k)`, τ_k ~ U(B). Its error has two parts: the sampling
//! variance `≈ tr Cov_Ω(τ) / (K · |Ω|/|B|)` and a truncation bias whenever Ω leaves B.
//! The paper does not give its box; here it is `[−b, b]²` with `b` =
//! [`DEFAULT_BOX_HALF_WIDTH_IN_W`] × w (Ω₀ circumscribes the circle of radius w, so the box
//! holds every polygon whose normal gaps are ≤ 90°).

use nalgebra::Vector2;
use rand::Rng;

use crate::estimator::Vehicle;

/// Points per sample used in the paper (section 4).
pub const PAPER_POINTS_PER_SAMPLE: usize = 10_000;
/// Default half-width of the proposal box, in units of the lane half-width w.
pub const DEFAULT_BOX_HALF_WIDTH_IN_W: f64 = 2.0;

/// Monte Carlo estimate of the centroid of Ω = ∩ᵢ {τ : −n_i·τ < w_i − d_i} (paper eqs. 4 and
/// 7, one-sided lanes), metres east/north, with `points` uniform points on `[−b, b]²`.
/// `None` when no point falls in Ω.
pub fn mc_centroid(
    vehicles: &[Vehicle],
    box_half_width: f64,
    points: usize,
    rng: &mut impl Rng,
) -> Option<Vector2<f64>> {
    // Constraint k: a_k·τ < c_k with a_k = −n_k, c_k = w_k − d_k.
    let constraints: Vec<(f64, f64, f64)> = vehicles
        .iter()
        .map(|v| (-v.normal().x, -v.normal().y, v.half_width() - v.offset()))
        .collect();
    let (mut sum_x, mut sum_y, mut accepted) = (0.0, 0.0, 0usize);
    for _ in 0..points {
        let x = (2.0 * rng.random::<f64>() - 1.0) * box_half_width;
        let y = (2.0 * rng.random::<f64>() - 1.0) * box_half_width;
        if constraints.iter().all(|&(ax, ay, c)| ax * x + ay * y < c) {
            sum_x += x;
            sum_y += y;
            accepted += 1;
        }
    }
    (accepted > 0).then(|| Vector2::new(sum_x, sum_y) / accepted as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::{VehicleLimits, VehicleReport};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn square_centroid_within_sampling_error() {
        // Orthogonal roads, w = 1, fixes shifted so Ω = (−1, 1) × (−1.5, 0.5): centre (0, −0.5).
        let limits = VehicleLimits::default();
        let normals = [[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]];
        let offsets = [0.0, -0.5, 0.0, 0.5];
        let vehicles: Vec<Vehicle> = normals
            .iter()
            .zip(offsets)
            .enumerate()
            .map(|(i, (n, d))| {
                Vehicle::from_report(
                    i,
                    &VehicleReport {
                        fix: [n[0] * d, n[1] * d],
                        lane_point: [0.0, 0.0],
                        normal: *n,
                        half_width: 1.0,
                        sigma: 0.0,
                        two_sided: false,
                    },
                    &limits,
                )
                .unwrap()
            })
            .collect();
        let c = mc_centroid(&vehicles, 2.0, 40_000, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
        // ~10 000 accepted points, per-coordinate sd 1/√3/100 ≈ 0.006: allow 5 sd.
        assert!((c - Vector2::new(0.0, -0.5)).norm() < 0.03, "{c}");
    }
}
