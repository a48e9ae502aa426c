//! The posterior `ln p(τ)` in structure-of-arrays form, and its mode by damped Newton.

/// Standardized distance from a lane boundary beyond which a factor counts as flat
/// (`1 − Φ(8.5) = 9.5e-18`).
pub(super) const FLAT_U: f64 = 8.5;
/// Beyond this many σ outside its lane a vehicle's factor is its outlier floor `ε c` to the
/// last bit, when `ε c >` [`FLOOR_MIN_BROAD`] ([`Posterior::log_mixture`]).
const FLOOR_U: f64 = 16.0;
/// Smallest `ε c` for which [`FLOOR_U`] gives the floor exactly: `Φ(−16) = 6.4e-58` is below
/// half an ulp (2⁻⁵⁴ relative) of it.
const FLOOR_MIN_BROAD: f64 = 1e-38;

/// `1/√(2π)`.
const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

use nalgebra::{Matrix2, SymmetricEigen, Vector2};

use super::gaussian::{
    log_add_exp, log_interval_derivatives, log_ndtr, log_ndtr_interval, ndtr_interval,
};
use super::table::{table_for, FactorTable, MAX_TABLE_CLASSES, MIN_TABLE_VEHICLES};
use super::{Prior, Vehicle, BROAD_CORRIDOR_M, SIGMA_FLOOR_M};
use crate::cancel::{CancelToken, Cancelled};
use std::sync::Arc;

/// `ln p(τ)` up to a constant, with each vehicle reduced to `u_i = b_i + a_i·τ`,
/// `u_i = (w_i − d_i(τ))/σ_i`, and for two-sided lanes `l_i = u_i − 2w_i/σ_i`.
pub(super) struct Posterior {
    pub(super) slope_east: Vec<f64>,
    pub(super) slope_north: Vec<f64>,
    pub(super) intercept: Vec<f64>,
    /// `2w_i/σ_i` for two-sided lanes, `+∞` for one-sided ones.
    pub(super) gap: Vec<f64>,
    /// `ln(1 − ε_i)`.
    pub(super) log_inlier: Vec<f64>,
    /// `ln(ε_i c_i)`, `−∞` when ε_i = 0.
    pub(super) log_outlier: Vec<f64>,
    /// `1 − ε_i` and `ε_i c_i` in linear space.
    pub(super) inlier_weight: Vec<f64>,
    pub(super) outlier_weight: Vec<f64>,
    pub(super) any_outlier: bool,
    /// Whether the quadratures also integrate each vehicle's outlier responsibility (only
    /// with `any_outlier`; off for [`super::estimate_weighted_mean_with`]). The moments of τ
    /// do not depend on it.
    pub(super) report_outliers: bool,
    /// `ln(1 − ε_i + ε_i c_i)`: `ln M_i` where the factor is flat ([`Posterior::flat`]).
    pub(super) log_flat: Vec<f64>,
    pub(super) prior_mean: Vector2<f64>,
    pub(super) prior_precision: f64,
    /// Index into `tables` of each vehicle's tabulated factor, [`NO_TABLE`] if exact.
    table_of: Vec<u8>,
    tables: Vec<Arc<FactorTable>>,
    /// Whether every vehicle reads the first table (one class, as in every `/accuracy` draw):
    /// the hot loops then skip the per-vehicle table lookup.
    one_table: bool,
}

/// `table_of` entry of a vehicle whose factor is evaluated exactly.
const NO_TABLE: u8 = u8::MAX;

