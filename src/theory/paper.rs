//! The paper's closed forms, transcribed as printed (Shen, Sun and Zhao, sections 3–5 and the
//! appendix), each under its equation number.
//!
//! These are *reproductions*, not endorsements: the module [`super::exact`] and the sampler in
//! [`super::simulate`] compute the same quantities exactly, and the README section of issue 3
//! lists every disagreement with its size. Where the printed algebra is internally
//! inconsistent, the function follows the printed final formula and its doc comment says so.
//!
//! Units: lengths in metres, angles in radians, mean square errors in m². `σ` is the standard
//! deviation of each vehicle's composite non-common error projected on its lane normal, `w` the
//! lane half-width, `N` the number of vehicles.

use std::f64::consts::PI;

/// Euler–Mascheroni constant γ (used in eq. 16).
pub const EULER_GAMMA: f64 = 0.577_215_664_901_532_9;

/// Eq. 12: the squared CMM error for orthogonal roads,
/// `e² = (X₁² + X₂² + X₃² + X₄² − 2X₁X₃ − 2X₂X₄)/4`, where `X_j` (metres) is the largest
/// projection of the composite non-common error on normal `j` (normals east, north, west,
/// south in that order, so `1, 3` and `2, 4` are opposite).
///
/// Exact whenever the four maxima define a non-empty rectangle (`X₁ + X₃ < 2w` and
/// `X₂ + X₄ < 2w`): then Ω' is the rectangle `(X₃ − w, w − X₁) × (X₄ − w, w − X₂)`, whose centre
/// is `((X₃ − X₁)/2, (X₄ − X₂)/2)`; `w` cancels.
pub fn eq12_orthogonal_square_error(maxima: [f64; 4]) -> f64 {
    let [x1, x2, x3, x4] = maxima;
    (x1 * x1 + x2 * x2 + x3 * x3 + x4 * x4 - 2.0 * x1 * x3 - 2.0 * x2 * x4) / 4.0
}

/// Eq. 15: leading-order Gumbel location `μ ~ σ √(2 log N)` (metres) of the maximum of `N`
/// iid N(0, σ²) variables. `None` for `N < 2` (log N ≤ 0).
pub fn eq15_gumbel_location(sigma: f64, n: usize) -> Option<f64> {
    let log_n = (n as f64).ln();
    (log_n > 0.0).then(|| sigma * (2.0 * log_n).sqrt())
}

/// Eq. 15: leading-order Gumbel scale `β ~ σ / √(2 log N)` (metres). `None` for `N < 2`.
pub fn eq15_gumbel_scale(sigma: f64, n: usize) -> Option<f64> {
    let log_n = (n as f64).ln();
    (log_n > 0.0).then(|| sigma / (2.0 * log_n).sqrt())
}

/// Eq. 16: `E[e²] = (π²/24) Σ_j β_j² + ¼[μ₁ − μ₃ + γ(β₁ − β₃)]² + ¼[μ₂ − μ₄ + γ(β₂ − β₄)]²`
/// with μ_j, β_j from eq. 15 for the per-direction counts `counts` (east, north, west, south).
/// This is exact *for Gumbel-distributed* X_j (mean μ + γβ, variance π²β²/6); the
/// approximation is in eq. 15 and in the Gumbel limit itself. `None` if any count is < 2.
pub fn eq16_orthogonal_gumbel(sigma: f64, counts: [usize; 4]) -> Option<f64> {
    let mut mu = [0.0; 4];
    let mut beta = [0.0; 4];
    for j in 0..4 {
        mu[j] = eq15_gumbel_location(sigma, counts[j])?;
        beta[j] = eq15_gumbel_scale(sigma, counts[j])?;
    }
    let spread = PI * PI / 24.0 * beta.iter().map(|b| b * b).sum::<f64>();
    let dx = mu[0] - mu[2] + EULER_GAMMA * (beta[0] - beta[2]);
    let dy = mu[1] - mu[3] + EULER_GAMMA * (beta[1] - beta[3]);
    Some(spread + 0.25 * dx * dx + 0.25 * dy * dy)
}

