//! The weighted CMM posterior (`method: "weighted"`, issue 4): an exact, robust version of the
//! "weighted road map" idea the paper uses for large non-common error (section 4.2).
//!
//! # Model
//! Common error `τ` (metres east/north) with prior `N(μ₀, s₀² I)`. Vehicle *i* has
//! `d_i(τ) = (x_i − τ − p_i)·n_i` and its true position lies inside its lane, so with a
//! Gaussian non-common error of standard deviation `σ_i` along `n_i` its likelihood is
//!
//! - one-sided lane: `L_i(τ) = Φ((w_i − d_i)/σ_i)`,
//! - two-sided lane: `L_i(τ) = Φ((w_i − d_i)/σ_i) − Φ((−w_i − d_i)/σ_i)`,
//!
//! the paper's constraint (eq. 4) smoothed by the noise. An outlier probability `ε_i` mixes in
//! a broad component: `M_i(τ) = (1 − ε_i) L_i(τ) + ε_i c_i` with the constant
//! `c_i = min(1, 2 w_i / B)`, `B =` [`BROAD_CORRIDOR_M`]: the probability that a vehicle whose
//! lane is unknown, uniformly placed in a `B`-wide corridor, lies inside a lane of width
//! `2 w_i`. With `ε = 0` each `L_i` is log-concave in `τ` (a Gaussian CDF or the Gaussian
//! measure of an interval of an affine function), so the posterior
//! `p(τ) ∝ N(τ; μ₀, s₀²I) Π M_i(τ)` is log-concave with a unique mode. With `ε > 0`, `M_i` is
//! bounded below by `ε_i c_i`, so one vehicle can change `log p` by at most
//! `log((1 − ε_i + ε_i c_i)/(ε_i c_i))` anywhere: its influence is bounded.
//!
//! `σ_i = 0` (hard constraint) is replaced by [`SIGMA_FLOOR_M`] = 1 mm: the result is the
//! posterior with 1 mm noise, within O(1 mm) of the hard-constraint posterior.
//!
//! # Numerics and error bound
//! 1. The mode is found by damped Newton with Armijo backtracking on `−log p` from several
//!    starts (the centroid of Ω if bounded, the prior mean, and for `ε > 0` the `ε = 0` mode);
//!    the best is kept. Gradient and Hessian are analytic, with a stable `log Φ`
//!    ([`log_ndtr`]: erfc for `x ≥ −5`, the Laplace continued fraction of the Mills ratio
//!    below, so no underflow for any finite `x`).
//! 2. In the Laplace-whitened frame `τ = τ̂ + L z` (`L Lᵀ = H⁻¹`, `H = −∇² log p(τ̂)`) the
//!    moments `∫ (1, z, z zᵀ) p` are computed by tensor Gauss–Hermite rules of orders
//!    6, 10, 14, 20. The first pair of consecutive orders whose means differ by less than
//!    [`MEAN_TOLERANCE_M`] (0.05 mm) and whose covariances and masses differ by less than
//!    [`RELATIVE_TOLERANCE`] (0.1 %, Frobenius) is accepted; the higher order is returned.
//! 3. If no pair agrees (sharp constraints, truncated or multimodal posteriors), the fallback
//!    finds a box holding the posterior (the `log p ≥ log p(τ̂) − 36` level set found along 16
//!    rays, widened by 25 %, then pushed out until no point of 65 per box edge is above that
//!    level, which for a convex level set means it lies inside) and integrates adaptively: tensor Gauss–Kronrod (3, 7) cells,
//!    always splitting the cell with the largest `|K₇ − G₃|` moment difference, until the sum
//!    of those differences is below `1e-6 ×` mass (box-normalised units) or
//!    [`MAX_ADAPTIVE_CELLS`] cells are used.
//!
//! The returned [`WeightedDiagnostics`] give the rule used and its a-posteriori error estimate
//! (difference between the two accepted rules, or the summed Kronrod–Gauss difference). The
//! estimate is conservative: the tests check it against brute-force fine-grid integration
//! (1 mm on the mean, 1 % on the covariance, in practice far better). Known limit: with
//! `ε > 0` a secondary mode that lies outside every ray's level set is missed.

use std::collections::BinaryHeap;
use std::f64::consts::{FRAC_1_SQRT_2, PI};
use std::sync::OnceLock;

use nalgebra::{DMatrix, Matrix2, SymmetricEigen, Vector2};

use super::{estimate_centroid, EstimatorError, Status, Vehicle};

/// Width `B` of the corridor of the broad (outlier) component, metres: `c_i = min(1, 2w_i/B)`.
pub const BROAD_CORRIDOR_M: f64 = 40.0;
/// Noise floor replacing `σ_i = 0`, metres.
pub const SIGMA_FLOOR_M: f64 = 1e-3;
/// Accepted difference between the means of two quadrature rules, metres.
pub const MEAN_TOLERANCE_M: f64 = 5e-5;
/// Accepted relative difference of covariance (Frobenius) and mass between two rules.
pub const RELATIVE_TOLERANCE: f64 = 1e-3;
/// Cell budget of the adaptive fallback (each cell costs 49 posterior evaluations).
pub const MAX_ADAPTIVE_CELLS: usize = 20_000;
/// Gauss–Hermite orders tried, in order.
const HERMITE_ORDERS: [usize; 4] = [6, 10, 14, 20];
/// Level (nats below the mode) that bounds the integration box of the adaptive fallback.
const LEVEL_SET_DROP: f64 = 36.0;
const ADAPTIVE_RELATIVE_TOLERANCE: f64 = 1e-6;
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// Gaussian prior N(mean, std_m² I) on the common error, metres east/north.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub mean: Vector2<f64>,
    pub std_m: f64,
}

