//! The expansion fast path: Gauss–Hermite quadrature of a Taylor-collapsed posterior, for
//! posteriors that are near-Gaussian on the scale of every smooth factor (many vehicles).
//!
//! # Idea
//! In the Laplace frame `τ = τ̂ + L z` every vehicle's factor depends on `z` only through
//! `u_i(z) = u_i(0) + c_i·z`, `c_i = Lᵀ a_i`. Over the tensor grid of the order-10
//! Gauss–Hermite rule ([`CLASSIFYING_ORDER`], largest node `x_max` = 4.86), `u_i` moves by at
//! most `s_i = x_max (|c_i,1| + |c_i,2|)`. Each vehicle is one of
//! - **flat**: the factor is within `e^{−8.5²/2}` of its constant everywhere in the whitened
//!   disc of radius 6 (`HERMITE_SAFE_RADIUS`) (`u_i(0) − r|c_i| > 8.5`, and for a two-sided lane also
//!   `u_i(0) + r|c_i| − gap_i < −8.5`); it is dropped (`ln Φ(8.5) = −9.5e-18`), except that
//!   its constant outlier responsibility is still reported;
//! - **smooth**: `s_i ≤` [`SMOOTH_SPAN`]; its `ln M_i` is replaced by its degree-8 Taylor
//!   polynomial in `c_i·z` (`taylor.rs`), and all smooth vehicles are summed into one
//!   bivariate polynomial of degree 8 (45 coefficients) in a single O(N) pass;
//! - **sharp**: anything else (and, without outliers, a factor whose `u` can fall below
//!   [`LOWEST_EXPANDED_U`], where the cumulant formulas cancel, or a two-sided lane narrower
//!   than [`MIN_EXPANDED_GAP`]); it is evaluated exactly at every node.
//!
//! The log-density at a node then costs 45 multiply-adds plus the sharp vehicles, instead of
//! N factor evaluations, so a rule of order 10 (100 nodes) costs about as much as two exact
//! log-density evaluations at N = 2 000. Orders 14 and 20 (largest nodes 5.19 and 5.39)
//! reach a little beyond the classifying grid, where a smooth factor's `u` moves by up to
//! 2.8; their moments carry the truncation test below like the others. When more than
//! [`MAX_SHARP_SHARE`] of the vehicles are sharp the path is not tried: a node would cost
//! about an exact evaluation, and a refusal would repeat the exact ladder's orders.
//!
//! # When it applies (else the exact ladder and the adaptive fallback run, unchanged)
//! - No outlier conflict at the mode (as for the exact Gauss–Hermite ladder).
//! - Two consecutive orders of [`EXPANSION_ORDERS`] agree to the mean tolerance
//!   ([`super::Tolerances`]: [`super::MEAN_TOLERANCE_M`] for an estimate) in the mean and
//!   the relative one ([`super::RELATIVE_TOLERANCE`]) in covariance and mass, and neither is
//!   blind to a sharp vehicle (the exact ladder's test, applied to the sharp vehicles; smooth
//!   vehicles are seen by the polynomial at every node, flat ones do not matter).
//! - The truncation is negligible: the moments of the degree-6 truncation differ from those of
//!   the degree-8 polynomial by less than the same tolerances. The degree-8 result is
//!   returned, with the larger of the two differences as its error estimate.
//!
//! Validated against brute-force grid integration in `tests/weighted_accuracy.rs` (realised
//! draws with N = 150 to 2 000, σ = 0.3 and 0.71 m, ε = 0 and 0.01; orders 10 and 14 taken
//! at N = 150 to 250, where the mean is within 5e-6 m of brute force).

use nalgebra::{Matrix2, Vector2};

use super::posterior::{Posterior, FLAT_U};
use super::quadrature::{
    hermite_blind_among, hermite_rule, relative_difference, Frame, Moments, Summary,
    HERMITE_SAFE_RADIUS,
};
use super::taylor::{log_factor_taylor, taylor_from_ratios, TAYLOR_DEGREE};
use super::Tolerances;
use crate::cancel::{CancelToken, Cancelled};

