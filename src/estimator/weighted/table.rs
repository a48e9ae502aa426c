//! Tabulated factors: `ln M(u)` and the outlier responsibility `r(u) = εc/M(u)` of a one-sided
//! lane by quintic Hermite interpolation, so that a posterior evaluation costs a table lookup
//! per vehicle instead of an `erfc`, an `exp` and a `ln`.
//!
//! # What is tabulated
//! A one-sided lane's factor is `M(u) = a Φ(u) + b` with `a = 1 − ε`, `b = ε c` (module
//! docs of `weighted`), a function of the standardized margin `u` alone. Vehicles that share
//! `(a, b)` share the function: every vehicle of an `/accuracy` draw, and of an
//! `/cmm/estimate` request with one ε and one lane width. For such a class the table holds,
//! at knots `u_k = U_LO + k h` ([`TABLE_U_LO`] to [`super::posterior::FLAT_U`], `h` =
//! [`TABLE_STEP`]), the exact `g = ln M`, `g′`, `g″` ([`mixture_derivatives`], Newton's formulas)
//! and `r = e^{ln b − g}`, `r′ = −r g′`, `r″ = r (g′² − g″)`. Between knots both are the
//! quintic Hermite interpolant, whose error is at most `h⁶/46 080 · max|f⁽⁶⁾|` over the
//! interval.
//!
//! # Accuracy, checked when the table is built
//! The interpolant is compared with the exact values at every interval's midpoint (where the
//! Hermite error is largest) and, for `g`, at its quarter points; a table whose largest
//! difference exceeds [`TABLE_TOLERANCE`] (1e-10 in `ln M` and in `r`) is refused and its
//! class stays exact. Outside `[U_LO, FLAT_U]` the exact formulas run. With N = 2 000 factors
//! the log-density is then within 2e-7 nats of the exact one, far below the quadrature's
//! tolerances (0.05 mm, 0.1 %). Measured against the exact functions on a dense grid in
//! `tests` below.
//!
//! # Cost and reuse
//! A table has 784 intervals (75 KB of polynomial coefficients) and costs about 3 100 exact
//! evaluations to build and check (785 knots, 3 check points per interval; about 0.3 ms).
//! Tables are cached per thread ([`CACHED_TABLES`] classes, the oldest replaced), so the
//! draws of one prediction, which share their class, build it once per thread. A posterior's
//! largest class always gets a table: with few vehicles the posterior is far from Gaussian and
//! the adaptive cubature evaluates every factor 10 000 to 30 000 times (N = 3 to 20), so one
//! build pays for itself within the first estimate (N = 3: 5.4 → 1.8 ms per estimate). Other
//! classes need at least [`MIN_TABLE_VEHICLES`] vehicles, and a posterior tabulates at most
//! [`MAX_TABLE_CLASSES`] classes, so per-vehicle ε overrides cannot make a request build
//! thousands of tables.

use std::cell::RefCell;
use std::sync::Arc;

use super::posterior::mixture_derivatives;

/// Lower end of a table's domain (standardized margin `u`).
pub(super) const TABLE_U_LO: f64 = -16.0;
/// Knot spacing in `u`.
pub(super) const TABLE_STEP: f64 = 1.0 / 32.0;
/// Largest accepted interpolation error at the check points, in `ln M` and in `r`.
pub(super) const TABLE_TOLERANCE: f64 = 1e-10;
/// A class other than a posterior's largest needs this many vehicles to be tabulated.
pub(super) const MIN_TABLE_VEHICLES: usize = 8;
/// Most tabulated classes per posterior.
pub(super) const MAX_TABLE_CLASSES: usize = 4;
/// Classes cached per thread.
pub(super) const CACHED_TABLES: usize = 8;

/// One knot: `g, h g′, h² g″, r, h r′, h² r″` (derivatives pre-scaled by the step).
type Knot = [f64; 6];