/// Parameters of the weighted posterior. `Default` gives the documented defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedParams {
    pub prior: Prior,
    /// Request-wide outlier probability ε in [0, 1).
    pub outlier_probability: f64,
    /// Per-vehicle overrides of ε, in vehicle order (`None` = request-wide value). May be empty.
    pub vehicle_outlier_probability: Vec<Option<f64>>,
}

impl Default for WeightedParams {
    /// Prior N(0, (10 m)² I) (a loose bound on the common GNSS error) and ε = 0.01.
    fn default() -> Self {
        Self {
            prior: Prior {
                mean: Vector2::zeros(),
                std_m: 10.0,
            },
            outlier_probability: 0.01,
            vehicle_outlier_probability: Vec::new(),
        }
    }
}

/// How the posterior moments were integrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuadratureRule {
    /// Tensor Gauss–Hermite of this order per axis in the Laplace frame.
    GaussHermite { order: usize },
    /// Adaptive tensor Gauss–Kronrod (3, 7) cells.
    Adaptive { cells: usize },
}

/// Numerical diagnostics of [`estimate_weighted`].
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedDiagnostics {
    /// Posterior mode, metres east/north.
    pub mode: Vector2<f64>,
    pub rule: QuadratureRule,
    /// A-posteriori error estimate of the mean, metres.
    pub mean_error_estimate_m: f64,
    /// A-posteriori relative (Frobenius) error estimate of the covariance.
    pub covariance_relative_error_estimate: f64,
    /// Whether the error estimates met the tolerances (false only if a budget ran out).
    pub converged: bool,
    /// Number of posterior evaluations in the quadrature (each costs O(N)).
    pub evaluations: usize,
}

/// Posterior summary.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightedEstimate {
    /// Posterior mean of the common error, metres east/north.
    pub common_error: Vector2<f64>,
    /// Posterior covariance, m².
    pub covariance: Matrix2<f64>,
    /// Whether the hard feasible set Ω is non-empty.
    pub feasible: bool,
    /// Posterior probability that each vehicle is an outlier, in vehicle order
    /// (`E[ε_i c_i / M_i(τ)]`; 0 where ε_i = 0).
    pub outlier_probability: Vec<f64>,
    /// `(w_i − d_i(τ̄))/σ_i` at the posterior mean, per vehicle: the distance inside the lane
    /// boundary (nearer boundary for two-sided lanes) in units of σ_i. Negative = violated.
    pub constraint_margin_sigma: Vec<f64>,
    pub diagnostics: WeightedDiagnostics,
}

// ---------------------------------------------------------------------------------------------
// Stable Gaussian CDF pieces.

/// Mills ratio `R(t) = (1 − Φ(t))/φ(t)` for `t ≥ 5`, by the Laplace continued fraction
/// `1/(t + 1/(t + 2/(t + 3/(t + …))))` evaluated backwards (40 terms: relative error < 1e-15
/// for t ≥ 5).
fn mills_ratio_tail(t: f64) -> f64 {
    let mut tail = t;
    for k in (1..=40).rev() {
        tail = t + k as f64 / tail;
    }
    1.0 / tail
}

/// `ln Φ(x)`, the log of the standard normal CDF, accurate to ~1e-15 relative for all finite
/// `x`: `ln(erfc(−x/√2)/2)` for `x ≥ −5` (libm's erfc, < 1 ulp; statrs 0.18's erfc has ~1e-10 relative
/// error on [0.5, 110), so it is not used) (`log1p` form for `x > 0`), and
/// `−x²/2 − ln√(2π) + ln R(−x)` with the continued-fraction Mills ratio below.
pub fn log_ndtr(x: f64) -> f64 {
    if x > 0.0 {
        (-0.5 * libm::erfc(x * FRAC_1_SQRT_2)).ln_1p()
    } else if x >= -5.0 {
        (0.5 * libm::erfc(-x * FRAC_1_SQRT_2)).ln()
    } else {
        -0.5 * x * x - LN_SQRT_2PI + mills_ratio_tail(-x).ln()
    }
}

/// Inverse Mills ratio `φ(x)/Φ(x)`, stable for all finite `x` (≈ −x for x → −∞).
fn inverse_mills(x: f64) -> f64 {
    if x >= -5.0 {
        (-0.5 * x * x - LN_SQRT_2PI - log_ndtr(x)).exp()
    } else {
        1.0 / mills_ratio_tail(-x)
    }
}

fn log_phi(x: f64) -> f64 {
    -0.5 * x * x - LN_SQRT_2PI
}

/// `ln(Φ(u) − Φ(l))` for `l < u`, without cancellation in either tail.
pub fn log_ndtr_interval(lower: f64, upper: f64) -> f64 {
    if upper <= 0.0 {
        let log_upper = log_ndtr(upper);
        log_upper + (-(log_ndtr(lower) - log_upper).exp_m1()).ln()
    } else if lower >= 0.0 {
        log_ndtr_interval(-upper, -lower)
    } else {
        (0.5 * (libm::erf(upper * FRAC_1_SQRT_2) - libm::erf(lower * FRAC_1_SQRT_2))).ln()
    }
}