/// Eq. 17: leading order `E[e²] ~ (π²σ²/48) Σ_j 1/log N_j` (m²). For equal `N_j = N/4` this is
/// `π²σ²/(12 log(N/4))`, which equals the first term of eq. 16 (the bias terms vanish).
/// `None` if any count is < 2.
pub fn eq17_orthogonal_leading(sigma: f64, counts: [usize; 4]) -> Option<f64> {
    let mut sum = 0.0;
    for &n in &counts {
        let log_n = (n as f64).ln();
        if log_n <= 0.0 {
            return None;
        }
        sum += 1.0 / log_n;
    }
    Some(PI * PI * sigma * sigma / 48.0 * sum)
}

/// Eq. 25: `E_θ[e₀²] = 2w²/(9N)` (m²) for N iid uniform road directions; the noise-free
/// geometric bias term of eq. 24.
pub fn eq25_uniform_bias(half_width: f64, n: usize) -> f64 {
    2.0 * half_width * half_width / (9.0 * n as f64)
}

/// Eq. 26 as printed: `E_θ[tr(LᵀCᵀCL)/S₀²] = 3 Σ σ_i² / (2N²)` (m²); with equal σ this is
/// `3σ²/(2N)`, O(1/N). It is consistent with the appendix's eq. 37 middle line
/// `Σ 2σ²(E[tan²(θ̃/2)] + E²[tan(θ̃/2)])/π²` under the paper's spacing law eq. 29
/// (`E[tan²] ≈ π²/(2N²)`, `E[tan] ≈ π/(2N)`); with the true spacing law (mean 2π/N) both
/// moments are four times larger and the term is `6σ²/N` (see
/// [`super::exact::corrected_noise_term`]).
pub fn eq26_uniform_noise(sigma: f64, n: usize) -> f64 {
    let n = n as f64;
    3.0 * n * sigma * sigma / (2.0 * n * n)
}

/// Eqs. 25 + 26: the paper's total `E[e²] = 2w²/(9N) + 3σ²/(2N)` for uniform roads (m²).
pub fn eq25_26_uniform_total(half_width: f64, sigma: f64, n: usize) -> f64 {
    eq25_uniform_bias(half_width, n) + eq26_uniform_noise(sigma, n)
}

/// Eq. 29 as printed: the claimed density of one spacing `θ̃` between adjacent road angles,
/// `p(θ̃) = (N/π)(1 − θ̃/π)^{N−1}` on `[0, π]` (per radian). This is the law of the minimum of
/// N uniforms on `[0, π]`, not of a spacing of N uniform points on a circle of length 2π
/// (that is `2π · Beta(1, N − 1)`, see [`super::exact::circle_spacing_second_moment`]).
pub fn eq29_spacing_density(theta_tilde: f64, n: usize) -> f64 {
    if !(0.0..=PI).contains(&theta_tilde) {
        return 0.0;
    }
    n as f64 / PI * (1.0 - theta_tilde / PI).powi(n as i32 - 1)
}

/// Eq. 32: the claimed leading order `E[(θ̃/2)²] ~ π²/(2N²)`.
pub fn eq32_half_spacing_second_moment(n: usize) -> f64 {
    let n = n as f64;
    PI * PI / (2.0 * n * n)
}

/// Eq. 33: `E[θ̃²] = 1/(2N²p²)` for the exponential density `2Np exp(−2Np θ̃)` of eq. 32 (the
/// nearest-neighbour distance, rate 2Np). The spacing to the *next* angle, which eq. 27 uses,
/// has rate Np and `E[θ̃²] = 2/(N²p²)`, four times larger.
pub fn eq33_spacing_second_moment(n: usize, density: f64) -> f64 {
    let np = n as f64 * density;
    1.0 / (2.0 * np * np)
}