impl Posterior {
    pub(super) fn new(vehicles: &[Vehicle], prior: &Prior, epsilon: &[f64]) -> Self {
        let n = vehicles.len();
        let mut model = Posterior {
            slope_east: Vec::with_capacity(n),
            slope_north: Vec::with_capacity(n),
            intercept: Vec::with_capacity(n),
            gap: Vec::with_capacity(n),
            log_inlier: Vec::with_capacity(n),
            log_outlier: Vec::with_capacity(n),
            inlier_weight: Vec::with_capacity(n),
            outlier_weight: Vec::with_capacity(n),
            any_outlier: epsilon.iter().any(|&e| e > 0.0),
            report_outliers: epsilon.iter().any(|&e| e > 0.0),
            log_flat: Vec::with_capacity(n),
            prior_mean: prior.mean,
            prior_precision: 1.0 / (prior.std_m * prior.std_m),
            table_of: vec![NO_TABLE; n],
            tables: Vec::new(),
            one_table: false,
        };
        let mut last: (Option<(u64, u64)>, [f64; 5]) = (None, [0.0; 5]);
        for (v, &eps) in vehicles.iter().zip(epsilon) {
            let sigma = v.sigma().max(SIGMA_FLOOR_M);
            model.slope_east.push(v.normal().x / sigma);
            model.slope_north.push(v.normal().y / sigma);
            model.intercept.push((v.half_width() - v.offset()) / sigma);
            model.gap.push(if v.two_sided() {
                2.0 * v.half_width() / sigma
            } else {
                f64::INFINITY
            });
            // The logarithms depend on (ε_i, w_i) only: reuse them while these repeat.
            let key = (eps.to_bits(), v.half_width().to_bits());
            if last.0 != Some(key) {
                let broad = (2.0 * v.half_width() / BROAD_CORRIDOR_M).min(1.0);
                let log_flat = if eps > 0.0 {
                    (1.0 - eps + eps * broad).ln()
                } else {
                    0.0
                };
                last = (
                    Some(key),
                    [
                        (-eps).ln_1p(),
                        (eps * broad).ln(),
                        1.0 - eps,
                        eps * broad,
                        log_flat,
                    ],
                );
            }
            let [log_inlier, log_outlier, inlier, outlier, log_flat] = last.1;
            model.log_inlier.push(log_inlier);
            model.log_outlier.push(log_outlier);
            model.inlier_weight.push(inlier);
            model.outlier_weight.push(outlier);
            model.log_flat.push(log_flat);
        }
        model.tabulate();
        model.one_table = !model.tables.is_empty() && model.table_of.iter().all(|&t| t == 0);
        model
    }

    /// The table every vehicle reads, when there is one ([`Posterior::one_table`]).
    #[inline]
    fn common_table(&self) -> Option<&FactorTable> {
        if self.one_table {
            self.tables.first().map(|t| &**t)
        } else {
            None
        }
    }

    /// Gives the largest classes of one-sided vehicles sharing `(1 − ε, εc)` a table
    /// (`table.rs`: the largest class always, the others with at least
    /// [`MIN_TABLE_VEHICLES`] vehicles, at most [`MAX_TABLE_CLASSES`] in all).
    fn tabulate(&mut self) {
        let mut classes: Vec<((u64, u64), usize)> = Vec::new();
        for i in 0..self.len() {
            if self.gap[i].is_finite() {
                continue;
            }
            let key = (
                self.inlier_weight[i].to_bits(),
                self.outlier_weight[i].to_bits(),
            );
            if let Some(c) = classes.iter_mut().find(|c| c.0 == key) {
                c.1 += 1;
            } else if classes.len() < 64 {
                // Many distinct classes (per-vehicle ε overrides) are not worth counting.
                classes.push((key, 1));
            }
        }
        classes.sort_by_key(|c| std::cmp::Reverse(c.1));
        for (rank, ((a, b), count)) in classes.into_iter().take(MAX_TABLE_CLASSES).enumerate() {
            if rank > 0 && count < MIN_TABLE_VEHICLES {
                break;
            }
            let Some(table) = table_for(f64::from_bits(a), f64::from_bits(b)) else {
                continue;
            };
            let index = self.tables.len() as u8;
            self.tables.push(table);
            for i in 0..self.len() {
                if self.gap[i].is_infinite()
                    && self.inlier_weight[i].to_bits() == a
                    && self.outlier_weight[i].to_bits() == b
                {
                    self.table_of[i] = index;
                }
            }
        }
    }

    /// Vehicle `i`'s factor table, if its class has one.
    #[inline]
    fn table(&self, i: usize) -> Option<&FactorTable> {
        match self.table_of[i] {
            NO_TABLE => None,
            t => Some(&self.tables[usize::from(t)]),
        }
    }

    /// `(ln M_i, ε_i c_i / M_i)` from vehicle `i`'s table, `None` without one or outside it.
    #[inline]
    fn tabulated(&self, i: usize, upper: f64) -> Option<(f64, f64)> {
        self.table(i)?.interpolate(upper)
    }

