//! The adaptive fallback: a box holding the posterior, split into Gauss–Kronrod cells.

use std::collections::BinaryHeap;
use std::f64::consts::PI;

use nalgebra::{Matrix2, Vector2};

use super::posterior::Posterior;
use super::quadrature::{Frame, Moments, Summary, GAUSS3_WEIGHTS, KRONROD_NODES, KRONROD_WEIGHTS};
use super::{LEVEL_SET_DROP, MAX_ADAPTIVE_CELLS, MAX_ADAPTIVE_ITERATIONS};
use crate::cancel::{CancelToken, Cancelled};

#[derive(Debug, Clone, Copy)]
pub(super) struct Cell {
    pub(super) center: Vector2<f64>,
    pub(super) half: Vector2<f64>,
    pub(super) moments: Moments,
    /// `|K⊗K − G⊗K| + |K⊗K − K⊗G|`: the error estimate used for ordering and stopping.
    pub(super) error: f64,
    /// Share of `error` from the x and the y direction (each rule degraded in one axis).
    pub(super) error_x: f64,
    pub(super) error_y: f64,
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

/// Tensor points of the (3, 7) rule on a cell: (y, Kronrod weight, x-Gauss/y-Kronrod weight,
/// x-Kronrod/y-Gauss weight).
pub(super) fn cell_points(
    center: &Vector2<f64>,
    half: &Vector2<f64>,
) -> impl Iterator<Item = (Vector2<f64>, f64, f64, f64)> {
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
                area * GAUSS3_WEIGHTS[i] * KRONROD_WEIGHTS[j],
                area * KRONROD_WEIGHTS[i] * GAUSS3_WEIGHTS[j],
            )
        })
    })
}

/// Evaluates a cell; returns it and the largest `ln p − reference` seen.
pub(super) fn evaluate_cell(
    posterior: &Posterior,
    frame: &Frame,
    center: Vector2<f64>,
    half: Vector2<f64>,
    reference: f64,
) -> (Cell, f64) {
    let mut kronrod = Moments::zero();
    let mut gauss_x = Moments::zero();
    let mut gauss_y = Moments::zero();
    let mut highest = f64::NEG_INFINITY;
    for (y, wk, wgx, wgy) in cell_points(&center, &half) {
        let log_f = posterior.log_density(&frame.to_tau(&y)) - reference;
        highest = highest.max(log_f);
        let f = log_f.exp();
        kronrod.add(wk * f, &y);
        if wgx > 0.0 {
            gauss_x.add(wgx * f, &y);
        }
        if wgy > 0.0 {
            gauss_y.add(wgy * f, &y);
        }
    }
    let mut error_x = kronrod.distance(&gauss_x);
    let mut error_y = kronrod.distance(&gauss_y);
    if let Some((corner, share_x)) = hidden_step(posterior, frame, &center, &half) {
        // A sharp constraint clips the cell outside the box of its nodes: both rules see the
        // same smooth values there, so their difference misses the step. Bound what the
        // clipped region can hold by the larger of the integrand at the clipped corner and at
        // the nodes, times a tenth of the cell (the band beyond the outer nodes is 4 % of each
        // side), and times 3 for the first and second moments (|y| ≤ 1).
        let log_corner = posterior.log_density(&frame.to_tau(&corner)) - reference;
        highest = highest.max(log_corner);
        let bound = 3.0 * 0.1 * 4.0 * half.x * half.y * log_corner.max(highest).exp();
        if bound.is_finite() {
            error_x += bound * share_x;
            error_y += bound * (1.0 - share_x);
        }
    }
    (
        Cell {
            center,
            half,
            moments: kronrod,
            error: error_x + error_y,
            error_x,
            error_y,
        },
        highest,
    )
}

/// Outermost Kronrod node, as a fraction of the half-width.
const OUTER_NODE: f64 = 0.960_491_268_708_020_3;
/// Half-width of a constraint's transition band in standardized units: `Φ(u)` is within
/// 1.4e-3 of 0 or 1 outside `|u| ≤ 3`.
const STEP_BAND: f64 = 3.0;

