//! Quadrature rules: Gauss–Hermite in the Laplace frame, Gauss–Kronrod (3, 7) nodes, moments.

use std::f64::consts::PI;
use std::sync::OnceLock;

use nalgebra::{DMatrix, Matrix2, SymmetricEigen, Vector2};

use super::posterior::Posterior;
use super::HERMITE_ORDERS;
use crate::cancel::{CancelToken, Cancelled};

/// Probabilists' Gauss–Hermite nodes and log-weights (`∫ f e^{−x²/2} ≈ Σ w f(x)`), by
/// Golub–Welsch on the Jacobi matrix with off-diagonal `√k`.
pub(super) fn hermite_rule(order: usize) -> &'static (Vec<f64>, Vec<f64>) {
    static RULES: OnceLock<Vec<(Vec<f64>, Vec<f64>)>> = OnceLock::new();
    let rules = RULES.get_or_init(|| {
        HERMITE_ORDERS
            .iter()
            .map(|&n| {
                let jacobi = DMatrix::from_fn(n, n, |i, j| {
                    if i + 1 == j || j + 1 == i {
                        (i.max(j) as f64).sqrt()
                    } else {
                        0.0
                    }
                });
                let eigen = SymmetricEigen::new(jacobi);
                let mut pairs: Vec<(f64, f64)> = (0..n)
                    .map(|k| {
                        let v0 = eigen.eigenvectors[(0, k)];
                        (
                            eigen.eigenvalues[k],
                            (2.0 * PI).sqrt().ln() + (v0 * v0).ln(),
                        )
                    })
                    .collect();
                pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
                pairs.into_iter().unzip()
            })
            .collect()
    });
    let index = HERMITE_ORDERS
        .iter()
        .position(|&n| n == order)
        .expect("order is one of HERMITE_ORDERS");
    &rules[index]
}

/// `∫ (1, y, y yᵀ) f(y) dy` accumulated with weights relative to a reference log level.
#[derive(Debug, Clone, Copy)]
pub(super) struct Moments {
    pub(super) mass: f64,
    pub(super) first: Vector2<f64>,
    pub(super) second: Matrix2<f64>,
}

impl Moments {
    pub(super) fn zero() -> Self {
        Self {
            mass: 0.0,
            first: Vector2::zeros(),
            second: Matrix2::zeros(),
        }
    }

    pub(super) fn add(&mut self, weight: f64, y: &Vector2<f64>) {
        self.mass += weight;
        self.first += y * weight;
        self.second += y * y.transpose() * weight;
    }

    pub(super) fn scaled(&self, factor: f64) -> Self {
        Self {
            mass: self.mass * factor,
            first: self.first * factor,
            second: self.second * factor,
        }
    }

    pub(super) fn plus(&self, other: &Self) -> Self {
        Self {
            mass: self.mass + other.mass,
            first: self.first + other.first,
            second: self.second + other.second,
        }
    }

    /// `Σ |components|` of the difference, a scalar error measure.
    pub(super) fn distance(&self, other: &Self) -> f64 {
        (self.mass - other.mass).abs()
            + (self.first - other.first).abs().sum()
            + (self.second - other.second).abs().sum()
    }

    /// Mean and covariance, if the mass is positive and the covariance finite.
    pub(super) fn mean_covariance(&self) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        if !(self.mass.is_finite() && self.mass > 0.0) {
            return None;
        }
        let mean = self.first / self.mass;
        let covariance = self.second / self.mass - mean * mean.transpose();
        let covariance = (covariance + covariance.transpose()) * 0.5;
        covariance
            .iter()
            .all(|c| c.is_finite())
            .then_some((mean, covariance))
    }
}

/// The affine frame `τ = origin + map · y` of a quadrature.
pub(super) struct Frame {
    pub(super) origin: Vector2<f64>,
    pub(super) map: Matrix2<f64>,
}

impl Frame {
    pub(super) fn to_tau(&self, y: &Vector2<f64>) -> Vector2<f64> {
        self.origin + self.map * y
    }

    /// Mean and covariance of τ from moments in y.
    pub(super) fn summarize(&self, moments: &Moments) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let (mean, covariance) = moments.mean_covariance()?;
        Some((
            self.to_tau(&mean),
            self.map * covariance * self.map.transpose(),
        ))
    }
}

pub(super) struct Summary {
    pub(super) mean: Vector2<f64>,
    pub(super) covariance: Matrix2<f64>,
}

pub(super) fn gauss_hermite(
    posterior: &Posterior,
    frame: &Frame,
    order: usize,
    reference: f64,
    cancel: &CancelToken,
) -> Result<Option<(Summary, Vec<f64>)>, Cancelled> {
    let (nodes, log_weights) = hermite_rule(order);
    let mut moments = Moments::zero();
    let with_outliers = posterior.report_outliers;
    let mut scratch = vec![0.0; if with_outliers { posterior.len() } else { 0 }];
    let mut outliers = vec![0.0; posterior.len()];
    for (&x, &lwx) in nodes.iter().zip(log_weights) {
        cancel.check()?;
        for (&y, &lwy) in nodes.iter().zip(log_weights) {
            let z = Vector2::new(x, y);
            let tau = frame.to_tau(&z);
            let log_p = if with_outliers {
                posterior.log_density_with_outliers(&tau, &mut scratch)
            } else {
                posterior.log_density(&tau)
            };
            let weight = (lwx + lwy + 0.5 * (x * x + y * y) + log_p - reference).exp();
            moments.add(weight, &z);
            for (sum, r) in outliers.iter_mut().zip(&scratch) {
                *sum += weight * r;
            }
        }
    }
    if !moments.mass.is_finite() {
        return Ok(None);
    }
    let Some((mean, covariance)) = frame.summarize(&moments) else {
        return Ok(None);
    };
    let outliers = outliers
        .iter()
        .map(|o| (o / moments.mass).clamp(0.0, 1.0))
        .collect();
    Ok(Some((Summary { mean, covariance }, outliers)))
}