/// `(g, g', g'')` of `g(s) = ln(Φ(u + s) − Φ(l + s))` at `s = 0`; `lower = −∞` gives
/// `ln Φ(u)`.
fn log_interval_derivatives(lower: f64, upper: f64) -> (f64, f64, f64) {
    if lower == f64::NEG_INFINITY {
        let lambda = inverse_mills(upper);
        return (log_ndtr(upper), lambda, -lambda * (upper + lambda));
    }
    if upper <= 0.0 {
        let lambda = inverse_mills(upper);
        let one_minus_cdf_ratio = -(log_ndtr(lower) - log_ndtr(upper)).exp_m1();
        let pdf_ratio = (0.5 * (upper - lower) * (upper + lower)).exp();
        let value = log_ndtr(upper) + one_minus_cdf_ratio.ln();
        let d1 = lambda * -(0.5 * (upper - lower) * (upper + lower)).exp_m1() / one_minus_cdf_ratio;
        let d2 = lambda * (-upper + lower * pdf_ratio) / one_minus_cdf_ratio - d1 * d1;
        (value, d1, d2)
    } else if lower >= 0.0 {
        let (value, d1, d2) = log_interval_derivatives(-upper, -lower);
        (value, -d1, d2)
    } else {
        let value = log_ndtr_interval(lower, upper);
        let mass = value.exp();
        let (pu, pl) = (log_phi(upper).exp(), log_phi(lower).exp());
        let d1 = (pu - pl) / mass;
        let d2 = (-upper * pu + lower * pl) / mass - d1 * d1;
        (value, d1, d2)
    }
}

/// `ln(eᵃ + eᵇ)`.
fn log_add_exp(a: f64, b: f64) -> f64 {
    let high = a.max(b);
    if high == f64::NEG_INFINITY {
        return high;
    }
    high + ((a - high).exp() + (b - high).exp()).ln()
}

// ---------------------------------------------------------------------------------------------
// The posterior in structure-of-arrays form.

/// `ln p(τ)` up to a constant, with each vehicle reduced to `u_i = b_i + a_i·τ`,
/// `u_i = (w_i − d_i(τ))/σ_i`, and for two-sided lanes `l_i = u_i − 2w_i/σ_i`.
struct Posterior {
    slope_east: Vec<f64>,
    slope_north: Vec<f64>,
    intercept: Vec<f64>,
    /// `2w_i/σ_i` for two-sided lanes, `+∞` for one-sided ones.
    gap: Vec<f64>,
    /// `ln(1 − ε_i)`.
    log_inlier: Vec<f64>,
    /// `ln(ε_i c_i)`, `−∞` when ε_i = 0.
    log_outlier: Vec<f64>,
    any_outlier: bool,
    prior_mean: Vector2<f64>,
    prior_precision: f64,
}

impl Posterior {
    fn new(vehicles: &[Vehicle], prior: &Prior, epsilon: &[f64]) -> Self {
        let n = vehicles.len();
        let mut model = Posterior {
            slope_east: Vec::with_capacity(n),
            slope_north: Vec::with_capacity(n),
            intercept: Vec::with_capacity(n),
            gap: Vec::with_capacity(n),
            log_inlier: Vec::with_capacity(n),
            log_outlier: Vec::with_capacity(n),
            any_outlier: epsilon.iter().any(|&e| e > 0.0),
            prior_mean: prior.mean,
            prior_precision: 1.0 / (prior.std_m * prior.std_m),
        };
        for (v, &eps) in vehicles.iter().zip(epsilon) {
            let sigma = v.sigma.max(SIGMA_FLOOR_M);
            model.slope_east.push(v.normal.x / sigma);
            model.slope_north.push(v.normal.y / sigma);
            model.intercept.push((v.half_width - v.offset()) / sigma);
            model.gap.push(if v.two_sided {
                2.0 * v.half_width / sigma
            } else {
                f64::INFINITY
            });
            model.log_inlier.push((-eps).ln_1p());
            let broad = (2.0 * v.half_width / BROAD_CORRIDOR_M).min(1.0);
            model.log_outlier.push((eps * broad).ln());
        }
        model
    }

    fn len(&self) -> usize {
        self.intercept.len()
    }

    fn standardized(&self, i: usize, tau: &Vector2<f64>) -> f64 {
        self.intercept[i] + self.slope_east[i] * tau.x + self.slope_north[i] * tau.y
    }

    /// `ln L_i` at standardized upper limit `u`.
    fn log_likelihood(&self, i: usize, upper: f64) -> f64 {
        let gap = self.gap[i];
        if gap.is_infinite() {
            log_ndtr(upper)
        } else {
            log_ndtr_interval(upper - gap, upper)
        }
    }

    fn log_prior(&self, tau: &Vector2<f64>) -> f64 {
        -0.5 * self.prior_precision * (tau - self.prior_mean).norm_squared()
    }

    /// `ln p(τ)` up to an additive constant.
    fn log_density(&self, tau: &Vector2<f64>) -> f64 {
        let mut total = self.log_prior(tau);
        if self.any_outlier {
            for i in 0..self.len() {
                let log_l = self.log_likelihood(i, self.standardized(i, tau));
                total += log_add_exp(self.log_inlier[i] + log_l, self.log_outlier[i]);
            }
        } else {
            for i in 0..self.len() {
                total += self.log_likelihood(i, self.standardized(i, tau));
            }
        }
        total
    }