/// Eqs. 34–35 as printed: `E[e₀²] ~ (w²/(36Nπ²)) ∫₀^{2π} p(θ)⁻² dθ` (m²), given the integral
/// `integral_inv_p2 = ∫ 1/p² dθ` (rad³). For the uniform density the integral is 8π³ and this
/// gives `2πw²/(9N)`, π times eq. 25: eq. 34's second equality drops a factor 1/π (its first
/// equality, with eq. 33, gives `(w²/(36Nπ³)) ∫ 1/p²`, which does reproduce eq. 25).
pub fn eq34_35_theorem(half_width: f64, n: usize, integral_inv_p2: f64) -> f64 {
    half_width * half_width / (36.0 * n as f64 * PI * PI) * integral_inv_p2
}

/// Eq. 36–37: the paper's second-order Fourier form of `∫ 1/p² dθ`,
/// `8π³ + 32π⁵ Σ_{m≥1} |C_m|²`, where `p(θ) = 1/(2π) + Σ_{m≠0} C_m e^{imθ}`.
pub fn eq37_fourier_integral(coefficients: &[f64]) -> f64 {
    8.0 * PI.powi(3) + 32.0 * PI.powi(5) * coefficients.iter().map(|c| c * c).sum::<f64>()
}

/// Eq. 38: `E[e₀²] ~ (w²/(36Nπ²)) (8π³ + 32π⁵ Σ_{m≥1} |C_m|²)` (m²), with `|C_m|` the moduli of
/// the Fourier coefficients of the road-angle density. Inherits eq. 34's factor π.
pub fn eq38_theorem_fourier(half_width: f64, n: usize, coefficient_moduli: &[f64]) -> f64 {
    eq34_35_theorem(half_width, n, eq37_fourier_integral(coefficient_moduli))
}

/// Eq. 23: the paper's validity condition of the linearisation, `‖X̃‖∞ ≪ 2πw/N`. Returns the
/// ratio `σ / (2πw/N)`: the linearisation needs it ≪ 1.
pub fn eq23_linearisation_ratio(sigma: f64, half_width: f64, n: usize) -> f64 {
    sigma / (2.0 * PI * half_width / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq17_equals_first_term_of_eq16_for_equal_counts() {
        let (sigma, counts) = (0.3, [7, 7, 7, 7]);
        let e16 = eq16_orthogonal_gumbel(sigma, counts).unwrap();
        let e17 = eq17_orthogonal_leading(sigma, counts).unwrap();
        // Independent closed form: π²σ²/(12 log 7).
        let closed = PI * PI * 0.09 / (12.0 * 7f64.ln());
        assert!((e16 - closed).abs() < 1e-15 && (e17 - closed).abs() < 1e-15);
    }

    #[test]
    fn eq12_is_the_squared_rectangle_centre() {
        let x = [0.3, -0.1, 0.7, 0.2];
        let centre = ((x[2] - x[0]) / 2.0, (x[3] - x[1]) / 2.0);
        let direct = centre.0 * centre.0 + centre.1 * centre.1;
        assert!((eq12_orthogonal_square_error(x) - direct).abs() < 1e-15);
    }

    #[test]
    fn eq30_times_eq32_gives_eq25() {
        // 4w²N/(9π²) × π²/(2N²) = 2w²/(9N): the paper is consistent with itself here.
        let (w, n) = (2.0, 37);
        let via_30_32 =
            4.0 * w * w * n as f64 / (9.0 * PI * PI) * eq32_half_spacing_second_moment(n);
        assert!((via_30_32 - eq25_uniform_bias(w, n)).abs() < 1e-15);
    }

    #[test]
    fn theorem_at_uniform_is_pi_times_eq25() {
        let (w, n) = (2.0, 40);
        let theorem = eq34_35_theorem(w, n, 8.0 * PI.powi(3));
        assert!((theorem / eq25_uniform_bias(w, n) - PI).abs() < 1e-12);
        assert!((eq38_theorem_fourier(w, n, &[]) - theorem).abs() < 1e-15);
    }
}