/// The quintic Hermite interpolant of one interval as a polynomial in `s ∈ [0, 1]`,
/// `c₀ + c₁ s + … + c₅ s⁵`, from the values `f`, scaled first derivatives `d = h f′` and scaled
/// second derivatives `e = h² f″` at both ends (`Δ = f₁ − f₀`):
/// `c = (f₀, d₀, e₀/2, 10Δ − 6d₀ − 4d₁ − 1.5e₀ + 0.5e₁, −15Δ + 8d₀ + 7d₁ + 1.5e₀ − e₁,
/// 6Δ − 3d₀ − 3d₁ − 0.5e₀ + 0.5e₁)`.
fn hermite_coefficients(f0: f64, d0: f64, e0: f64, f1: f64, d1: f64, e1: f64) -> [f64; 6] {
    let delta = f1 - f0;
    [
        f0,
        d0,
        0.5 * e0,
        10.0 * delta - 6.0 * d0 - 4.0 * d1 - 1.5 * e0 + 0.5 * e1,
        -15.0 * delta + 8.0 * d0 + 7.0 * d1 + 1.5 * e0 - e1,
        6.0 * delta - 3.0 * d0 - 3.0 * d1 - 0.5 * e0 + 0.5 * e1,
    ]
}

/// `c₀ + c₁ s + … + c₅ s⁵` by Horner's rule.
#[inline]
fn horner(c: &[f64], s: f64) -> f64 {
    ((((c[5] * s + c[4]) * s + c[3]) * s + c[2]) * s + c[1]) * s + c[0]
}

/// The tabulated factor of one class (module docs).
pub(super) struct FactorTable {
    a: f64,
    b: f64,
    /// Per interval: the coefficients of `ln M` (0..6) and of `r` (6..12) in `s`.
    intervals: Vec<[f64; 12]>,
}

impl FactorTable {
    /// The exact knot at `u`.
    fn exact_knot(u: f64, a: f64, b: f64) -> Knot {
        let (log_a, log_b) = (a.ln(), if b > 0.0 { b.ln() } else { f64::NEG_INFINITY });
        let (g, g1, g2) = mixture_derivatives(u, f64::NEG_INFINITY, a, b, log_a, log_b);
        let r = if b > 0.0 { (log_b - g).exp() } else { 0.0 };
        let h = TABLE_STEP;
        [
            g,
            h * g1,
            h * h * g2,
            r,
            h * (-r * g1),
            h * h * (r * (g1 * g1 - g2)),
        ]
    }

    /// Builds and checks the table of `M = a Φ(u) + b`; `None` if the check fails.
    fn build(a: f64, b: f64) -> Option<Self> {
        let hi = super::posterior::FLAT_U;
        let count = ((hi - TABLE_U_LO) / TABLE_STEP).round() as usize;
        let knots: Vec<Knot> = (0..=count)
            .map(|k| Self::exact_knot(TABLE_U_LO + k as f64 * TABLE_STEP, a, b))
            .collect();
        let intervals = knots
            .windows(2)
            .map(|pair| {
                let (p, q) = (&pair[0], &pair[1]);
                let g = hermite_coefficients(p[0], p[1], p[2], q[0], q[1], q[2]);
                let r = hermite_coefficients(p[3], p[4], p[5], q[3], q[4], q[5]);
                std::array::from_fn(|j| if j < 6 { g[j] } else { r[j - 6] })
            })
            .collect();
        let table = FactorTable { a, b, intervals };
        for k in 0..count {
            for s in [0.25, 0.5, 0.75] {
                let u = TABLE_U_LO + (k as f64 + s) * TABLE_STEP;
                let exact = Self::exact_knot(u, a, b);
                let (g, r) = table.interpolate(u)?;
                let r_bad = s == 0.5 && (r - exact[3]).abs() > TABLE_TOLERANCE;
                if !((g - exact[0]).abs() <= TABLE_TOLERANCE) || r_bad {
                    return None;
                }
            }
        }
        Some(table)
    }

