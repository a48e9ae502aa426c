//! Taylor coefficients of one vehicle's log-factor `g(u) = ln M(u)` in its standardized
//! offset `u`, to degree [`TAYLOR_DEGREE`]: the ingredient of the expansion fast path
//! (`expansion.rs`).
//!
//! With `M(u) = (1 − ε)(Φ(u) − Φ(l)) + εc`, `l = u − gap` (`gap = ∞` for a one-sided lane,
//! `ε c = 0` without outliers), the derivatives are `M⁽ᵏ⁾ = (1 − ε)(φ⁽ᵏ⁻¹⁾(u) − φ⁽ᵏ⁻¹⁾(l))` with
//! `φ⁽ᵐ⁾(x) = (−1)ᵐ Heₘ(x) φ(x)` (probabilists' Hermite polynomials). The ratios
//! `r_k = M⁽ᵏ⁾/M` are the raw moments of the "distribution" `s ↦ M(u + s)/M(u)`, so the
//! derivatives of `ln M` are its cumulants: `g₁ = r₁`, `g₂ = r₂ − r₁²`, … (the standard
//! moment-to-cumulant recursion, to order 8). The ratios `φ(u)/M` are formed
//! stably: for a one-sided lane without outliers `φ(u)/Φ(u)` is the inverse Mills ratio, which
//! stays finite for any `u`; elsewhere `M` is bounded away from underflow where the fast path
//! uses these coefficients (it refuses `u < −6` without outliers, see `expansion.rs`).

use super::gaussian::{inverse_mills, log_ndtr, log_ndtr_interval, log_phi, ndtr_interval};

/// Highest derivative computed.
pub(super) const TAYLOR_DEGREE: usize = 8;

/// Probabilists' Hermite polynomials `He₀ … He_{D−1}` at `x`, by `He_{k+1} = x He_k − k He_{k−1}`.
fn hermite(x: f64) -> [f64; TAYLOR_DEGREE] {
    let mut he = [1.0; TAYLOR_DEGREE];
    he[1] = x;
    for k in 1..TAYLOR_DEGREE - 1 {
        he[k + 1] = x * he[k] - k as f64 * he[k - 1];
    }
    he
}

/// `[g(u), g′(u), …, g⁽⁸⁾(u)]` for `g = ln((1 − ε)(Φ(u) − Φ(u − gap)) + εc)`; `inlier = 1 − ε`,
/// `outlier = εc` (0 without outliers), `gap = ∞` for a one-sided lane.
pub(super) fn log_factor_taylor(
    upper: f64,
    gap: f64,
    inlier: f64,
    outlier: f64,
) -> [f64; TAYLOR_DEGREE + 1] {
    let lower = upper - gap;
    let one_sided = gap.is_infinite();
    // (ln M, (1 − ε)φ(u)/M, (1 − ε)φ(l)/M).
    let (value, ratio_upper, ratio_lower) = if outlier == 0.0 {
        if one_sided {
            let log_cdf = log_ndtr(upper);
            (log_cdf, inverse_mills(upper, log_cdf), 0.0)
        } else {
            let log_mass = log_ndtr_interval(lower, upper);
            (
                log_mass + inlier.ln(),
                (log_phi(upper) - log_mass).exp(),
                (log_phi(lower) - log_mass).exp(),
            )
        }
    } else {
        let m = inlier * ndtr_interval(lower, upper) + outlier;
        let pl = if one_sided { 0.0 } else { log_phi(lower).exp() };
        (m.ln(), inlier * log_phi(upper).exp() / m, inlier * pl / m)
    };
    taylor_from_ratios(upper, lower, value, ratio_upper, ratio_lower)
}

