//! Exact counterparts of the paper's closed forms that need no sampling: order statistics of
//! Gaussian maxima by quadrature (orthogonal roads, eq. 12), exact spacing moments on the
//! circle (eqs. 29–33), and the road-angle functionals of the section-5 theorem.
//!
//! Quadrature: composite Gauss–Legendre, [`GL_ORDER`] nodes on each of [`GL_PANELS`] equal
//! panels of `[−12σ, 12σ]`. The integrands are smooth and fall off like a Gaussian, so the
//! truncation error is below 1e−30 σ² and the rule error is at the level of rounding; the
//! tests check it against closed forms and against a doubled rule.

use std::f64::consts::PI;
use std::sync::OnceLock;

/// Gauss–Legendre nodes per panel.
pub const GL_ORDER: usize = 16;
/// Panels over the integration interval.
pub const GL_PANELS: usize = 96;
/// Half-length of the integration interval in units of σ.
const RANGE_IN_SIGMAS: f64 = 12.0;

/// Gauss–Legendre nodes and weights on [−1, 1] for `order` points (Newton on Pₙ).
pub fn gauss_legendre(order: usize) -> Vec<(f64, f64)> {
    let n = order;
    let mut rule = Vec::with_capacity(n);
    for i in 0..n {
        let mut x = (PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
        let mut derivative = 1.0;
        for _ in 0..100 {
            let (mut p0, mut p1) = (1.0, x);
            for k in 2..=n {
                let k = k as f64;
                let p2 = ((2.0 * k - 1.0) * x * p1 - (k - 1.0) * p0) / k;
                p0 = p1;
                p1 = p2;
            }
            let pn = if n == 0 { 1.0 } else { p1 };
            let pn_minus_1 = if n == 1 { 1.0 } else { p0 };
            derivative = n as f64 * (x * pn - pn_minus_1) / (x * x - 1.0);
            let step = pn / derivative;
            x -= step;
            if step.abs() < 1e-16 {
                break;
            }
        }
        rule.push((x, 2.0 / ((1.0 - x * x) * derivative * derivative)));
    }
    rule
}

fn default_rule() -> &'static [(f64, f64)] {
    static RULE: OnceLock<Vec<(f64, f64)>> = OnceLock::new();
    RULE.get_or_init(|| gauss_legendre(GL_ORDER))
}

/// `∫_a^b f` by composite Gauss–Legendre with `panels` panels and the given rule.
pub fn integrate(
    f: impl Fn(f64) -> f64,
    a: f64,
    b: f64,
    panels: usize,
    rule: &[(f64, f64)],
) -> f64 {
    let h = (b - a) / panels as f64;
    let mut total = 0.0;
    for p in 0..panels {
        let mid = a + (p as f64 + 0.5) * h;
        total += rule
            .iter()
            .map(|(x, weight)| weight * f(mid + 0.5 * h * x))
            .sum::<f64>()
            * 0.5
            * h;
    }
    total
}

/// Complementary error function to ~1e−16 (statrs 0.18's `erfc` is off by up to ~1e−11,
/// which the closed-form order-statistic tests detect). For `x < 2.5`:
/// `erf x = (2/√π) e^{−x²} Σ_{k≥0} 2^k x^{2k+1}/(2k+1)!!` (positive terms, no cancellation);
/// for `x ≥ 2.5` the continued fraction
/// `erfc x = (e^{−x²}/√π) / (x + (1/2)/(x + 1/(x + (3/2)/(x + …))))`, evaluated backwards.
pub fn erfc(x: f64) -> f64 {
    if x.is_nan() {
        return f64::NAN;
    }
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x > 27.0 {
        return 0.0;
    }
    if x < 2.5 {
        let (mut term, mut sum, mut k) = (x, x, 0.0);
        while term > sum * 1e-17 {
            k += 1.0;
            term *= 2.0 * x * x / (2.0 * k + 1.0);
            sum += term;
        }
        return 1.0 - 2.0 / PI.sqrt() * (-x * x).exp() * sum;
    }
    let mut tail = x;
    for k in (1..=120).rev() {
        tail = x + (k as f64 / 2.0) / tail;
    }
    (-x * x).exp() / PI.sqrt() / tail
}

/// Standard normal CDF Φ(z).
pub fn normal_cdf(z: f64) -> f64 {
    0.5 * erfc(-z / std::f64::consts::SQRT_2)
}

/// Standard normal density φ(z).
pub fn normal_pdf(z: f64) -> f64 {
    (-0.5 * z * z).exp() / (2.0 * PI).sqrt()
}