    /// `(ln M_i, g′, g″)` from vehicle `i`'s table, `None` without one or outside it.
    #[inline]
    pub(super) fn tabulated_derivatives(&self, i: usize, upper: f64) -> Option<(f64, f64, f64)> {
        self.table(i)?.interpolate_derivatives(upper)
    }

    pub(super) fn len(&self) -> usize {
        self.intercept.len()
    }

    pub(super) fn standardized(&self, i: usize, tau: &Vector2<f64>) -> f64 {
        self.intercept[i] + self.slope_east[i] * tau.x + self.slope_north[i] * tau.y
    }

    /// Whether vehicle `i`'s factor is flat at standardized `u`: `u >` [`FLAT_U`] and, for a
    /// two-sided lane, `u − gap < −FLAT_U`. There `ln M_i` equals [`Posterior::log_flat`] to
    /// within `2 (1 − Φ(8.5)) = 1.9e-17` and its derivatives vanish to the same order, so
    /// they are not computed.
    pub(super) fn flat(&self, i: usize, upper: f64) -> bool {
        upper > FLAT_U && upper - self.gap[i] < -FLAT_U
    }

    /// `ln L_i` at standardized upper limit `u`.
    pub(super) fn log_likelihood(&self, i: usize, upper: f64) -> f64 {
        let gap = self.gap[i];
        if gap.is_infinite() {
            log_ndtr(upper)
        } else {
            log_ndtr_interval(upper - gap, upper)
        }
    }

    pub(super) fn log_prior(&self, tau: &Vector2<f64>) -> f64 {
        -0.5 * self.prior_precision * (tau - self.prior_mean).norm_squared()
    }

    /// `L_i` in linear space (may underflow to 0 far outside the lane).
    pub(super) fn likelihood(&self, i: usize, upper: f64) -> f64 {
        ndtr_interval(upper - self.gap[i], upper)
    }

    /// `ln M_i(τ)` and the outlier responsibility `ε_i c_i / M_i` at standardized `u`.
    pub(super) fn log_mixture(&self, i: usize, upper: f64) -> (f64, f64) {
        if let Some(tabulated) = self.tabulated(i, upper) {
            return tabulated;
        }
        let broad = self.log_outlier[i];
        if broad == f64::NEG_INFINITY {
            return (self.log_likelihood(i, upper), 0.0);
        }
        // Linear space is exact enough while M is far from underflow: M ≥ ε c.
        let broad_linear = self.outlier_weight[i];
        // Far outside the lane (`u < −16`, or `u − gap > 16` for a two-sided lane) the inlier
        // term `(1 − ε) L ≤ Φ(−16) = 6.4e-58` is below half an ulp of any `ε c > 1e-38`, so
        // `M` rounds to `ε c` exactly: the same bits as the formula below, without its erfc.
        if broad_linear > FLOOR_MIN_BROAD && (upper < -FLOOR_U || upper - self.gap[i] > FLOOR_U) {
            return (broad, 1.0);
        }
        if broad_linear > 1e-200 {
            let mixture = self.inlier_weight[i] * self.likelihood(i, upper) + broad_linear;
            return (mixture.ln(), broad_linear / mixture);
        }
        let log_m = log_add_exp(self.log_inlier[i] + self.log_likelihood(i, upper), broad);
        (log_m, (broad - log_m).exp())
    }

    /// `ln p(τ)` up to an additive constant.
    pub(super) fn log_density(&self, tau: &Vector2<f64>) -> f64 {
        let mut total = self.log_prior(tau);
        let n = self.len();
        // Equal-length slices let the compiler drop the bounds checks in the hot loop.
        let (intercept, east, north) = (
            &self.intercept[..n],
            &self.slope_east[..n],
            &self.slope_north[..n],
        );
        if let Some(table) = self.common_table() {
            for i in 0..n {
                let upper = intercept[i] + east[i] * tau.x + north[i] * tau.y;
                total += match table.interpolate_log(upper) {
                    Some(log_m) => log_m,
                    None => self.log_factor_exact(i, upper),
                };
            }
            return total;
        }
        for i in 0..n {
            let upper = intercept[i] + east[i] * tau.x + north[i] * tau.y;
            total += match self.table(i).and_then(|t| t.interpolate_log(upper)) {
                Some(log_m) => log_m,
                None => self.log_factor_exact(i, upper),
            };
        }
        total
    }