/// [`log_factor_taylor`] from `g(u)` and the ratios `(1 − ε)φ(u)/M`, `(1 − ε)φ(l)/M`
/// (`l = u − gap`; `lower = −∞` and `ratio_lower = 0` for a one-sided lane, where
/// `ratio_upper = g′(u)`): every derivative of `M` is a Hermite polynomial times φ, so the
/// ratios `M⁽ᵏ⁾/M` and, by the moment-to-cumulant recursion, the derivatives of `g` follow.
pub(super) fn taylor_from_ratios(
    upper: f64,
    lower: f64,
    value: f64,
    ratio_upper: f64,
    ratio_lower: f64,
) -> [f64; TAYLOR_DEGREE + 1] {
    let hu = hermite(upper);
    // Raw moments r_k = M⁽ᵏ⁾/M = (−1)^{k−1} (He_{k−1}(u) φ(u) − He_{k−1}(l) φ(l)) (1 − ε)/M.
    let sign = |k: usize| if k % 2 == 1 { 1.0 } else { -1.0 };
    let mut r = [0.0; TAYLOR_DEGREE + 1];
    if lower == f64::NEG_INFINITY {
        for k in 1..=TAYLOR_DEGREE {
            r[k] = sign(k) * hu[k - 1] * ratio_upper;
        }
    } else {
        let hl = hermite(lower);
        for k in 1..=TAYLOR_DEGREE {
            r[k] = sign(k) * (hu[k - 1] * ratio_upper - hl[k - 1] * ratio_lower);
        }
    }
    // Cumulants: κ_n = r_n − Σ_{m=1}^{n−1} C(n−1, m−1) κ_m r_{n−m}, written out (the loop
    // form with a table of binomials cost 3× as many instructions: it ran once per smooth
    // vehicle of every expansion, about 500 instructions a call).
    let [_, r1, r2, r3, r4, r5, r6, r7, r8] = r;
    let k1 = r1;
    let k2 = r2 - k1 * r1;
    let k3 = r3 - (k1 * r2 + 2.0 * k2 * r1);
    let k4 = r4 - (k1 * r3 + 3.0 * (k2 * r2 + k3 * r1));
    let k5 = r5 - (k1 * r4 + 4.0 * (k2 * r3 + k4 * r1) + 6.0 * k3 * r2);
    let k6 = r6 - (k1 * r5 + 5.0 * (k2 * r4 + k5 * r1) + 10.0 * (k3 * r3 + k4 * r2));
    let k7 =
        r7 - (k1 * r6 + 6.0 * (k2 * r5 + k6 * r1) + 15.0 * (k3 * r4 + k5 * r2) + 20.0 * k4 * r3);
    let k8 = r8
        - (k1 * r7
            + 7.0 * (k2 * r6 + k7 * r1)
            + 21.0 * (k3 * r5 + k6 * r2)
            + 35.0 * (k4 * r4 + k5 * r3));
    [value, k1, k2, k3, k4, k5, k6, k7, k8]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `ln M(u)` evaluated directly, the reference.
    fn log_factor(upper: f64, gap: f64, inlier: f64, outlier: f64) -> f64 {
        let mass = if gap.is_infinite() {
            log_ndtr(upper)
        } else {
            log_ndtr_interval(upper - gap, upper)
        };
        if outlier == 0.0 {
            mass + if gap.is_infinite() { 0.0 } else { inlier.ln() }
        } else {
            (inlier * mass.exp() + outlier).ln()
        }
    }

    /// The degree-8 Taylor polynomial against the function itself: the remainder is
    /// `O(s⁹)`, so it must be tiny at `s = 0.02` and shrink about 2⁹ = 512× from `s = 0.16` to
    /// `s = 0.08` (checked loosely: ≥ 150×, which a wrong coefficient of order ≤ 8 breaks:
    /// that leaves an `O(s⁸)` remainder, 256×).
    #[test]
    fn taylor_polynomial_matches_the_log_factor() {
        let cases = [
            (f64::INFINITY, 1.0, 0.0),
            (f64::INFINITY, 0.99, 0.001),
            (f64::INFINITY, 0.95, 0.005),
            (5.6, 1.0, 0.0),
            (5.6, 0.99, 0.001),
            (1.3, 1.0, 0.0),
        ];
        for &(gap, inlier, outlier) in &cases {
            for u in [-5.5, -3.1, -1.0, 0.0, 0.7, 2.8, 4.0, 6.5] {
                let g = log_factor_taylor(u, gap, inlier, outlier);
                assert!(
                    (g[0] - log_factor(u, gap, inlier, outlier)).abs() < 1e-12,
                    "value at {u}"
                );
                let remainder = |s: f64| {
                    let mut poly = 0.0;
                    let mut term = 1.0;
                    for (k, gk) in g.iter().enumerate() {
                        if k > 0 {
                            term *= s / k as f64;
                        }
                        poly += gk * term;
                    }
                    (poly - log_factor(u + s, gap, inlier, outlier)).abs()
                };
                let (far, near) = (remainder(0.16), remainder(0.08));
                assert!(
                    remainder(0.02) < 1e-10,
                    "gap {gap} eps {outlier} u {u}: {}",
                    remainder(0.02)
                );
                assert!(
                    far < 1e-13 || far > 150.0 * near,
                    "gap {gap} eps {outlier} u {u}: remainder {far:e} at 0.16, {near:e} at 0.08"
                );
            }
        }
    }
}