/// `(E[M], E[M²])` for `M` the maximum of `n ≥ 1` iid N(0, σ²) variables, metres and m²:
/// `E[M^k] = ∫ x^k n φ(x/σ)/σ Φ(x/σ)^{n−1} dx`, by quadrature (no sampling).
pub fn gaussian_max_moments(n: usize, sigma: f64) -> (f64, f64) {
    gaussian_max_moments_with(n, sigma, GL_PANELS, default_rule())
}

/// [`gaussian_max_moments`] with an explicit rule (used to check convergence).
pub fn gaussian_max_moments_with(
    n: usize,
    sigma: f64,
    panels: usize,
    rule: &[(f64, f64)],
) -> (f64, f64) {
    let n_f = n as f64;
    // Density of the standardised maximum z = M/σ.
    let density = |z: f64| {
        let cdf = normal_cdf(z);
        if cdf <= 0.0 {
            return 0.0;
        }
        n_f * normal_pdf(z) * ((n_f - 1.0) * cdf.ln()).exp()
    };
    let (a, b) = (-RANGE_IN_SIGMAS, RANGE_IN_SIGMAS);
    let m1 = integrate(|z| z * density(z), a, b, panels, rule);
    let m2 = integrate(|z| z * z * density(z), a, b, panels, rule);
    (sigma * m1, sigma * sigma * m2)
}

/// Splits `n` vehicles over the four orthogonal directions (east, north, west, south) as
/// equally as possible; the first `n mod 4` directions get one more.
pub fn orthogonal_counts(n: usize) -> [usize; 4] {
    let mut counts = [n / 4; 4];
    for c in counts.iter_mut().take(n % 4) {
        *c += 1;
    }
    counts
}

/// Exact `E[e²]` of eq. 12 (m²) for per-direction counts (east, north, west, south), each ≥ 1:
/// `(Σ_j E[X_j²] − 2E[X₁]E[X₃] − 2E[X₂]E[X₄])/4` with the X_j independent, by quadrature.
///
/// This is the exact mean square error of the centroid rule whenever the rectangle is non-empty;
/// [`orthogonal_infeasible_bound`] bounds the probability that it is not.
pub fn orthogonal_expected_square_error(sigma: f64, counts: [usize; 4]) -> f64 {
    let moments = counts.map(|n| gaussian_max_moments(n, sigma));
    let second: f64 = moments.iter().map(|m| m.1).sum();
    (second - 2.0 * moments[0].0 * moments[2].0 - 2.0 * moments[1].0 * moments[3].0) / 4.0
}

/// Upper bound on P(Ω empty) for orthogonal roads: emptiness needs `X₁ + X₃ ≥ 2w` or
/// `X₂ + X₄ ≥ 2w`, hence some single projection ≥ w, so `P ≤ N · Q(w/σ)` (union bound).
pub fn orthogonal_infeasible_bound(sigma: f64, half_width: f64, n: usize) -> f64 {
    (n as f64 * 0.5 * erfc(half_width / sigma / std::f64::consts::SQRT_2)).min(1.0)
}

/// Exact `E[θ̃²]` (rad²) of one spacing of `n ≥ 2` iid uniform points on a circle of length 2π:
/// the spacing is `2π·B` with `B ~ Beta(1, n − 1)`, `E[B²] = 2/(n(n+1))`, so
/// `E[θ̃²] = 8π²/(n(n+1))`.
pub fn circle_spacing_second_moment(n: usize) -> f64 {
    let n = n as f64;
    8.0 * PI * PI / (n * (n + 1.0))
}

/// Exact `E[θ̃²]` (rad²) under the paper's eq. 29 density `(N/π)(1 − θ̃/π)^{N−1}` on `[0, π]`:
/// `θ̃/π ~ Beta(1, N)`, so `E[θ̃²] = 2π²/((N+1)(N+2))`.
pub fn eq29_spacing_second_moment_exact(n: usize) -> f64 {
    let n = n as f64;
    2.0 * PI * PI / ((n + 1.0) * (n + 2.0))
}

/// Modified Bessel function `I_m(x)` of the first kind, by its power series (x ≥ 0; accurate to
/// rounding for the `x ≤ 100` used here).
pub fn bessel_i(m: u32, x: f64) -> f64 {
    let half = 0.5 * x;
    // First term (x/2)^m / m!.
    let mut term = 1.0;
    for k in 1..=m {
        term *= half / k as f64;
    }
    let mut sum = term;
    let mut k = 0.0;
    loop {
        k += 1.0;
        term *= half * half / (k * (k + m as f64));
        sum += term;
        if term < sum * 1e-17 || k > 1000.0 {
            break;
        }
    }
    sum
}

