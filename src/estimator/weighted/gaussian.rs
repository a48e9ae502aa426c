//! Stable Gaussian CDF pieces: `ln Φ`, `ln(Φ(u) − Φ(l))` and their derivatives.

use std::f64::consts::FRAC_1_SQRT_2;

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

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

/// Inverse Mills ratio `φ(x)/Φ(x)` given `log_cdf = ln Φ(x)`, stable for all finite `x`
/// (≈ −x for x → −∞).
pub(super) fn inverse_mills(x: f64, log_cdf: f64) -> f64 {
    if x >= -5.0 {
        (-0.5 * x * x - LN_SQRT_2PI - log_cdf).exp()
    } else {
        1.0 / mills_ratio_tail(-x)
    }
}

pub(super) fn log_phi(x: f64) -> f64 {
    -0.5 * x * x - LN_SQRT_2PI
}

/// `ln Φ(l) − ln Φ(u)` for `l < u ≤ 0`. In the far tail (`u < −5`) the quadratic parts of
/// `ln Φ(x) = −x²/2 − ln√(2π) + ln R(−x)` are subtracted exactly, `(u − l)(u + l)/2`, so a narrow
/// interval far out (`u = −10⁶`, `u − l = 10⁻⁷`) keeps its relative accuracy instead of
/// cancelling to 0 (which made `ln(Φ(u) − Φ(l)) = −∞`).
fn log_cdf_ratio(lower: f64, upper: f64) -> f64 {
    if upper < -5.0 {
        0.5 * (upper - lower) * (upper + lower)
            + (mills_ratio_tail(-lower) / mills_ratio_tail(-upper)).ln()
    } else {
        log_ndtr(lower) - log_ndtr(upper)
    }
}

/// `Φ(u) − Φ(l)` in linear space for `l < u` (`l = −∞` gives `Φ(u)`), from whichever tail
/// avoids cancellation; may underflow to 0 far outside `[l, u]`.
pub(super) fn ndtr_interval(lower: f64, upper: f64) -> f64 {
    let cdf = |x: f64| 0.5 * libm::erfc(-x * FRAC_1_SQRT_2);
    if lower == f64::NEG_INFINITY {
        cdf(upper)
    } else if upper <= 0.0 {
        cdf(upper) - cdf(lower)
    } else if lower >= 0.0 {
        cdf(-lower) - cdf(-upper)
    } else {
        0.5 * (libm::erf(upper * FRAC_1_SQRT_2) - libm::erf(lower * FRAC_1_SQRT_2))
    }
}

/// `ln(Φ(u) − Φ(l))` for `l < u`, without cancellation in either tail.
pub fn log_ndtr_interval(lower: f64, upper: f64) -> f64 {
    if upper <= 0.0 {
        log_ndtr(upper) + (-log_cdf_ratio(lower, upper).exp_m1()).ln()
    } else if lower >= 0.0 {
        log_ndtr_interval(-upper, -lower)
    } else {
        (0.5 * (libm::erf(upper * FRAC_1_SQRT_2) - libm::erf(lower * FRAC_1_SQRT_2))).ln()
    }
}

/// `(g, g', g'')` of `g(s) = ln(Φ(u + s) − Φ(l + s))` at `s = 0`; `lower = −∞` gives
/// `ln Φ(u)`.
pub(super) fn log_interval_derivatives(lower: f64, upper: f64) -> (f64, f64, f64) {
    if lower == f64::NEG_INFINITY {
        let log_cdf = log_ndtr(upper);
        let lambda = inverse_mills(upper, log_cdf);
        return (log_cdf, lambda, -lambda * (upper + lambda));
    }
    if upper <= 0.0 {
        let log_upper = log_ndtr(upper);
        let lambda = inverse_mills(upper, log_upper);
        let one_minus_cdf_ratio = -log_cdf_ratio(lower, upper).exp_m1();
        let pdf_ratio = (0.5 * (upper - lower) * (upper + lower)).exp();
        let value = log_upper + one_minus_cdf_ratio.ln();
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
pub(super) fn log_add_exp(a: f64, b: f64) -> f64 {
    let high = a.max(b);
    if high == f64::NEG_INFINITY {
        return high;
    }
    high + ((a - high).exp() + (b - high).exp()).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// References for ln Φ computed with mpmath at 40 digits (`mpmath.log(mpmath.ncdf(x))`).
    #[test]
    fn log_ndtr_matches_references_across_tails() {
        let references = [
            (0.0, -std::f64::consts::LN_2),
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

    /// A narrow interval far in the tail against the closed form
    /// `∫_{u−g}^{u} φ = φ(u)(1 − e^{ug})/(−u)·(1 + O(g²))` (dropping the `t²/2` term of the
    /// exponent changes the log by < 1e-10 relative here).
    #[test]
    fn narrow_far_tail_interval_does_not_cancel() {
        for (u, g) in [(-1e9, 5e-7), (-1e6, 1e-7), (-40.0, 1e-6), (-7.0, 1e-4)] {
            // The width as represented next to `u` (exact by Sterbenz).
            let lower: f64 = u - g;
            let g = u - lower;
            let got = log_ndtr_interval(lower, u);
            let expected = log_phi(u) + (-(u * g).exp_m1()).ln() - (-u).ln();
            assert!(
                ((got - expected) / expected).abs() < 1e-10,
                "u {u} g {g}: {got} vs {expected}"
            );
            let (value, d1, _) = log_interval_derivatives(lower, u);
            assert!((value - expected).abs() <= 1e-10 * expected.abs());
            assert!(d1.is_finite() && d1 > 0.0, "{d1}");
        }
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
}