    /// `ln M_i` at standardized `u`, equal to `log_mixture(i, u).0` bit for bit (the table's
    /// `ln M` where there is one) without the responsibility.
    #[inline]
    pub(super) fn log_factor(&self, i: usize, upper: f64) -> f64 {
        self.table(i)
            .and_then(|t| t.interpolate_log(upper))
            .unwrap_or_else(|| self.log_mixture(i, upper).0)
    }

    /// `ln M_i` at standardized `u` without the table (flat factors as their constant).
    fn log_factor_exact(&self, i: usize, upper: f64) -> f64 {
        if self.flat(i, upper) {
            self.log_flat[i]
        } else if self.any_outlier {
            self.log_mixture(i, upper).0
        } else {
            self.log_likelihood(i, upper)
        }
    }

    /// `ln p(τ)` and, into `responsibilities`, each vehicle's `ε_i c_i / M_i(τ)`.
    pub(super) fn log_density_with_outliers(
        &self,
        tau: &Vector2<f64>,
        responsibilities: &mut [f64],
    ) -> f64 {
        let mut total = self.log_prior(tau);
        for (i, r) in responsibilities.iter_mut().enumerate() {
            let upper = self.standardized(i, tau);
            let (log_m, outlier) = if self.flat(i, upper) {
                (
                    self.log_flat[i],
                    (self.log_outlier[i] - self.log_flat[i]).exp(),
                )
            } else {
                self.log_mixture(i, upper)
            };
            total += log_m;
            *r = outlier;
        }
        total
    }

    /// `(ln M_i, g′, g″)` of vehicle `i` at standardized `u` by the exact formulas.
    fn exact_derivatives(&self, i: usize, upper: f64) -> (f64, f64, f64) {
        mixture_derivatives(
            upper,
            upper - self.gap[i],
            self.inlier_weight[i],
            self.outlier_weight[i],
            self.log_inlier[i],
            self.log_outlier[i],
        )
    }