/// Road-angle density functionals needed by the theorem of section 5, for the von Mises
/// density `p(θ) = exp(κ cos(θ − μ)) / (2π I₀(κ))` (κ = 0 is uniform).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DensityFunctionals {
    /// `∫₀^{2π} 1/p dθ = 4π² I₀(κ)²` (rad²): governs the exact leading noise term.
    pub integral_inv_p: f64,
    /// `∫₀^{2π} 1/p² dθ = 8π³ I₀(κ)² I₀(2κ)` (rad³): the paper's eq. 35 functional.
    pub integral_inv_p2: f64,
    /// Moduli of the Fourier coefficients `|C_m| = I_m(κ)/(2π I₀(κ))`, m = 1..=64 (eq. 36).
    pub fourier_moduli: [f64; 64],
}

/// [`DensityFunctionals`] of the von Mises density with concentration `kappa ≥ 0`.
pub fn von_mises_functionals(kappa: f64) -> DensityFunctionals {
    let i0 = bessel_i(0, kappa);
    let mut fourier_moduli = [0.0; 64];
    for (m, c) in fourier_moduli.iter_mut().enumerate() {
        *c = bessel_i(m as u32 + 1, kappa) / (2.0 * PI * i0);
    }
    DensityFunctionals {
        integral_inv_p: 4.0 * PI * PI * i0 * i0,
        integral_inv_p2: 8.0 * PI.powi(3) * i0 * i0 * bessel_i(0, 2.0 * kappa),
        fourier_moduli,
    }
}

/// Correct second-order Fourier form of `∫₀^{2π} p⁻² dθ` for
/// `p = 1/(2π) + Σ_{m≠0} C_m e^{imθ}` (compare the printed eq. 37):
/// with `p = (1 + 2πδ)/(2π)`, `1/p² = 4π²(1 − 4πδ + 12π²δ² + O(δ³))`, and
/// `∫δ = 0`, `∫δ² = 4π Σ_{m≥1} |C_m|²`, so `∫ 1/p² = 8π³ + 192π⁵ Σ_{m≥1} |C_m|² + O(C³)`.
/// The paper's eq. 36 has `−8π³δ + 16π⁴δ²` (should be `−16π³δ + 48π⁴δ²`) and eq. 37 has
/// `32π⁵` (should be `192π⁵`, six times more). The conclusion (uniform is a local minimiser)
/// survives: the coefficient is positive.
pub fn fourier_integral_second_order(coefficient_moduli: &[f64]) -> f64 {
    8.0 * PI.powi(3) + 192.0 * PI.powi(5) * coefficient_moduli.iter().map(|c| c * c).sum::<f64>()
}

/// Probability that N iid uniform normals lie in a closed half-circle, i.e. that Ω₀ is
/// unbounded (Wendel 1962): `N / 2^{N−1}`.
pub fn uniform_unbounded_probability(n: usize) -> f64 {
    (n as f64 / 2f64.powi(n as i32 - 1)).min(1.0)
}