/// Gauss–Hermite orders of the fast path (those of the exact ladder).
pub(super) const EXPANSION_ORDERS: [usize; 5] = super::HERMITE_ORDERS;
/// The order whose largest node classifies the vehicles (its grid is where `SMOOTH_SPAN` holds).
const CLASSIFYING_ORDER: usize = 10;
/// Largest share of sharp vehicles for which the fast path is tried.
pub const MAX_SHARP_SHARE: f64 = 0.8;
/// Largest change of `u_i` over the grid for which a vehicle's factor is expanded.
pub const SMOOTH_SPAN: f64 = 2.5;
/// Without outliers, factors whose `u` can fall below this are evaluated exactly.
pub const LOWEST_EXPANDED_U: f64 = -6.0;
/// Two-sided lanes with `2w/σ` below this are evaluated exactly.
pub const MIN_EXPANDED_GAP: f64 = 0.5;

const N: usize = TAYLOR_DEGREE + 1;
/// Degree of the truncation whose moments are compared with the full polynomial's.
const LOW_DEGREE: usize = TAYLOR_DEGREE - 2;

/// A bivariate polynomial `Σ_{a+b≤6} k[a][b] x^a y^b`.
#[derive(Clone)]
struct Polynomial {
    k: [[f64; N]; N],
}

impl Polynomial {
    /// Values of the degree-8 polynomial and of its truncation to degree 6 at `z`.
    fn eval(&self, z: &Vector2<f64>) -> (f64, f64) {
        let mut xp = [1.0; N];
        let mut yp = [1.0; N];
        for d in 1..N {
            xp[d] = xp[d - 1] * z.x;
            yp[d] = yp[d - 1] * z.y;
        }
        let (mut full, mut low) = (0.0, 0.0);
        for (a, (coefficients, x_power)) in self.k.iter().zip(xp).enumerate() {
            let mut row = 0.0;
            let mut row_low = 0.0;
            for (b, (k, y_power)) in coefficients.iter().zip(yp).take(N - a).enumerate() {
                let t = k * y_power;
                row += t;
                if a + b <= LOW_DEGREE {
                    row_low += t;
                }
            }
            full += row * x_power;
            low += row_low * x_power;
        }
        (full, low)
    }
}

/// A sharp vehicle, evaluated exactly: its index, `u_i(0)` and `c_i`.
struct Sharp {
    index: usize,
    u0: f64,
    c: Vector2<f64>,
}

/// A smooth vehicle kept for its outlier responsibility: index, `c_i`, `g₁…g₄` at `u_i(0)` and
/// `ln(ε_i c_i / M_i(u_i(0)))`.
struct Smooth {
    index: usize,
    c: Vector2<f64>,
    g: [f64; 4],
    log_responsibility: f64,
}

/// The collapsed posterior in one frame.
struct Collapsed {
    polynomial: Polynomial,
    sharp: Vec<Sharp>,
    smooth: Vec<Smooth>,
    /// Constant responsibility of the flat vehicles (index, value).
    flat: Vec<(usize, f64)>,
}