    /// `−ln p`, its gradient and Hessian.
    pub(super) fn objective(&self, tau: &Vector2<f64>) -> (f64, Vector2<f64>, Matrix2<f64>) {
        let mut value = -self.log_prior(tau);
        let mut gradient = (tau - self.prior_mean) * self.prior_precision;
        let mut hessian = Matrix2::identity() * self.prior_precision;
        if let Some(table) = self.common_table() {
            // The same sums with one table and scalar accumulators (the Hessian is symmetric).
            let n = self.len();
            let (intercept, east, north) = (
                &self.intercept[..n],
                &self.slope_east[..n],
                &self.slope_north[..n],
            );
            let (mut v, mut gx, mut gy, mut hxx, mut hxy, mut hyy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..n {
                let (ax, ay) = (east[i], north[i]);
                let upper = intercept[i] + ax * tau.x + ay * tau.y;
                let (log_m, d1, d2) = match table.interpolate_derivatives(upper) {
                    Some(d) => d,
                    None if self.flat(i, upper) => (self.log_flat[i], 0.0, 0.0),
                    None => self.exact_derivatives(i, upper),
                };
                v += log_m;
                gx += ax * d1;
                gy += ay * d1;
                hxx += ax * ax * d2;
                hxy += ax * ay * d2;
                hyy += ay * ay * d2;
            }
            value -= v;
            gradient -= Vector2::new(gx, gy);
            hessian -= Matrix2::new(hxx, hxy, hxy, hyy);
            return (value, gradient, hessian);
        }
        for i in 0..self.len() {
            let upper = self.standardized(i, tau);
            if self.flat(i, upper) {
                value -= self.log_flat[i];
                continue;
            }
            let (log_m, d1, d2) = self
                .tabulated_derivatives(i, upper)
                .unwrap_or_else(|| self.exact_derivatives(i, upper));
            let a = Vector2::new(self.slope_east[i], self.slope_north[i]);
            value -= log_m;
            gradient -= a * d1;
            hessian -= a * a.transpose() * d2;
        }
        (value, gradient, hessian)
    }
}

/// `(ln M, d ln M/du, d² ln M/du²)` of the mixture `M = a L + b` at standardized `upper`
/// (`lower = upper − gap`, `−∞` for a one-sided lane), with `log_a = ln a`, `log_b = ln b`
/// (`−∞` when b = 0). Linear space while `b > 1e-200` keeps M away from underflow:
/// `M′ = a (φ(u) − φ(l))`, `M″ = a (−u φ(u) + l φ(l))`; log space otherwise.
pub(super) fn mixture_derivatives(
    upper: f64,
    lower: f64,
    a: f64,
    b: f64,
    log_a: f64,
    log_b: f64,
) -> (f64, f64, f64) {
    if b > 1e-200 {
        let m = a * ndtr_interval(lower, upper) + b;
        let pu = (-0.5 * upper * upper).exp() * FRAC_1_SQRT_2PI;
        let pl = if lower == f64::NEG_INFINITY {
            0.0
        } else {
            (-0.5 * lower * lower).exp() * FRAC_1_SQRT_2PI
        };
        let r1 = a * (pu - pl) / m;
        let r2 = a * (-upper * pu + if pl > 0.0 { lower * pl } else { 0.0 }) / m;
        (m.ln(), r1, r2 - r1 * r1)
    } else {
        let (g, mut d1, mut d2) = log_interval_derivatives(lower, upper);
        let mut log_m = g;
        if log_b > f64::NEG_INFINITY {
            let inlier = log_a + g;
            log_m = log_add_exp(inlier, log_b);
            let r = (inlier - log_m).exp();
            d2 = r * d2 + r * (1.0 - r) * d1 * d1;
            d1 *= r;
        }
        (log_m, d1, d2)
    }
}

/// Symmetric 2×2 matrix with eigenvalues clamped to at least `floor`.
pub(super) fn clamp_positive(matrix: &Matrix2<f64>, floor: f64) -> Matrix2<f64> {
    let eigen = SymmetricEigen::new(*matrix);
    let values = eigen
        .eigenvalues
        .map(|v| if v.is_finite() { v.max(floor) } else { floor });
    eigen.eigenvectors * Matrix2::from_diagonal(&values) * eigen.eigenvectors.transpose()
}

/// Damped Newton with Armijo backtracking on `−ln p` from `start`; returns (τ, −ln p).
pub(super) fn newton(
    posterior: &Posterior,
    start: Vector2<f64>,
    cancel: &CancelToken,
) -> Result<Mode, Cancelled> {
    newton_mode(posterior, start, f64::INFINITY, cancel)
}

/// A point Newton stopped at: τ, `−ln p(τ)` (up to the constant of [`Posterior::log_density`])
/// and the Hessian of `−ln p` there, from the same evaluation.
#[derive(Debug, Clone, Copy)]
pub(super) struct Mode {
    pub(super) tau: Vector2<f64>,
    pub(super) value: f64,
    pub(super) hessian: Matrix2<f64>,
}

/// [`newton`] with steps capped at `max_step` metres, so that it climbs to the local mode near
/// `start` instead of jumping to a better one (used to find secondary modes).
pub(super) fn newton_mode(
    posterior: &Posterior,
    start: Vector2<f64>,
    max_step: f64,
    cancel: &CancelToken,
) -> Result<Mode, Cancelled> {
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
        let length = step.norm();
        let step = if length > max_step {
            step * (max_step / length)
        } else {
            step
        };
        let slope = gradient.dot(&step);
        // Converged: the predicted decrease `−slope/2` of the (clamped) Newton step is below
        // 1e-12 nats. Without this test a converged start spends the 60 backtracking trials
        // below on rounding noise.
        if -slope < 2e-12 {
            break;
        }
        let mut t = 1.0;
        let mut accepted = None;
        for _ in 0..60 {
            cancel.check()?;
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
    Ok(Mode {
        tau,
        value,
        hessian,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::{VehicleLimits, VehicleReport};

    /// One class of one-sided lanes whose margins at τ = 0 run from far outside the table
    /// (u ≈ −20, exact formulas) through it to flat (u > 8.5).
    fn one_class(count: usize) -> Vec<Vehicle> {
        (0..count)
            .map(|i| {
                let angle = i as f64 * 2.399_963;
                let normal = Vector2::new(angle.cos(), angle.sin());
                // n·x from −1 (u = 10) to 8 (u = −20) with σ = 0.3 m and w = 2 m.
                let along = -1.0 + 9.0 * (i as f64 / (count - 1) as f64);
                let fix = normal * along;
                Vehicle::from_report(
                    i,
                    &VehicleReport {
                        fix: [fix.x, fix.y],
                        lane_point: [0.0, 0.0],
                        normal: [normal.x, normal.y],
                        half_width: 2.0,
                        sigma: 0.3,
                        two_sided: false,
                    },
                    &VehicleLimits::default(),
                )
                .unwrap()
            })
            .collect()
    }

    #[test]
    fn the_one_table_loops_equal_the_per_vehicle_loops() {
        let vehicles = one_class(200);
        let prior = Prior {
            mean: Vector2::new(0.5, -0.2),
            std_m: 10.0,
        };
        for eps in [0.0, 0.01] {
            let epsilon = vec![eps; vehicles.len()];
            let fast = Posterior::new(&vehicles, &prior, &epsilon);
            assert!(fast.one_table, "eps {eps}: one class must give one table");
            let mut general = Posterior::new(&vehicles, &prior, &epsilon);
            general.one_table = false;
            for tau in [
                Vector2::new(0.0, 0.0),
                Vector2::new(0.3, -0.4),
                Vector2::new(-2.0, 1.5),
            ] {
                let (a, b) = (fast.log_density(&tau), general.log_density(&tau));
                assert!((a - b).abs() <= 1e-12 * a.abs().max(1.0), "{a} vs {b}");
                let (va, ga, ha) = fast.objective(&tau);
                let (vb, gb, hb) = general.objective(&tau);
                assert!((va - vb).abs() <= 1e-12 * va.abs().max(1.0), "{va} vs {vb}");
                assert!(
                    (ga - gb).norm() <= 1e-12 * gb.norm().max(1.0),
                    "{ga} vs {gb}"
                );
                assert!(
                    (ha - hb).norm() <= 1e-12 * hb.norm().max(1.0),
                    "{ha} vs {hb}"
                );
            }
        }
    }

    /// The outlier floor far outside a lane ([`FLOOR_U`]) gives the bits of the mixture
    /// formula, `ln((1 − ε) Φ(u) + ε c)` with libm's erfc, for one- and two-sided lanes and ε
    /// from 0.5 down to 1e-30 (`ε c = 1e-31`, still above [`FLOOR_MIN_BROAD`]).
    #[test]
    fn the_outlier_floor_equals_the_mixture_formula_bit_for_bit() {
        let prior = Prior {
            mean: Vector2::zeros(),
            std_m: 10.0,
        };
        for two_sided in [false, true] {
            let lane = Vehicle::from_report(
                0,
                &VehicleReport {
                    fix: [0.0, 0.0],
                    lane_point: [0.0, 0.0],
                    normal: [1.0, 0.0],
                    half_width: 2.0,
                    sigma: 0.3,
                    two_sided,
                },
                &VehicleLimits::default(),
            )
            .unwrap();
            let vehicles = [lane, lane];
            for eps in [0.5, 0.01, 1e-9, 1e-30] {
                let posterior = Posterior::new(&vehicles, &prior, &[eps, eps]);
                let gap = posterior.gap[0];
                let mut outside = vec![-16.000_001, -17.5, -40.0, -1e6];
                if gap.is_finite() {
                    outside.extend([gap + 16.000_001, gap + 25.0]);
                }
                for u in outside {
                    let (log_m, r) = posterior.log_mixture(0, u);
                    let inlier = posterior.inlier_weight[0] * ndtr_interval(u - gap, u);
                    let mixture = inlier + posterior.outlier_weight[0];
                    assert_eq!(log_m.to_bits(), mixture.ln().to_bits(), "eps {eps}, u {u}");
                    assert_eq!(r, posterior.outlier_weight[0] / mixture, "eps {eps}, u {u}");
                }
            }
        }
    }
}