/// Whitened radius inside which every constraint step must be seen by a Gauss–Hermite rule:
/// the Gaussian weight beyond it is below 1e-8, so an unseen step there moves the mean by
/// less than `φ(6)·6` ≈ 3.6e-8 Laplace scales.
pub(super) const HERMITE_SAFE_RADIUS: f64 = 6.0;
/// Standardized distance from a constraint step at which its factor `Φ(u)` is within 1.4e-3
/// of 1 (the flat side).
const HERMITE_STEP_BAND: f64 = 3.0;

/// Whether a Gauss–Hermite rule of this order is blind to some vehicle's constraint: the
/// factor departs from 1 inside the whitened radius [`HERMITE_SAFE_RADIUS`], but every node of
/// the tensor grid lies on its flat side (`u_i` is affine in `z`, so over the grid its range
/// is `u_0 ± x_max(|g₁| + |g₂|)`, and over the disc `u_0 ± r|g|`). Two such rules agree with
/// each other while both miss the constraint (seen: a lane 3.9 prior σ away, 1.9 mm off).
pub(super) fn hermite_blind(posterior: &Posterior, frame: &Frame, order: usize) -> bool {
    (0..posterior.len()).any(|i| vehicle_blind(posterior, frame, order, i))
}

/// [`hermite_blind`] restricted to the vehicles `indices`.
pub(super) fn hermite_blind_among(
    posterior: &Posterior,
    frame: &Frame,
    order: usize,
    indices: &[usize],
) -> bool {
    indices
        .iter()
        .any(|&i| vehicle_blind(posterior, frame, order, i))
}

fn vehicle_blind(posterior: &Posterior, frame: &Frame, order: usize, i: usize) -> bool {
    let (nodes, _) = hermite_rule(order);
    let x_max = nodes.last().copied().unwrap_or(0.0).abs();
    let slope = Vector2::new(posterior.slope_east[i], posterior.slope_north[i]);
    let g = frame.map.transpose() * slope;
    let u0 = posterior.standardized(i, &frame.origin);
    let grid = x_max * (g.x.abs() + g.y.abs());
    let disc = HERMITE_SAFE_RADIUS * g.norm();
    // The outer boundary (u = 0): the factor departs from 1 below u = 3.
    let outer = u0 - grid > HERMITE_STEP_BAND && u0 - disc < HERMITE_STEP_BAND;
    // The inner boundary of a two-sided lane (u = gap): it departs above u = gap − 3.
    let gap = posterior.gap[i];
    let inner = gap.is_finite()
        && u0 + grid < gap - HERMITE_STEP_BAND
        && u0 + disc > gap - HERMITE_STEP_BAND;
    outer || inner
}

pub(super) fn relative_difference(a: &Matrix2<f64>, b: &Matrix2<f64>) -> f64 {
    (a - b).norm() / b.norm().max(f64::MIN_POSITIVE)
}

/// Gauss–Kronrod (3, 7) on [−1, 1]: nodes, Kronrod weights, Gauss weights (0 off the
/// Gauss nodes).
pub(super) const KRONROD_NODES: [f64; 7] = [
    -0.960_491_268_708_020_3,
    -0.774_596_669_241_483_4,
    -0.434_243_749_346_802_6,
    0.0,
    0.434_243_749_346_802_6,
    0.774_596_669_241_483_4,
    0.960_491_268_708_020_3,
];
pub(super) const KRONROD_WEIGHTS: [f64; 7] = [
    0.104_656_226_026_467_3,
    0.268_488_089_868_333_4,
    0.401_397_414_775_962_2,
    0.450_916_538_658_474_1,
    0.401_397_414_775_962_2,
    0.268_488_089_868_333_4,
    0.104_656_226_026_467_3,
];
pub(super) const GAUSS3_WEIGHTS: [f64; 7] = [
    0.0,
    0.555_555_555_555_555_6,
    0.0,
    0.888_888_888_888_888_8,
    0.0,
    0.555_555_555_555_555_6,
    0.0,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    pub(super) fn kronrod_rule_integrates_degree_ten_exactly() {
        for degree in 0..=10 {
            let exact = if degree % 2 == 0 {
                2.0 / (degree as f64 + 1.0)
            } else {
                0.0
            };
            let got: f64 = KRONROD_NODES
                .iter()
                .zip(KRONROD_WEIGHTS)
                .map(|(x, w)| w * x.powi(degree))
                .sum();
            assert!((got - exact).abs() < 1e-14, "degree {degree}: {got}");
        }
        let gauss: f64 = KRONROD_NODES
            .iter()
            .zip(GAUSS3_WEIGHTS)
            .map(|(x, w)| w * x.powi(4))
            .sum();
        assert!((gauss - 0.4).abs() < 1e-14);
    }

    #[test]
    pub(super) fn hermite_rules_integrate_gaussian_moments() {
        for &order in &HERMITE_ORDERS {
            let (nodes, log_weights) = hermite_rule(order);
            // E[x^k] under N(0,1) times √(2π): 1, 0, 1, 0, 3, 0, 15.
            for (k, expected) in [(0, 1.0), (2, 1.0), (4, 3.0), (6, 15.0)] {
                let got: f64 = nodes
                    .iter()
                    .zip(log_weights)
                    .map(|(x, lw)| lw.exp() * x.powi(k))
                    .sum::<f64>()
                    / (2.0 * PI).sqrt();
                assert!(
                    (got - expected).abs() < 1e-10 * expected,
                    "order {order} k {k}: {got}"
                );
            }
        }
    }
}