    /// The interval holding `u` and the position `s` in it, `None` outside `[U_LO, FLAT_U)`
    /// (the step is a power of two, so `t` is exact up to the rounding of `u − U_LO`, and
    /// `t < intervals` is the upper bound).
    #[inline]
    fn locate(&self, u: f64) -> Option<(&[f64; 12], f64)> {
        let t = (u - TABLE_U_LO) * (1.0 / TABLE_STEP);
        if !(t >= 0.0 && t < self.intervals.len() as f64) {
            return None;
        }
        let k = t as usize;
        Some((self.intervals.get(k)?, t - k as f64))
    }

    /// `(ln M, r)` at `u` by interpolation, `None` outside `[U_LO, FLAT_U)`.
    #[inline]
    pub(super) fn interpolate(&self, u: f64) -> Option<(f64, f64)> {
        let (c, s) = self.locate(u)?;
        Some((horner(&c[..6], s), horner(&c[6..], s)))
    }

    /// `(ln M, d ln M/du, d² ln M/du²)` at `u` from the interpolant and its derivatives
    /// (`p′(s)/h`, `p″(s)/h²`), `None` outside `[U_LO, FLAT_U)`. Used by Newton, whose mode
    /// only places the quadrature frame.
    #[inline]
    pub(super) fn interpolate_derivatives(&self, u: f64) -> Option<(f64, f64, f64)> {
        let (c, s) = self.locate(u)?;
        let value = horner(&c[..6], s);
        let d1 = (((5.0 * c[5] * s + 4.0 * c[4]) * s + 3.0 * c[3]) * s + 2.0 * c[2]) * s + c[1];
        let d2 = ((20.0 * c[5] * s + 12.0 * c[4]) * s + 6.0 * c[3]) * s + 2.0 * c[2];
        let inv = 1.0 / TABLE_STEP;
        Some((value, d1 * inv, d2 * inv * inv))
    }

    /// `ln M` at `u` by interpolation, `None` outside `[U_LO, FLAT_U)`.
    #[inline]
    pub(super) fn interpolate_log(&self, u: f64) -> Option<f64> {
        let (c, s) = self.locate(u)?;
        Some(horner(&c[..6], s))
    }
}

/// A cache entry: the bits of `(a, b)` and the table, `None` for a refused class.
type CacheEntry = (u64, u64, Option<Arc<FactorTable>>);

thread_local! {
    /// Tables built on this thread, newest last.
    static CACHE: RefCell<Vec<CacheEntry>> = const { RefCell::new(Vec::new()) };
}

/// The table of `M = a Φ(u) + b`, from this thread's cache or built (and cached); `None` when
/// its accuracy check failed.
pub(super) fn table_for(a: f64, b: f64) -> Option<Arc<FactorTable>> {
    let key = (a.to_bits(), b.to_bits());
    CACHE.with(|cache| {
        let mut cache = cache.borrow_mut();
        if let Some(entry) = cache.iter().find(|e| (e.0, e.1) == key) {
            return entry.2.clone();
        }
        let table = FactorTable::build(a, b).map(Arc::new);
        if cache.len() >= CACHED_TABLES {
            cache.remove(0);
        }
        cache.push((key.0, key.1, table.clone()));
        table
    })
}