    /// `−ln p`, its gradient and Hessian.
    fn objective(&self, tau: &Vector2<f64>) -> (f64, Vector2<f64>, Matrix2<f64>) {
        let mut value = -self.log_prior(tau);
        let mut gradient = (tau - self.prior_mean) * self.prior_precision;
        let mut hessian = Matrix2::identity() * self.prior_precision;
        for i in 0..self.len() {
            let upper = self.standardized(i, tau);
            let lower = upper - self.gap[i];
            let (g, mut d1, mut d2) = log_interval_derivatives(lower, upper);
            let mut log_m = g;
            if self.log_outlier[i] > f64::NEG_INFINITY {
                let inlier = self.log_inlier[i] + g;
                log_m = log_add_exp(inlier, self.log_outlier[i]);
                let r = (inlier - log_m).exp();
                d2 = r * d2 + r * (1.0 - r) * d1 * d1;
                d1 *= r;
            }
            let a = Vector2::new(self.slope_east[i], self.slope_north[i]);
            value -= log_m;
            gradient -= a * d1;
            hessian -= a * a.transpose() * d2;
        }
        (value, gradient, hessian)
    }
}

/// Symmetric 2×2 matrix with eigenvalues clamped to at least `floor`.
fn clamp_positive(matrix: &Matrix2<f64>, floor: f64) -> Matrix2<f64> {
    let eigen = SymmetricEigen::new(*matrix);
    let values = eigen
        .eigenvalues
        .map(|v| if v.is_finite() { v.max(floor) } else { floor });
    eigen.eigenvectors * Matrix2::from_diagonal(&values) * eigen.eigenvectors.transpose()
}

/// Damped Newton with Armijo backtracking on `−ln p` from `start`; returns (τ, −ln p).
fn newton(posterior: &Posterior, start: Vector2<f64>) -> (Vector2<f64>, f64) {
    let floor = posterior.prior_precision * 1e-3;
    let mut tau = start;
    let (mut value, mut gradient, mut hessian) = posterior.objective(&tau);
    for _ in 0..200 {
        let step = match clamp_positive(&hessian, floor).try_inverse() {
            Some(inverse) => -(inverse * gradient),
            None => -gradient / floor,
        };
        if !step.iter().all(|s| s.is_finite()) {
            break;
        }
        let slope = gradient.dot(&step);
        let mut t = 1.0;
        let mut accepted = None;
        for _ in 0..60 {
            let candidate = tau + step * t;
            let (v, g, h) = posterior.objective(&candidate);
            if v.is_finite() && v <= value + 1e-4 * t * slope {
                accepted = Some((candidate, v, g, h));
                break;
            }
            t *= 0.5;
        }
        let Some((candidate, v, g, h)) = accepted else {
            break;
        };
        let moved = (candidate - tau).norm();
        let decrease = value - v;
        tau = candidate;
        value = v;
        gradient = g;
        hessian = h;
        if moved <= 1e-12 * (1.0 + tau.norm()) || decrease <= 1e-15 * value.abs().max(1.0) {
            break;
        }
    }
    (tau, value)
}

// ---------------------------------------------------------------------------------------------
// Quadrature.

/// Probabilists' Gauss–Hermite nodes and log-weights (`∫ f e^{−x²/2} ≈ Σ w f(x)`), by
/// Golub–Welsch on the Jacobi matrix with off-diagonal `√k`.
fn hermite_rule(order: usize) -> &'static (Vec<f64>, Vec<f64>) {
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
struct Moments {
    mass: f64,
    first: Vector2<f64>,
    second: Matrix2<f64>,
}

impl Moments {
    fn zero() -> Self {
        Self {
            mass: 0.0,
            first: Vector2::zeros(),
            second: Matrix2::zeros(),
        }
    }

    fn add(&mut self, weight: f64, y: &Vector2<f64>) {
        self.mass += weight;
        self.first += y * weight;
        self.second += y * y.transpose() * weight;
    }

    fn scaled(&self, factor: f64) -> Self {
        Self {
            mass: self.mass * factor,
            first: self.first * factor,
            second: self.second * factor,
        }
    }

    fn plus(&self, other: &Self) -> Self {
        Self {
            mass: self.mass + other.mass,
            first: self.first + other.first,
            second: self.second + other.second,
        }
    }

    /// `Σ |components|` of the difference, a scalar error measure.
    fn distance(&self, other: &Self) -> f64 {
        (self.mass - other.mass).abs()
            + (self.first - other.first).abs().sum()
            + (self.second - other.second).abs().sum()
    }