fn collapse(posterior: &Posterior, frame: &Frame, x_max: f64) -> Collapsed {
    let mut k = [[0.0; N]; N];
    // The prior, exactly: −½ s₀⁻² |d + L z|², d = τ̂ − μ₀.
    let precision = posterior.prior_precision;
    let d = frame.origin - posterior.prior_mean;
    let ld = frame.map.transpose() * d;
    let m = frame.map.transpose() * frame.map;
    k[0][0] -= 0.5 * precision * d.norm_squared();
    k[1][0] -= precision * ld.x;
    k[0][1] -= precision * ld.y;
    k[2][0] -= 0.5 * precision * m[(0, 0)];
    k[1][1] -= precision * m[(0, 1)];
    k[0][2] -= 0.5 * precision * m[(1, 1)];
    let mut inverse_factorial = [1.0; N];
    for d in 1..N {
        inverse_factorial[d] = inverse_factorial[d - 1] / d as f64;
    }
    let mut sharp = Vec::new();
    let mut smooth = Vec::new();
    let mut flat = Vec::new();
    let with_outliers = posterior.report_outliers;
    for i in 0..posterior.len() {
        let slope = Vector2::new(posterior.slope_east[i], posterior.slope_north[i]);
        let c = frame.map.transpose() * slope;
        let u0 = posterior.standardized(i, &frame.origin);
        let gap = posterior.gap[i];
        let disc = HERMITE_SAFE_RADIUS * c.norm();
        let span = x_max * (c.x.abs() + c.y.abs());
        let (inlier, outlier) = (posterior.inlier_weight[i], posterior.outlier_weight[i]);
        if u0 - disc > FLAT_U && (gap.is_infinite() || u0 + disc - gap < -FLAT_U) {
            if with_outliers {
                flat.push((i, outlier / (inlier + outlier)));
            }
            continue;
        }
        let regular = if outlier == 0.0 {
            u0 - span >= LOWEST_EXPANDED_U
                && (gap.is_infinite()
                    || (gap >= MIN_EXPANDED_GAP && u0 + span - gap <= -LOWEST_EXPANDED_U))
        } else {
            outlier > 1e-200 && (gap.is_infinite() || gap >= MIN_EXPANDED_GAP)
        };
        if span > SMOOTH_SPAN || !regular {
            sharp.push(Sharp { index: i, u0, c });
            continue;
        }
        // A tabulated one-sided factor gives g(u₀) and g′(u₀) = (1 − ε)φ(u₀)/M without erfc.
        let g = match posterior.tabulated_derivatives(i, u0) {
            Some((value, slope, _)) => taylor_from_ratios(u0, f64::NEG_INFINITY, value, slope, 0.0),
            None => log_factor_taylor(u0, gap, inlier, outlier),
        };
        if !g.iter().all(|v| v.is_finite()) {
            sharp.push(Sharp { index: i, u0, c });
            continue;
        }
        // k[a][b] += g_{a+b} c₁^a c₂^b / (a! b!), the expansion of g_{a+b} (c·z)^{a+b}/(a+b)!;
        // the powers carry their inverse factorials, so the 45 terms are multiplications.
        let mut px = [1.0; N];
        let mut py = [1.0; N];
        for d in 1..N {
            px[d] = px[d - 1] * c.x;
            py[d] = py[d - 1] * c.y;
        }
        for d in 0..N {
            px[d] *= inverse_factorial[d];
            py[d] *= inverse_factorial[d];
        }
        for (a, (row, pa)) in k.iter_mut().zip(px).enumerate() {
            for (b, (kb, pb)) in row.iter_mut().zip(py).take(N - a).enumerate() {
                *kb += g[a + b] * pa * pb;
            }
        }
        if with_outliers && outlier > 0.0 {
            smooth.push(Smooth {
                index: i,
                c,
                g: [g[1], g[2], g[3], g[4]],
                log_responsibility: outlier.ln() - g[0],
            });
        }
    }
    Collapsed {
        polynomial: Polynomial { k },
        sharp,
        smooth,
        flat,
    }
}

/// Moments of one rule under the degree-8 polynomial and its degree-6 truncation, the raw moments of
/// order 3 and 4 (for the outlier responsibilities) and the sharp vehicles' responsibilities.
struct RuleResult {
    full: Moments,
    low: Moments,
    /// `Σ w x^a y^b` for a + b = 3 (index b) and 4 (index b), under the full weights.
    third: [f64; 4],
    fourth: [f64; 5],
    sharp_outliers: Vec<f64>,
}