/// Whether some vehicle's constraint step (standardized `u_i = 0`, and `u_i = 2w_i/σ_i` for a
/// two-sided lane) crosses the cell only outside the box spanned by its nodes, where a
/// Gauss–Kronrod pair cannot see it (an edge or corner clip; it makes the error estimate, and
/// the cell grid, depend on the scene's orientation). Returns the cell corner deepest in the
/// step's band and the share of `u_i`'s variation across the cell that is along `y₁`, for the
/// first such vehicle. `u_i` is affine in `y`, so its extremes over the cell are
/// `u_c ± Δ`, `Δ = |g₁| h₁ + |g₂| h₂`, and over the nodes `u_c ± 0.9605 Δ`.
fn hidden_step(
    posterior: &Posterior,
    frame: &Frame,
    center: &Vector2<f64>,
    half: &Vector2<f64>,
) -> Option<(Vector2<f64>, f64)> {
    let tau = frame.to_tau(center);
    for i in 0..posterior.len() {
        let slope = Vector2::new(posterior.slope_east[i], posterior.slope_north[i]);
        let g = frame.map.transpose() * slope;
        let (dx, dy) = ((g.x * half.x).abs(), (g.y * half.y).abs());
        let delta = dx + dy;
        if !(delta > STEP_BAND) {
            continue;
        }
        let u = posterior.standardized(i, &tau);
        let gap = posterior.gap[i];
        let steps = [0.0, if gap.is_finite() { gap } else { f64::NAN }];
        for step in steps.into_iter().filter(|s| s.is_finite()) {
            let (low, high) = (step - STEP_BAND, step + STEP_BAND);
            // +1: the band is above the nodes' range (reached only towards the cell's
            // u-maximising corner); −1: below.
            let side = if u + OUTER_NODE * delta < low && u + delta >= low {
                1.0
            } else if u - OUTER_NODE * delta > high && u - delta <= high {
                -1.0
            } else {
                continue;
            };
            let corner = Vector2::new(
                center.x + side * g.x.signum() * half.x,
                center.y + side * g.y.signum() * half.y,
            );
            return Some((corner, dx / delta));
        }
    }
    None
}