    /// Mean and covariance, if the mass is positive and the covariance finite.
    fn mean_covariance(&self) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        if !(self.mass > 0.0) || !self.mass.is_finite() {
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
struct Frame {
    origin: Vector2<f64>,
    map: Matrix2<f64>,
}

impl Frame {
    fn to_tau(&self, y: &Vector2<f64>) -> Vector2<f64> {
        self.origin + self.map * y
    }

    /// Mean and covariance of τ from moments in y.
    fn summarize(&self, moments: &Moments) -> Option<(Vector2<f64>, Matrix2<f64>)> {
        let (mean, covariance) = moments.mean_covariance()?;
        Some((
            self.to_tau(&mean),
            self.map * covariance * self.map.transpose(),
        ))
    }
}

struct Summary {
    mean: Vector2<f64>,
    covariance: Matrix2<f64>,
}

fn gauss_hermite(
    posterior: &Posterior,
    frame: &Frame,
    order: usize,
    reference: f64,
) -> Option<Summary> {
    let (nodes, log_weights) = hermite_rule(order);
    let mut moments = Moments::zero();
    for (&x, &lwx) in nodes.iter().zip(log_weights) {
        for (&y, &lwy) in nodes.iter().zip(log_weights) {
            let z = Vector2::new(x, y);
            let log_f = posterior.log_density(&frame.to_tau(&z)) - reference;
            let weight = (lwx + lwy + 0.5 * (x * x + y * y) + log_f).exp();
            moments.add(weight, &z);
        }
    }
    if !moments.mass.is_finite() {
        return None;
    }
    let (mean, covariance) = frame.summarize(&moments)?;
    Some(Summary { mean, covariance })
}

fn relative_difference(a: &Matrix2<f64>, b: &Matrix2<f64>) -> f64 {
    (a - b).norm() / b.norm().max(f64::MIN_POSITIVE)
}

/// Gauss–Kronrod (3, 7) on [−1, 1]: nodes, Kronrod weights, Gauss weights (0 off the
/// Gauss nodes).
const KRONROD_NODES: [f64; 7] = [
    -0.960_491_268_708_020_3,
    -0.774_596_669_241_483_4,
    -0.434_243_749_346_802_6,
    0.0,
    0.434_243_749_346_802_6,
    0.774_596_669_241_483_4,
    0.960_491_268_708_020_3,
];
const KRONROD_WEIGHTS: [f64; 7] = [
    0.104_656_226_026_467_3,
    0.268_488_089_868_333_4,
    0.401_397_414_775_962_2,
    0.450_916_538_658_474_1,
    0.401_397_414_775_962_2,
    0.268_488_089_868_333_4,
    0.104_656_226_026_467_3,
];
const GAUSS3_WEIGHTS: [f64; 7] = [
    0.0,
    0.555_555_555_555_555_6,
    0.0,
    0.888_888_888_888_888_9,
    0.0,
    0.555_555_555_555_555_6,
    0.0,
];

#[derive(Debug, Clone, Copy)]
struct Cell {
    center: Vector2<f64>,
    half: Vector2<f64>,
    moments: Moments,
    error: f64,
}

impl PartialEq for Cell {
    fn eq(&self, other: &Self) -> bool {
        self.error == other.error
    }
}
impl Eq for Cell {}
impl PartialOrd for Cell {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Cell {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.error.total_cmp(&other.error)
    }
}

/// Tensor points of the (3, 7) rule on a cell: (y, Kronrod weight, Gauss weight).
fn cell_points(
    center: &Vector2<f64>,
    half: &Vector2<f64>,
) -> impl Iterator<Item = (Vector2<f64>, f64, f64)> {
    let (center, half) = (*center, *half);
    let area = half.x * half.y;
    (0..7).flat_map(move |i| {
        (0..7).map(move |j| {
            let y = Vector2::new(
                center.x + half.x * KRONROD_NODES[i],
                center.y + half.y * KRONROD_NODES[j],
            );
            (
                y,
                area * KRONROD_WEIGHTS[i] * KRONROD_WEIGHTS[j],
                area * GAUSS3_WEIGHTS[i] * GAUSS3_WEIGHTS[j],
            )
        })
    })
}

/// Evaluates a cell; returns it and the largest `ln p − reference` seen.
fn evaluate_cell(
    posterior: &Posterior,
    frame: &Frame,
    center: Vector2<f64>,
    half: Vector2<f64>,
    reference: f64,
) -> (Cell, f64) {
    let mut kronrod = Moments::zero();
    let mut gauss = Moments::zero();
    let mut highest = f64::NEG_INFINITY;
    for (y, wk, wg) in cell_points(&center, &half) {
        let log_f = posterior.log_density(&frame.to_tau(&y)) - reference;
        highest = highest.max(log_f);
        let f = log_f.exp();
        kronrod.add(wk * f, &y);
        if wg > 0.0 {
            gauss.add(wg * f, &y);
        }
    }
    let error = kronrod.distance(&gauss);
    (
        Cell {
            center,
            half,
            moments: kronrod,
            error,
        },
        highest,
    )
}

/// Radius along unit direction `direction` (Laplace frame) where `ln p` first falls
/// `LEVEL_SET_DROP` below the mode; for ε > 0 the farthest such crossing found by doubling.
fn level_set_radius(
    posterior: &Posterior,
    laplace: &Frame,
    direction: Vector2<f64>,
    reference: f64,
) -> f64 {
    let above = |r: f64| {
        posterior.log_density(&laplace.to_tau(&(direction * r))) - reference > -LEVEL_SET_DROP
    };
    let extra_doublings = if posterior.any_outlier { 6 } else { 0 };
    let mut inside = 0.0;
    let mut r = 0.25;
    let mut outside = None;
    let mut misses = 0;
    for _ in 0..80 {
        if above(r) {
            inside = r;
            outside = None;
            misses = 0;
        } else {
            outside.get_or_insert(r);
            misses += 1;
            if misses > extra_doublings {
                break;
            }
        }
        r *= 2.0;
    }
    let mut outside = outside.unwrap_or(r);
    for _ in 0..60 {
        let middle = 0.5 * (inside + outside);
        if above(middle) {
            inside = middle;
        } else {
            outside = middle;
        }
        if outside - inside <= 1e-3 * outside {
            break;
        }
    }
    outside
}

struct AdaptiveResult {
    summary: Option<Summary>,
    mean_error_m: f64,
    covariance_error: f64,
    converged: bool,
    cells: Vec<Cell>,
    frame: Frame,
    reference: f64,
}

fn adaptive(posterior: &Posterior, laplace: &Frame, mut reference: f64) -> AdaptiveResult {
    // Box in the Laplace frame from 16 rays, widened by 25 %.
    let mut low = Vector2::repeat(f64::INFINITY);
    let mut high = Vector2::repeat(f64::NEG_INFINITY);
    for k in 0..16 {
        let angle = 2.0 * PI * k as f64 / 16.0;
        let direction = Vector2::new(angle.cos(), angle.sin());
        let point = direction * level_set_radius(posterior, laplace, direction, reference);
        low = low.inf(&point);
        high = high.sup(&point);
    }
    let center = (low + high) * 0.5;
    let half = ((high - low) * 0.5 * 1.25).map(|h| h.max(1e-9));
    let (mut low, mut high) = (center - half, center + half);
    // The level set is convex for ε = 0: if no point of the box boundary is above the level,
    // the set lies inside. Check 65 points per edge; push out any edge that is crossed.
    for _ in 0..12 {
        let mut crossed = [false; 4];
        for k in 0..=64 {
            let t = k as f64 / 64.0;
            let x = low.x + t * (high.x - low.x);
            let y = low.y + t * (high.y - low.y);
            let edges = [
                Vector2::new(low.x, y),
                Vector2::new(high.x, y),
                Vector2::new(x, low.y),
                Vector2::new(x, high.y),
            ];
            for (side, z) in edges.iter().enumerate() {
                if !crossed[side]
                    && posterior.log_density(&laplace.to_tau(z)) - reference > -LEVEL_SET_DROP
                {
                    crossed[side] = true;
                }
            }
        }
        if !crossed.iter().any(|&c| c) {
            break;
        }
        let size = high - low;
        if crossed[0] {
            low.x -= 0.5 * size.x;
        }
        if crossed[1] {
            high.x += 0.5 * size.x;
        }
        if crossed[2] {
            low.y -= 0.5 * size.y;
        }
        if crossed[3] {
            high.y += 0.5 * size.y;
        }
    }
    let center = (low + high) * 0.5;
    let half = (high - low) * 0.5;
    let frame = Frame {
        origin: laplace.to_tau(&center),
        map: laplace.map * Matrix2::from_diagonal(&half),
    };
    // Box-normalised frame y ∈ [−1, 1]²: 4 × 4 initial cells.
    let mut heap = BinaryHeap::new();
    let mut done = Vec::new();
    let initial_half = Vector2::new(0.25, 0.25);
    for i in 0..4 {
        for j in 0..4 {
            let c = Vector2::new(-0.75 + 0.5 * i as f64, -0.75 + 0.5 * j as f64);
            let (cell, highest) = evaluate_cell(posterior, &frame, c, initial_half, reference);
            heap.push(cell);
            if highest > 20.0 {
                rescale(&mut heap, &mut done, &mut reference, highest);
            }
        }
    }
    let mut converged = false;
    loop {
        let total = heap
            .iter()
            .chain(done.iter())
            .fold(Moments::zero(), |acc: Moments, c: &Cell| {
                acc.plus(&c.moments)
            });
        let error: f64 = heap.iter().map(|c| c.error).sum();
        if error <= ADAPTIVE_RELATIVE_TOLERANCE * total.mass && total.mass > 0.0 {
            converged = true;
            break;
        }
        if heap.len() + done.len() + 3 > MAX_ADAPTIVE_CELLS {
            break;
        }
        let Some(cell) = heap.pop() else { break };
        if cell.half.x < 1e-12 || cell.error == 0.0 {
            done.push(cell);
            continue;
        }
        let quarter = cell.half * 0.5;
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            let c = cell.center + Vector2::new(sx * quarter.x, sy * quarter.y);
            let (child, highest) = evaluate_cell(posterior, &frame, c, quarter, reference);
            heap.push(child);
            if highest > 20.0 {
                rescale(&mut heap, &mut done, &mut reference, highest);
            }
        }
    }
    let cells: Vec<Cell> = heap.into_iter().chain(done).collect();
    let total = cells
        .iter()
        .fold(Moments::zero(), |acc, c| acc.plus(&c.moments));
    let error: f64 = cells.iter().map(|c| c.error).sum();
    let summary = frame
        .summarize(&total)
        .map(|(mean, covariance)| Summary { mean, covariance });
    let relative_error = error / total.mass.max(f64::MIN_POSITIVE);
    let (mean_error_m, covariance_error) = match &summary {
        Some(s) => (
            frame.map.norm() * relative_error,
            (frame.map.norm_squared() * relative_error)
                / s.covariance.norm().max(f64::MIN_POSITIVE),
        ),
        None => (f64::INFINITY, f64::INFINITY),
    };
    AdaptiveResult {
        summary,
        mean_error_m,
        covariance_error,
        converged,
        cells,
        frame,
        reference,
    }
}

fn rescale(heap: &mut BinaryHeap<Cell>, done: &mut [Cell], reference: &mut f64, highest: f64) {
    let factor = (-highest).exp();
    let cells: Vec<Cell> = std::mem::take(heap).into_vec();
    for mut cell in cells {
        cell.moments = cell.moments.scaled(factor);
        cell.error *= factor;
        heap.push(cell);
    }
    for cell in done.iter_mut() {
        cell.moments = cell.moments.scaled(factor);
        cell.error *= factor;
    }
    *reference += highest;
}

// ---------------------------------------------------------------------------------------------

fn validate(vehicles: &[Vehicle], params: &WeightedParams) -> Result<Vec<f64>, EstimatorError> {
    if vehicles.is_empty() {
        return Err(EstimatorError::NoVehicles);
    }
    let prior = &params.prior;
    if !(prior.std_m > 0.0) || !prior.std_m.is_finite() {
        return Err(EstimatorError::InvalidPrior {
            field: "std_m",
            value: prior.std_m,
        });
    }
    for value in prior.mean.iter() {
        if !value.is_finite() {
            return Err(EstimatorError::InvalidPrior {
                field: "mean",
                value: *value,
            });
        }
    }
    let valid = |e: f64| (0.0..1.0).contains(&e);
    if !valid(params.outlier_probability) {
        return Err(EstimatorError::InvalidOutlierProbability {
            index: None,
            value: params.outlier_probability,
        });
    }
    if params.vehicle_outlier_probability.len() > vehicles.len() {
        return Err(EstimatorError::OutlierOverrideCount {
            count: params.vehicle_outlier_probability.len(),
            vehicles: vehicles.len(),
        });
    }
    let mut epsilon = vec![params.outlier_probability; vehicles.len()];
    for (index, value) in params.vehicle_outlier_probability.iter().enumerate() {
        if let Some(value) = *value {
            if !valid(value) {
                return Err(EstimatorError::InvalidOutlierProbability {
                    index: Some(index),
                    value,
                });
            }
            epsilon[index] = value;
        }
    }
    Ok(epsilon)
}

/// Posterior mean and covariance of the common error under the weighted model (module docs).
///
/// Never fails for validated vehicles (≥ 1) and valid parameters; errors are
/// `no_vehicles`, `invalid_prior` (`std_m` not finite and > 0, or a non-finite mean),
/// `invalid_outlier_probability` (ε outside [0, 1), or more overrides than vehicles).
pub fn estimate_weighted(
    vehicles: &[Vehicle],
    params: &WeightedParams,
) -> Result<WeightedEstimate, EstimatorError> {
    let epsilon = validate(vehicles, params)?;
    let centroid = estimate_centroid(vehicles);
    let feasible = centroid.status != Status::Infeasible;
    let posterior = Posterior::new(vehicles, &params.prior, &epsilon);

    // Mode: several starts, keep the best.
    let mut starts = vec![params.prior.mean];
    if let Some(c) = centroid.common_error {
        starts.push(c);
    }
    let mut best = (params.prior.mean, f64::INFINITY);
    if posterior.any_outlier {
        let robust = Posterior::new(vehicles, &params.prior, &vec![0.0; vehicles.len()]);
        starts.push(newton(&robust, starts[starts.len() - 1]).0);
    }
    for start in starts {
        let candidate = newton(&posterior, start);
        if candidate.1 < best.1 || !best.1.is_finite() {
            best = candidate;
        }
    }
    let mode = best.0;
    let reference = posterior.log_density(&mode);
    let (_, _, hessian) = posterior.objective(&mode);
    let eigen_floor = (hessian.norm() * 1e-12).max(posterior.prior_precision * 1e-6);
    let covariance_laplace = clamp_positive(&hessian, eigen_floor)
        .try_inverse()
        .unwrap_or_else(|| Matrix2::identity() * params.prior.std_m.powi(2));
    let root = covariance_laplace
        .cholesky()
        .map(|c| c.l())
        .unwrap_or_else(|| Matrix2::identity() * params.prior.std_m);
    let laplace = Frame {
        origin: mode,
        map: root,
    };

    // Gauss–Hermite ladder.
    let mut evaluations = 0;
    let mut previous: Option<Summary> = None;
    let mut accepted = None;
    for &order in &HERMITE_ORDERS {
        evaluations += order * order;
        let current = gauss_hermite(&posterior, &laplace, order, reference);
        if let (Some(p), Some(c)) = (&previous, &current) {
            let mean_difference = (c.mean - p.mean).norm();
            let covariance_difference = relative_difference(&p.covariance, &c.covariance);
            let positive = c.covariance.determinant() > 0.0 && c.covariance[(0, 0)] > 0.0;
            if positive
                && mean_difference <= MEAN_TOLERANCE_M
                && covariance_difference <= RELATIVE_TOLERANCE
            {
                accepted = Some((order, mean_difference, covariance_difference));
            }
        }
        if accepted.is_some() {
            previous = current;
            break;
        }
        previous = current;
    }

    let epsilon_positive = posterior.any_outlier;
    let (mean, covariance, diagnostics, outlier_probability) =
        if let (Some((order, mean_error, cov_error)), Some(summary)) = (accepted, previous) {
            let outliers = if epsilon_positive {
                outlier_expectation_hermite(&posterior, &laplace, order, reference)
            } else {
                vec![0.0; vehicles.len()]
            };
            (
                summary.mean,
                summary.covariance,
                WeightedDiagnostics {
                    mode,
                    rule: QuadratureRule::GaussHermite { order },
                    mean_error_estimate_m: mean_error,
                    covariance_relative_error_estimate: cov_error,
                    converged: true,
                    evaluations,
                },
                outliers,
            )
        } else {
            let result = adaptive(&posterior, &laplace, reference);
            let cells = result.cells.len();
            evaluations += 49 * cells + 16 * 200;
            let (mean, covariance) = match &result.summary {
                Some(s) => (s.mean, s.covariance),
                // Unreachable for finite input (the mode's cell has positive mass); fall back to
                // the Laplace approximation rather than fail.
                None => (mode, covariance_laplace),
            };
            let outliers = if epsilon_positive {
                outlier_expectation_cells(&posterior, &result)
            } else {
                vec![0.0; vehicles.len()]
            };
            (
                mean,
                covariance,
                WeightedDiagnostics {
                    mode,
                    rule: QuadratureRule::Adaptive { cells },
                    mean_error_estimate_m: result.mean_error_m,
                    covariance_relative_error_estimate: result.covariance_error,
                    converged: result.converged,
                    evaluations,
                },
                outliers,
            )
        };

    let constraint_margin_sigma = vehicles
        .iter()
        .map(|v| {
            let sigma = v.sigma.max(SIGMA_FLOOR_M);
            let d = v.offset() - v.normal.dot(&mean);
            let margin = if v.two_sided {
                v.half_width - d.abs()
            } else {
                v.half_width - d
            };
            margin / sigma
        })
        .collect();
    Ok(WeightedEstimate {
        common_error: mean,
        covariance,
        feasible,
        outlier_probability,
        constraint_margin_sigma,
        diagnostics,
    })
}

/// Adds `weight · ε_i c_i / M_i(τ)` per vehicle.
fn accumulate_outliers(posterior: &Posterior, tau: &Vector2<f64>, weight: f64, sums: &mut [f64]) {
    for (i, sum) in sums.iter_mut().enumerate() {
        let log_out = posterior.log_outlier[i];
        if log_out == f64::NEG_INFINITY {
            continue;
        }
        let log_l = posterior.log_likelihood(i, posterior.standardized(i, tau));
        let log_m = log_add_exp(posterior.log_inlier[i] + log_l, log_out);
        *sum += weight * (log_out - log_m).exp();
    }
}

fn outlier_expectation_hermite(
    posterior: &Posterior,
    frame: &Frame,
    order: usize,
    reference: f64,
) -> Vec<f64> {
    let (nodes, log_weights) = hermite_rule(order);
    let mut sums = vec![0.0; posterior.len()];
    let mut mass = 0.0;
    for (&x, &lwx) in nodes.iter().zip(log_weights) {
        for (&y, &lwy) in nodes.iter().zip(log_weights) {
            let tau = frame.to_tau(&Vector2::new(x, y));
            let log_f = posterior.log_density(&tau) - reference;
            let weight = (lwx + lwy + 0.5 * (x * x + y * y) + log_f).exp();
            mass += weight;
            accumulate_outliers(posterior, &tau, weight, &mut sums);
        }
    }
    sums.iter().map(|s| (s / mass).clamp(0.0, 1.0)).collect()
}

fn outlier_expectation_cells(posterior: &Posterior, result: &AdaptiveResult) -> Vec<f64> {
    let mut sums = vec![0.0; posterior.len()];
    let mut mass = 0.0;
    for cell in &result.cells {
        if cell.moments.mass <= 0.0 {
            continue;
        }
        for (y, wk, _) in cell_points(&cell.center, &cell.half) {
            let tau = result.frame.to_tau(&y);
            let weight = wk * (posterior.log_density(&tau) - result.reference).exp();
            mass += weight;
            accumulate_outliers(posterior, &tau, weight, &mut sums);
        }
    }
    if !(mass > 0.0) {
        return vec![0.0; posterior.len()];
    }
    sums.iter().map(|s| (s / mass).clamp(0.0, 1.0)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// References for ln Φ computed with mpmath at 40 digits (`mpmath.log(mpmath.ncdf(x))`).
    #[test]
    fn log_ndtr_matches_references_across_tails() {
        let references = [
            (0.0, -0.693_147_180_559_945_3),
            (1.0, -0.172_753_779_023_449_9),
            (-1.0, -1.841_021_645_009_263_5),
            (3.0, -0.001_350_809_964_748_193_8),
            (-4.999_999, -15.064_993_207_485_242),
            (-5.0, -15.064_998_393_988_726),
            (-5.000_001, -15.065_003_580_493_177),
            (-7.5, -31.075_890_902_890_001),
            (-10.0, -53.231_285_150_512_47),
            (-40.0, -804.608_442_013_753_8),
            (8.0, -6.220_960_574_271_786e-16),
        ];
        for (x, expected) in references {
            let got = log_ndtr(x);
            assert!(
                ((got - expected) / expected).abs() < 1e-13,
                "x = {x}: got {got}, expected {expected}"
            );
        }
        assert!(log_ndtr(-1e6).is_finite());
    }

    #[test]
    fn interval_derivatives_match_finite_differences() {
        for (lower, upper) in [
            (f64::NEG_INFINITY, 0.3),
            (f64::NEG_INFINITY, -12.0),
            (-1.0, 2.0),
            (-30.0, -25.0),
            (25.0, 27.0),
            (-0.01, 0.01),
        ] {
            let (v, d1, d2) = log_interval_derivatives(lower, upper);
            let f = |s: f64| log_interval_derivatives(lower + s, upper + s).0;
            let h = 1e-4;
            let fd1 = (f(h) - f(-h)) / (2.0 * h);
            let fd2 = (f(h) - 2.0 * v + f(-h)) / (h * h);
            assert!(
                (d1 - fd1).abs() <= 1e-6 * (1.0 + d1.abs()),
                "{lower},{upper}: {d1} vs {fd1}"
            );
            assert!(
                (d2 - fd2).abs() <= 1e-4 * (1.0 + d2.abs()),
                "{lower},{upper}: {d2} vs {fd2}"
            );
        }
    }

    #[test]
    fn kronrod_rule_integrates_degree_ten_exactly() {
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
    fn hermite_rules_integrate_gaussian_moments() {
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