fn integrate(
    posterior: &Posterior,
    collapsed: &Collapsed,
    order: usize,
    cancel: &CancelToken,
) -> Result<RuleResult, Cancelled> {
    let (nodes, log_weights) = hermite_rule(order);
    let mut full = Moments::zero();
    let mut low = Moments::zero();
    let mut third = [0.0; 4];
    let mut fourth = [0.0; 5];
    let mut node_outliers = vec![0.0; collapsed.sharp.len()];
    let mut sharp_outliers = vec![0.0; collapsed.sharp.len()];
    let reference = {
        let (p, _) = collapsed.polynomial.eval(&Vector2::zeros());
        p + collapsed
            .sharp
            .iter()
            .map(|s| posterior.log_mixture(s.index, s.u0).0)
            .sum::<f64>()
    };
    for (&x, &lwx) in nodes.iter().zip(log_weights) {
        cancel.check()?;
        for (&y, &lwy) in nodes.iter().zip(log_weights) {
            let z = Vector2::new(x, y);
            let (p_full, p_low) = collapsed.polynomial.eval(&z);
            let mut exact = 0.0;
            if posterior.report_outliers {
                for (s, r) in collapsed.sharp.iter().zip(node_outliers.iter_mut()) {
                    let (log_m, responsibility) =
                        posterior.log_mixture(s.index, s.u0 + s.c.dot(&z));
                    exact += log_m;
                    *r = responsibility;
                }
            } else {
                for s in &collapsed.sharp {
                    exact += posterior.log_factor(s.index, s.u0 + s.c.dot(&z));
                }
            }
            let base = lwx + lwy + 0.5 * (x * x + y * y) + exact - reference;
            let weight = (base + p_full).exp();
            full.add(weight, &z);
            low.add((base + p_low).exp(), &z);
            let (x2, y2) = (x * x, y * y);
            third[0] += weight * x2 * x;
            third[1] += weight * x2 * y;
            third[2] += weight * x * y2;
            third[3] += weight * y2 * y;
            fourth[0] += weight * x2 * x2;
            fourth[1] += weight * x2 * x * y;
            fourth[2] += weight * x2 * y2;
            fourth[3] += weight * x * y2 * y;
            fourth[4] += weight * y2 * y2;
            for (sum, r) in sharp_outliers.iter_mut().zip(&node_outliers) {
                *sum += weight * r;
            }
        }
    }
    Ok(RuleResult {
        full,
        low,
        third,
        fourth,
        sharp_outliers,
    })
}

/// A mean (metres) and covariance (m²) of τ.
type MeanCovariance = (Vector2<f64>, Matrix2<f64>);

/// The fast path's answer.
pub(super) struct ExpansionResult {
    pub(super) summary: Summary,
    pub(super) outliers: Vec<f64>,
    pub(super) order: usize,
    /// Number of vehicles evaluated exactly at every node.
    pub(super) sharp: usize,
    pub(super) mean_error_m: f64,
    pub(super) covariance_error: f64,
    /// Nodes evaluated (each costs 45 multiply-adds plus the sharp vehicles).
    pub(super) nodes: usize,
}