/// Corrected leading-order mean square error (m²) of the linearised eq. 24 for N iid road
/// normals with a density `p` bounded away from 0, derived here (see the README section):
///
/// Ω₀ is a polygon circumscribing the circle of radius w, so `S₀ → πw²` and the Jacobian of
/// vehicle i is `J_i ≈ (t_{i−1} + t_i) n_i / π` with `t = tan(θ̃/2)`, θ̃ the spacings to the
/// neighbouring normals. With next-neighbour spacings ≈ Exp(rate Np(θ)),
/// `E[(t_{i−1} + t_i)²] ≈ 3/(2N²p²)`, hence
/// `E Σ σ²|J_i|² ≈ (3σ²/(2π²N)) ∫₀^{2π} dθ/p(θ)` (= `6σ²/N` for the uniform density).
/// The bias `e₀²` is `O(w²/N⁵)` (the first-order kite moments of eq. 28 cancel exactly, only
/// the `O(θ̃³)` corner areas remain) and is omitted.
pub fn corrected_noise_term(sigma: f64, n: usize, integral_inv_p: f64) -> f64 {
    3.0 * sigma * sigma / (2.0 * PI * PI * n as f64) * integral_inv_p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn erfc_matches_reference_values() {
        // Reference values from an independent implementation (CPython's math.erfc via Φ).
        let cases = [
            (-3.0, 0.001_349_898_031_630_095_7),
            (-1.0, 0.158_655_253_931_457_07),
            (0.3, 0.617_911_422_188_952_6),
            (1.0, 0.841_344_746_068_542_9),
            (2.0, 0.977_249_868_051_820_8),
        ];
        for (z, phi) in cases {
            assert!(
                (normal_cdf(z) - phi).abs() < 2e-16,
                "{z}: {}",
                normal_cdf(z)
            );
        }
        // Continued-fraction branch: Φ(−5) = 2.866515718791946e−7, Φ(−8) = 6.220960574271819e−16.
        assert!((normal_cdf(-5.0) / 2.866_515_718_791_946e-7 - 1.0).abs() < 1e-13);
        assert!((normal_cdf(-8.0) / 6.220_960_574_271_819e-16 - 1.0).abs() < 1e-13);
    }

    #[test]
    fn small_n_maxima_match_closed_forms() {
        let s = 0.7;
        // Max of 1: E = 0, E² = σ². Max of 2: E = σ/√π, E² = σ². Max of 3: E = 3σ/(2√π),
        // E² = σ²(1 + √3/(2π)).
        let (m1, m2) = gaussian_max_moments(1, s);
        assert!(m1.abs() < 1e-14 && (m2 - s * s).abs() < 1e-14);
        let (m1, m2) = gaussian_max_moments(2, s);
        assert!(
            (m1 - s / PI.sqrt()).abs() < 1e-14,
            "{m1} {}",
            m1 - s / PI.sqrt()
        );
        assert!((m2 - s * s).abs() < 1e-14);
        let (m1, m2) = gaussian_max_moments(3, s);
        assert!((m1 - 1.5 * s / PI.sqrt()).abs() < 1e-14);
        assert!((m2 - s * s * (1.0 + 3f64.sqrt() / (2.0 * PI))).abs() < 1e-14);
    }

    #[test]
    fn quadrature_is_converged_for_large_n() {
        let coarse = gaussian_max_moments(10_000, 1.0);
        let fine = gaussian_max_moments_with(10_000, 1.0, 4 * GL_PANELS, &gauss_legendre(24));
        assert!(
            (coarse.0 - fine.0).abs() < 1e-13 && (coarse.1 - fine.1).abs() < 1e-12,
            "{coarse:?} {fine:?}"
        );
    }

    #[test]
    fn gauss_legendre_integrates_polynomials_exactly() {
        let rule = gauss_legendre(GL_ORDER);
        let integral = integrate(|x| x.powi(30), -1.0, 1.0, 1, &rule);
        assert!((integral - 2.0 / 31.0).abs() < 1e-15);
    }

    #[test]
    fn von_mises_functionals_match_direct_quadrature() {
        let kappa = 1.7;
        let f = von_mises_functionals(kappa);
        let i0 = integrate(
            |t| (kappa * t.cos()).exp(),
            0.0,
            2.0 * PI,
            64,
            &gauss_legendre(16),
        ) / (2.0 * PI);
        let p = |t: f64| (kappa * t.cos()).exp() / (2.0 * PI * i0);
        let rule = gauss_legendre(16);
        let inv_p = integrate(|t| 1.0 / p(t), 0.0, 2.0 * PI, 64, &rule);
        let inv_p2 = integrate(|t| 1.0 / p(t).powi(2), 0.0, 2.0 * PI, 64, &rule);
        assert!((f.integral_inv_p / inv_p - 1.0).abs() < 1e-12);
        assert!((f.integral_inv_p2 / inv_p2 - 1.0).abs() < 1e-12);
        let c1 = integrate(|t| p(t) * t.cos(), 0.0, 2.0 * PI, 64, &rule) / (2.0 * PI);
        assert!((f.fourier_moduli[0] - c1).abs() < 1e-13);
    }

    #[test]
    fn fourier_second_order_matches_von_mises_at_small_kappa() {
        for kappa in [0.02, 0.05, 0.1] {
            let f = von_mises_functionals(kappa);
            let excess = f.integral_inv_p2 - 8.0 * PI.powi(3);
            let ours = fourier_integral_second_order(&f.fourier_moduli) - 8.0 * PI.powi(3);
            let printed =
                crate::theory::paper::eq37_fourier_integral(&f.fourier_moduli) - 8.0 * PI.powi(3);
            // Agreement to O(κ⁴)/O(κ²) = O(κ²) relative.
            assert!(
                (ours / excess - 1.0).abs() < 2.0 * kappa * kappa,
                "{kappa}: {ours} {excess}"
            );
            assert!((printed / excess - 1.0 / 6.0).abs() < 0.01);
        }
    }

    #[test]
    fn spacing_moments_match_beta_laws_by_quadrature() {
        let n = 9;
        let rule = gauss_legendre(16);
        let true_density =
            |t: f64| (n - 1) as f64 / (2.0 * PI) * (1.0 - t / (2.0 * PI)).powi(n as i32 - 2);
        let m_true = integrate(|t| t * t * true_density(t), 0.0, 2.0 * PI, 32, &rule);
        assert!((m_true / circle_spacing_second_moment(n) - 1.0).abs() < 1e-12);
        let m29 = integrate(
            |t| t * t * crate::theory::paper::eq29_spacing_density(t, n),
            0.0,
            PI,
            32,
            &rule,
        );
        assert!((m29 / eq29_spacing_second_moment_exact(n) - 1.0).abs() < 1e-12);
    }
}