impl std::fmt::Debug for FactorTable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FactorTable")
            .field("a", &self.a)
            .field("b", &self.b)
            .field("intervals", &self.intervals.len())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::super::gaussian::{log_add_exp, log_ndtr};
    use super::*;

    /// `ln(a Φ(u) + b)` and `b/(a Φ(u) + b)` from `log_ndtr` alone (independent of the
    /// derivative formulas the table is built from), in log space so that no case underflows.
    fn reference(u: f64, a: f64, b: f64) -> (f64, f64) {
        let inlier = a.ln() + log_ndtr(u);
        if b == 0.0 {
            return (inlier, 0.0);
        }
        let log_m = log_add_exp(inlier, b.ln());
        (log_m, (b.ln() - log_m).exp())
    }

    #[test]
    fn tables_match_the_exact_factor_on_a_dense_grid() {
        // (a, b) = (1 − ε, εc) from ε = 0 to 0.5, c from 0.01 to 1, including the defaults
        // ε = 0.01 with c = 0.1 (w = 2 m) and c = 0.0875 (w = 1.75 m); `true` where the table
        // must be accepted. Tiny b makes the step between `ln b` and `ln Φ` sharp (near
        // u = Φ⁻¹(b/a)), and a table there may be refused: the class then stays exact.
        let cases = [
            (1.0, 0.0, true),
            (0.99, 0.001, true),
            (0.99, 0.01 * 0.0875, true),
            (0.9, 0.1, true),
            (0.5, 0.5, true),
            (1.0 - 1e-6, 1e-8, false),
            (1.0 - 1e-9, 1e-11, false),
        ];
        let mut accepted = 0;
        for (a, b, required) in cases {
            let Some(table) = FactorTable::build(a, b) else {
                assert!(!required, "a {a} b {b}: table refused");
                continue;
            };
            accepted += 1;
            // 20 001 points across the domain, off the knots and the check points.
            let mut worst: (f64, f64) = (0.0, 0.0);
            for k in 0..20_001 {
                let u = TABLE_U_LO + (FLAT_U_TEST - TABLE_U_LO) * (k as f64 + 0.37) / 20_001.5;
                let (g, r) = table.interpolate(u).unwrap();
                let (g_ref, r_ref) = reference(u, a, b);
                worst.0 = worst.0.max((g - g_ref).abs());
                worst.1 = worst.1.max((r - r_ref).abs());
            }
            let bound = 1.5 * TABLE_TOLERANCE;
            assert!(worst.0 < bound && worst.1 < bound, "a {a} b {b}: {worst:?}");
        }
        assert!(accepted >= 5);
    }

    #[test]
    fn table_derivatives_match_the_exact_ones() {
        // Newton's g′ and g″ from the interpolant against `mixture_derivatives` (exact).
        for (a, b) in [(1.0, 0.0), (0.99, 0.001), (0.9, 0.1)] {
            let table = FactorTable::build(a, b).unwrap();
            let log_b = if b > 0.0 { b.ln() } else { f64::NEG_INFINITY };
            let mut worst: (f64, f64) = (0.0, 0.0);
            for k in 0..5_001 {
                let u = TABLE_U_LO + (FLAT_U_TEST - TABLE_U_LO) * (k as f64 + 0.41) / 5_001.5;
                let (_, d1, d2) = table.interpolate_derivatives(u).unwrap();
                let (_, e1, e2) = mixture_derivatives(u, f64::NEG_INFINITY, a, b, a.ln(), log_b);
                worst.0 = worst.0.max((d1 - e1).abs() / (1.0 + e1.abs()));
                worst.1 = worst.1.max((d2 - e2).abs() / (1.0 + e2.abs()));
            }
            assert!(worst.0 < 1e-8 && worst.1 < 1e-6, "a {a} b {b}: {worst:?}");
        }
    }

    const FLAT_U_TEST: f64 = super::super::posterior::FLAT_U;

    #[test]
    fn outside_the_domain_there_is_no_interpolation() {
        let table = FactorTable::build(0.99, 0.001).unwrap();
        assert!(table.interpolate(TABLE_U_LO - 1e-9).is_none());
        assert!(table.interpolate(FLAT_U_TEST).is_none());
        assert!(table.interpolate(f64::NAN).is_none());
        assert!(table.interpolate(TABLE_U_LO).is_some());
    }

    #[test]
    fn the_cache_returns_the_same_table_and_keeps_a_bounded_number() {
        let first = table_for(0.99, 0.001).unwrap();
        let again = table_for(0.99, 0.001).unwrap();
        assert!(Arc::ptr_eq(&first, &again));
        for k in 0..2 * CACHED_TABLES {
            table_for(0.9, 0.001 * (k + 1) as f64);
        }
        CACHE.with(|c| assert!(c.borrow().len() <= CACHED_TABLES));
    }
}