/// The posterior moments by the expansion fast path (module docs), or `None` where it does
/// not apply.
pub(super) fn estimate_by_expansion(
    posterior: &Posterior,
    frame: &Frame,
    tolerances: &Tolerances,
    cancel: &CancelToken,
) -> Result<Option<ExpansionResult>, Cancelled> {
    let x_max = hermite_rule(CLASSIFYING_ORDER)
        .0
        .last()
        .copied()
        .unwrap_or(0.0)
        .abs();
    let collapsed = collapse(posterior, frame, x_max);
    // Mostly sharp: each node costs about an exact evaluation, and the exact ladder would redo
    // these orders if the fast path were refused.
    if collapsed.sharp.len() as f64 > MAX_SHARP_SHARE * posterior.len() as f64 {
        return Ok(None);
    }
    let sharp_indices: Vec<usize> = collapsed.sharp.iter().map(|s| s.index).collect();

    let mut previous: Option<(MeanCovariance, bool)> = None;
    let mut nodes = 0;
    for order in EXPANSION_ORDERS {
        let blind = hermite_blind_among(posterior, frame, order, &sharp_indices);
        let rule = integrate(posterior, &collapsed, order, cancel)?;
        nodes += order * order;
        let Some(current) = frame.summarize(&rule.full) else {
            return Ok(None);
        };
        let accepted = match &previous {
            Some(((mean, covariance), previous_blind)) => {
                let positive = current.1.determinant() > 0.0 && current.1[(0, 0)] > 0.0;
                positive
                    && !blind
                    && !previous_blind
                    && (current.0 - mean).norm() <= tolerances.mean_m
                    && relative_difference(covariance, &current.1) <= tolerances.relative
            }
            None => false,
        };
        if accepted {
            let (mean, covariance) = previous.map(|p| p.0).unwrap_or(current);
            let quadrature_mean = (current.0 - mean).norm();
            let quadrature_covariance = relative_difference(&covariance, &current.1);
            let Some(low) = frame.summarize(&rule.low) else {
                return Ok(None);
            };
            let truncation_mean = (current.0 - low.0).norm();
            let truncation_covariance = relative_difference(&current.1, &low.1);
            if truncation_mean > tolerances.mean_m || truncation_covariance > tolerances.relative {
                return Ok(None);
            }
            let outliers = outlier_expectations(posterior.len(), &collapsed, &rule);
            return Ok(Some(ExpansionResult {
                summary: Summary {
                    mean: current.0,
                    covariance: current.1,
                },
                outliers,
                order,
                sharp: collapsed.sharp.len(),
                mean_error_m: quadrature_mean.max(truncation_mean),
                covariance_error: quadrature_covariance.max(truncation_covariance),
                nodes,
            }));
        }
        previous = Some((current, blind));
    }
    Ok(None)
}

/// Each vehicle's posterior outlier responsibility `E[ε_i c_i / M_i(τ)]`: exact node sums for
/// sharp vehicles; for smooth ones `r(u₀ + s) = r(u₀) exp(−(g(u₀ + s) − g(u₀)))` expanded to
/// degree 4 in `s = c_i·z` and averaged with the posterior moments of `z` to order 4 (the
/// neglected terms are `O(E|s|⁵)`, below 1e-4 where `|c_i| ≤ 0.1`); flat ones are constant.
fn outlier_expectations(n: usize, collapsed: &Collapsed, rule: &RuleResult) -> Vec<f64> {
    let mut outliers = vec![0.0; n];
    let mass = rule.full.mass;
    for (s, sum) in collapsed.sharp.iter().zip(&rule.sharp_outliers) {
        outliers[s.index] = (sum / mass).clamp(0.0, 1.0);
    }
    for &(i, r) in &collapsed.flat {
        outliers[i] = r;
    }
    let first = rule.full.first / mass;
    let second = rule.full.second / mass;
    let third = rule.third.map(|t| t / mass);
    let fourth = rule.fourth.map(|t| t / mass);
    for s in &collapsed.smooth {
        let (cx, cy) = (s.c.x, s.c.y);
        let e1 = s.c.dot(&first);
        let e2 = (s.c.transpose() * second * s.c)[(0, 0)];
        let e3 = cx * cx * cx * third[0]
            + 3.0 * cx * cx * cy * third[1]
            + 3.0 * cx * cy * cy * third[2]
            + cy * cy * cy * third[3];
        let e4 = cx.powi(4) * fourth[0]
            + 4.0 * cx.powi(3) * cy * fourth[1]
            + 6.0 * cx * cx * cy * cy * fourth[2]
            + 4.0 * cx * cy.powi(3) * fourth[3]
            + cy.powi(4) * fourth[4];
        let a1 = -s.g[0];
        let a2 = -s.g[1] / 2.0;
        let a3 = -s.g[2] / 6.0;
        let a4 = -s.g[3] / 24.0;
        let c2 = a2 + a1 * a1 / 2.0;
        let c3 = a3 + a1 * a2 + a1 * a1 * a1 / 6.0;
        let c4 = a4 + a1 * a3 + a2 * a2 / 2.0 + a1 * a1 * a2 / 2.0 + a1.powi(4) / 24.0;
        let factor = 1.0 + a1 * e1 + c2 * e2 + c3 * e3 + c4 * e4;
        outliers[s.index] = (s.log_responsibility.exp() * factor).clamp(0.0, 1.0);
    }
    outliers
}