/// Radius along unit direction `direction` (Laplace frame) where `ln p` first falls
/// `LEVEL_SET_DROP` below the mode; for ε > 0 the farthest such crossing found by doubling.
pub(super) fn level_set_radius(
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

pub(super) struct AdaptiveResult {
    pub(super) summary: Option<Summary>,
    pub(super) mean_error_m: f64,
    pub(super) covariance_error: f64,
    pub(super) converged: bool,
    pub(super) cells: Vec<Cell>,
    pub(super) frame: Frame,
    pub(super) reference: f64,
}

pub(super) fn adaptive(
    posterior: &Posterior,
    laplace: &Frame,
    mut reference: f64,
    other_modes: &[(Vector2<f64>, f64)],
    relative_tolerance: f64,
    cancel: &CancelToken,
) -> Result<AdaptiveResult, Cancelled> {
    // Box in the Laplace frame from 16 rays and the other local modes, widened by 25 %.
    let mut low = Vector2::repeat(f64::INFINITY);
    let mut high = Vector2::repeat(f64::NEG_INFINITY);
    if let Some(inverse) = laplace.map.try_inverse() {
        for (tau, _) in other_modes {
            let z = inverse * (tau - laplace.origin);
            if z.iter().all(|v| v.is_finite()) {
                low = low.inf(&z);
                high = high.sup(&z);
            }
        }
    }
    for k in 0..16 {
        cancel.check()?;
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
        cancel.check()?;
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
    // Box-normalised frame y ∈ [−1, 1]²: 4 × 4 initial cells, split further around each local
    // mode until the cell is no wider than twice the mode's narrowest scale (a thin far mode
    // would otherwise fall between the nodes and never be refined).
    let to_y = frame.map.try_inverse();
    let targets: Vec<(Vector2<f64>, f64)> = match to_y {
        Some(inverse) => other_modes
            .iter()
            .map(|(tau, scale)| (inverse * (tau - frame.origin), *scale))
            .filter(|(y, _)| y.iter().all(|v| v.is_finite() && v.abs() <= 1.0))
            .collect(),
        None => Vec::new(),
    };
    let mut heap = BinaryHeap::new();
    let mut done = Vec::new();
    let mut pending = Vec::new();
    let initial_half = Vector2::new(0.25, 0.25);
    for i in 0..4 {
        for j in 0..4 {
            pending.push((
                Vector2::new(-0.75 + 0.5 * i as f64, -0.75 + 0.5 * j as f64),
                initial_half,
            ));
        }
    }
    while let Some((c, half)) = pending.pop() {
        let width_m = (frame.map * Matrix2::from_diagonal(&half))
            .column_iter()
            .map(|col| col.norm())
            .fold(0.0, f64::max);
        let contains =
            |y: &Vector2<f64>| (y - c).iter().zip(half.iter()).all(|(d, h)| d.abs() <= *h);
        let split = half.x > 1e-9
            && pending.len() + heap.len() < MAX_ADAPTIVE_CELLS / 4
            && targets
                .iter()
                .any(|(y, scale)| contains(y) && width_m > 2.0 * scale);
        if split {
            let quarter = half * 0.5;
            for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
                pending.push((c + Vector2::new(sx * quarter.x, sy * quarter.y), quarter));
            }
        } else {
            cancel.check()?;
            let (cell, highest) = evaluate_cell(posterior, &frame, c, half, reference);
            heap.push(cell);
            if highest > 20.0 {
                rescale(&mut heap, &mut done, &mut reference, highest);
            }
        }
    }
    let mut converged = false;
    // Bounded: every iteration retires a cell or adds at least one, and the cell count is
    // capped; the iteration cap is a second, unconditional bound.
    for _ in 0..MAX_ADAPTIVE_ITERATIONS {
        let total = heap
            .iter()
            .chain(done.iter())
            .fold(Moments::zero(), |acc: Moments, c: &Cell| {
                acc.plus(&c.moments)
            });
        let error: f64 = heap.iter().map(|c| c.error).sum();
        if error <= relative_tolerance * total.mass && total.mass > 0.0 {
            converged = true;
            break;
        }
        if heap.len() + done.len() + 3 > MAX_ADAPTIVE_CELLS {
            break;
        }
        let Some(cell) = heap.pop() else { break };
        if !cell.error.is_finite() {
            // A NaN or infinite integrand: no split can repair it (and NaN errors would make
            // no axis qualify for splitting). Keep it; its moments make the result unusable,
            // which the caller reports as `not_converged`.
            done.push(cell);
            break;
        }
        if cell.half.x.min(cell.half.y) < 1e-12 || cell.error == 0.0 {
            done.push(cell);
            continue;
        }
        // Split across the axis that carries the error (both when comparable): cells along a
        // sharp constraint parallel to an axis become thin strips instead of many squares.
        let split_x = cell.error_x >= 0.25 * cell.error_y;
        let split_y = cell.error_y >= 0.25 * cell.error_x;
        let half = Vector2::new(
            if split_x { 0.5 } else { 1.0 } * cell.half.x,
            if split_y { 0.5 } else { 1.0 } * cell.half.y,
        );
        let xs: &[f64] = if split_x { &[-1.0, 1.0] } else { &[0.0] };
        let ys: &[f64] = if split_y { &[-1.0, 1.0] } else { &[0.0] };
        for &sx in xs {
            for &sy in ys {
                let c = cell.center + Vector2::new(sx * half.x, sy * half.y);
                cancel.check()?;
                let (child, highest) = evaluate_cell(posterior, &frame, c, half, reference);
                heap.push(child);
                if highest > 20.0 {
                    rescale(&mut heap, &mut done, &mut reference, highest);
                }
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
    Ok(AdaptiveResult {
        summary,
        mean_error_m,
        covariance_error,
        converged,
        cells,
        frame,
        reference,
    })
}

pub(super) fn rescale(
    heap: &mut BinaryHeap<Cell>,
    done: &mut [Cell],
    reference: &mut f64,
    highest: f64,
) {
    let factor = (-highest).exp();
    let cells: Vec<Cell> = std::mem::take(heap).into_vec();
    for mut cell in cells {
        cell.moments = cell.moments.scaled(factor);
        cell.error *= factor;
        cell.error_x *= factor;
        cell.error_y *= factor;
        heap.push(cell);
    }
    for cell in done.iter_mut() {
        cell.moments = cell.moments.scaled(factor);
        cell.error *= factor;
        cell.error_x *= factor;
        cell.error_y *= factor;
    }
    *reference += highest;
}

pub(super) fn outlier_expectation_cells(
    posterior: &Posterior,
    result: &AdaptiveResult,
    cancel: &CancelToken,
) -> Result<Vec<f64>, Cancelled> {
    let mut sums = vec![0.0; posterior.len()];
    let mut scratch = vec![0.0; posterior.len()];
    let mut mass = 0.0;
    for cell in &result.cells {
        if cell.moments.mass <= 0.0 {
            continue;
        }
        cancel.check()?;
        for (y, wk, _, _) in cell_points(&cell.center, &cell.half) {
            let tau = result.frame.to_tau(&y);
            let log_p = posterior.log_density_with_outliers(&tau, &mut scratch);
            let weight = wk * (log_p - result.reference).exp();
            mass += weight;
            for (sum, r) in sums.iter_mut().zip(&scratch) {
                *sum += weight * r;
            }
        }
    }
    if mass.is_nan() || mass <= 0.0 {
        return Ok(vec![0.0; posterior.len()]);
    }
    Ok(sums.iter().map(|s| (s / mass).clamp(0.0, 1.0)).collect())
}
