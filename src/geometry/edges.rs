//! The edge pass of [`super::tangent`]: the moments of the polygon circumscribing the unit
//! circle, from its edge normals in key order, as running sums (formulas in that module's
//! docs). [`EdgeWalk`] takes the sorted lines in consecutive slices: the sort's output in
//! one slice, or region by region while each is in the L1 cache (`super::regions`).

use super::reference::PARALLEL_TOL;
use super::tangent::Tangent;

/// Running sums over the edges, in units of the offset `w` (module docs), as plain scalars
/// (the hot loop keeps them in registers; no arrays, which the compiler would pack into
/// vector registers and shuffle).
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct EdgeSums {
    /// `Σ t_k`: the area.
    pub(super) area: f64,
    /// `Σ L_k m_k`.
    pub(super) moment_x: f64,
    pub(super) moment_y: f64,
    /// `Σ ω_k L_k²`, `Σ ω_k L_k² m_k` and `Σ ω_k L_k² |m_k|²` (weights `ω_k`), for
    /// `Σ ω_k L_k² |m_k − c|²` without a second pass.
    pub(super) s0: f64,
    pub(super) s1_x: f64,
    pub(super) s1_y: f64,
    pub(super) s2: f64,
}

impl EdgeSums {
    /// Adds edge `n` with the gap `back` before it and `on` after it.
    #[inline(always)]
    fn add(&mut self, nx: f64, ny: f64, weight: f64, back: f64, on: f64) {
        let length = back + on;
        let half_step = 0.5 * (on - back);
        let (mx, my) = (nx - half_step * ny, ny + half_step * nx);
        let weighted = weight * length * length;
        self.moment_x += mx * length;
        self.moment_y += my * length;
        self.s0 += weighted;
        self.s1_x += mx * weighted;
        self.s1_y += my * weighted;
        self.s2 += weighted * (mx * mx + my * my);
    }

    /// The weighted sums times `weight` (the common weight, left out of the pass).
    pub(super) fn weighted(self, weight: f64) -> Self {
        Self {
            s0: self.s0 * weight,
            s1_x: self.s1_x * weight,
            s1_y: self.s1_y * weight,
            s2: self.s2 * weight,
            ..self
        }
    }
}

/// `t = tan(α/2)` of the gap `α` from `a` to `b`, or `None` when its sine is not above
/// [`PARALLEL_TOL`] (a gap of π − [`PARALLEL_TOL`] or more: unbounded; false for NaN).
#[inline(always)]
fn gap(a: &Tangent, b: &Tangent) -> Option<f64> {
    let cross = a.nx * b.ny - a.ny * b.nx;
    (cross > PARALLEL_TOL).then(|| cross / (1.0 + a.nx * b.nx + a.ny * b.ny))
}

/// The edge pass as a state machine over consecutive slices of the sorted lines
/// ([`EdgeWalk::feed`], then [`EdgeWalk::finish`]). The first of each run of keys within
/// [`PARALLEL_TOL`] (also across the wrap from 4 to 0: the lines at the end within
/// [`PARALLEL_TOL`] of the first line's key plus 4 are dropped) is an edge, and the gaps
/// between edges give the sums. `None` for fewer than three edges or a gap of π or more
/// (see [`gap`]). Each edge's weight is read when the edge is found, so that a slice's
/// weights need not outlive its [`EdgeWalk::feed`].
#[derive(Debug, Default)]
pub(super) struct EdgeWalk {
    /// The first line and its weight, once one was fed.
    first: Option<(Tangent, f64)>,
    /// The gap after the first edge, once the second edge was found.
    first_on: Option<f64>,
    /// The last edge found (normal, key, weight) and the gap before it.
    last: Tangent,
    last_weight: f64,
    back: f64,
    /// Edges found.
    edges: usize,
    /// False once a gap was π or more (or a gap before the second edge was: `failed`).
    bounded: bool,
    failed: bool,
    sums: EdgeSums,
}

impl EdgeWalk {
    /// Feeds the next lines in key order; `base` is the position of `lines[0]` among all the
    /// lines (for `weight`, the weight of the line at a position).
    ///
    /// The loop is plain and indexed over scalars: the gap test is accumulated (`bounded`)
    /// instead of leaving the loop, and the first two edges are found before it, so that its
    /// body has one rarely taken branch (parallel lines).
    pub(super) fn feed(&mut self, lines: &[Tangent], base: usize, weight: &impl Fn(usize) -> f64) {
        if self.failed {
            return;
        }
        let mut from = 0;
        let first = match self.first {
            Some((first, _)) => first,
            None => {
                let Some(&first) = lines.first() else {
                    return;
                };
                self.first = Some((first, weight(base)));
                (self.bounded, self.edges, from) = (true, 1, 1);
                first
            }
        };
        // Lines that wrap onto the first are dropped: a suffix of all the lines (the keys
        // increase), so of each slice.
        let mut end = lines.len();
        while end > from && first.key + 4.0 - lines[end - 1].key < PARALLEL_TOL {
            end -= 1;
        }
        let lines = &lines[..end];
        if self.first_on.is_none() {
            // The second edge: the first line not parallel to the first.
            while from < end && lines[from].key - first.key < PARALLEL_TOL {
                from += 1;
            }
            let Some(&second) = lines.get(from) else {
                return;
            };
            let Some(on) = gap(&first, &second) else {
                self.failed = true;
                return;
            };
            self.first_on = Some(on);
            self.sums.area = on;
            (self.last, self.last_weight, self.back, self.edges) =
                (second, weight(base + from), on, 2);
            from += 1;
        }
        // Locals, so that they stay in registers through the loop.
        let mut sums = self.sums;
        let (mut last_x, mut last_y, mut last_key, mut last_weight) =
            (self.last.nx, self.last.ny, self.last.key, self.last_weight);
        let (mut back, mut bounded, mut edges) = (self.back, self.bounded, self.edges);
        for (&line, at) in lines[from..].iter().zip(from..) {
            if line.key - last_key < PARALLEL_TOL {
                continue;
            }
            let cross = last_x * line.ny - last_y * line.nx;
            // False for NaN too, as in `gap`.
            bounded &= cross > PARALLEL_TOL;
            let on = cross / (1.0 + last_x * line.nx + last_y * line.ny);
            sums.area += on;
            sums.add(last_x, last_y, last_weight, back, on);
            back = on;
            (last_x, last_y, last_key, last_weight) =
                (line.nx, line.ny, line.key, weight(base + at));
            edges += 1;
        }
        self.sums = sums;
        self.last = Tangent {
            key: last_key,
            nx: last_x,
            ny: last_y,
        };
        (self.last_weight, self.back, self.bounded, self.edges) =
            (last_weight, back, bounded, edges);
    }

    /// The sums over all the lines fed, or `None`.
    pub(super) fn finish(self) -> Option<EdgeSums> {
        let (Some((first, first_weight)), Some(first_on)) = (self.first, self.first_on) else {
            return None;
        };
        if self.failed || !self.bounded || self.edges < 3 {
            return None;
        }
        let mut sums = self.sums;
        let last = self.last;
        let wrap = gap(&last, &first)?;
        sums.area += wrap;
        sums.add(last.nx, last.ny, self.last_weight, self.back, wrap);
        sums.add(first.nx, first.ny, first_weight, wrap, first_on);
        Some(sums)
    }
}
