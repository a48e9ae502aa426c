//! Moments of a polygon circumscribing a circle, straight from its sorted normals: Ω₀ of the
//! centroid estimator when every lane has the same half-width (every line `n_i·t < w` is
//! tangent to the circle `|t| = w`, so every direction is an edge).
//!
//! With unit normals sorted by angle and `t_k = tan(α_k / 2) = (n_{k−1} × n_k) / (1 + n_{k−1}·n_k)`
//! for the gap `α_k` between consecutive normals, edge `k` touches the circle at `w n_k` and
//! runs from `w (n_k − t_k n_k^⊥)` to `w (n_k + t_{k+1} n_k^⊥)` (`n^⊥` is `n` turned by +90°).
//! So, in units of `w`:
//! - edge length `L_k = t_k + t_{k+1}` and midpoint `m_k = n_k + ½ (t_{k+1} − t_k) n_k^⊥`;
//! - area `S = Σ_k t_k` (the triangles from the centre have height 1 and base `L_k`);
//! - centroid `c = Σ_k L_k m_k / (3 S)` (triangle centroids `2 m_k / 3`, weights `L_k / 2`);
//! - `∂c/∂b_k = L_k (m_k − c) / S` for the offset `b_k` of edge `k`
//!   ([`super::ConvexPolygon::centroid_offset_jacobian`], the matrix `C/S₀` of paper eqs.
//!   18–22), scale-free.
//!
//! Nothing is materialised but the sorted normals and the `t_k`: one sort and two linear
//! passes. The sort is a counting sort on one bucket per line (linear for spread-out
//! directions), with an insertion pass, or per-bucket sorts when a bucket is crowded, to order
//! each bucket. Buffers are kept per thread between calls (up to [`KEEP_MAX`] lines), which
//! spares the page faults of fresh allocations.
//!
//! Conventions are those of [`super::sweep::circumscribed`], which builds the same polygon
//! vertex by vertex: lines whose pseudo-angle keys differ by less than [`PARALLEL_TOL`] are
//! one line (the first in key order, ties in input order, is kept), and a gap whose sine is not
//! above [`PARALLEL_TOL`] (π or more: unbounded) gives `None`, as do fewer than three
//! directions, unequal, non-positive or non-finite offsets, non-finite normals or weights, and
//! a result that is not finite or has no positive area. The caller then takes the general
//! path.

use std::cell::RefCell;

use nalgebra::Vector2;

use super::reference::PARALLEL_TOL;
use super::sweep::Line;

/// Largest line count whose buffers are kept for the next call (about 5 MB).
const KEEP_MAX: usize = 1 << 17;
/// Largest bucket that the insertion pass over the whole array may meet; above, buckets are
/// sorted one by one.
const INSERTION_BUCKET_MAX: u32 = 8;

/// One tangent line: its normal, the normal's pseudo-angle and a weight (`σ²` for the
/// estimator).
#[derive(Debug, Clone, Copy, Default)]
struct Tangent {
    key: f64,
    nx: f64,
    ny: f64,
    weight: f64,
}

/// Area, centroid and weighted centroid sensitivity of the circumscribed polygon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct TangentMoments {
    /// Area, in the square of the offsets' unit.
    pub area: f64,
    /// Centroid, in the offsets' unit.
    pub centroid: Vector2<f64>,
    /// `Σ_k weight_k |∂c/∂b_k|²` over the edges (one line per edge: the kept one's weight).
    pub weighted_sensitivity: f64,
}

/// What [`Tangents::moments`] needs beside the lines: per line, its offset (all must be
/// equal) and weight, and the bucket counts of the sort; plus the buffers of the sort.
#[derive(Debug, Default)]
pub(super) struct Tangents {
    weights: Vec<f64>,
    /// `counts[j + 1]`: lines in bucket `j` (then running bucket starts and ends).
    counts: Vec<u32>,
    sorted: Vec<Tangent>,
    /// `gaps[k]`: `t_k` of the gap before kept line `k`; `gaps[kept] = gaps[0]`.
    gaps: Vec<f64>,
    /// Lines expected (fixes the bucket of a key).
    expected: usize,
    per_key: f64,
    lowest: f64,
    highest: f64,
    /// NaN once a weight is not finite.
    check: f64,
}

impl Tangents {
    /// Empties the set for `count` lines (the bucket of a key depends on it).
    fn begin(&mut self, count: usize) {
        self.weights.clear();
        self.weights.reserve(count);
        self.counts.clear();
        self.counts.resize(count + 1, 0);
        self.expected = count;
        self.per_key = count as f64 / 4.0;
        self.lowest = f64::INFINITY;
        self.highest = f64::NEG_INFINITY;
        self.check = 0.0;
    }

    #[inline(always)]
    fn bucket(&self, key: f64) -> usize {
        // The cast saturates (NaN gives 0); keys are in [0, 4].
        ((key * self.per_key) as usize).min(self.expected.saturating_sub(1))
    }

    /// Records the next line's key, offset and weight (the line itself is passed to
    /// [`Tangents::moments`]). Written with min/max and a NaN accumulator: no branches.
    #[inline(always)]
    pub(super) fn record(&mut self, key: f64, offset: f64, weight: f64) {
        let bucket = self.bucket(key);
        if let Some(count) = self.counts.get_mut(bucket + 1) {
            *count += 1;
        }
        self.weights.push(weight);
        self.check += weight * 0.0;
        if offset < self.lowest {
            self.lowest = offset;
        }
        if offset > self.highest {
            self.highest = offset;
        }
    }

    /// The moments of the polygon circumscribing `|t| = w` tangent to `lines` (in the order
    /// recorded; `finite`: their keys and normals are finite), or `None` (module docs).
    pub(super) fn moments(&mut self, lines: &[Line], finite: bool) -> Option<TangentMoments> {
        let w = self.lowest;
        let n = lines.len();
        let usable = finite
            && self.check == 0.0
            && n == self.expected
            && n == self.weights.len()
            && (3..u32::MAX as usize).contains(&n)
            && self.highest == w
            && w > 0.0
            && w.is_finite();
        if !usable {
            return None;
        }
        self.sort(lines);
        let kept = self.merge_and_gaps()?;
        let sorted = &self.sorted[..kept];
        let gaps = &self.gaps[..=kept];
        // Edge k: from gaps[k] back to gaps[k + 1] on, in units of w.
        let edges = || {
            sorted.iter().zip(gaps.windows(2)).map(|(n, t)| {
                let half_step = 0.5 * (t[1] - t[0]);
                let midpoint = Vector2::new(n.nx - half_step * n.ny, n.ny + half_step * n.nx);
                (t[0] + t[1], midpoint, n.weight)
            })
        };
        let area: f64 = gaps[..kept].iter().sum();
        let moment: Vector2<f64> = edges().map(|(length, midpoint, _)| midpoint * length).sum();
        let centroid = moment / (3.0 * area);
        let sensitivity: f64 = edges()
            .map(|(length, midpoint, weight)| {
                weight * (length * length) * (midpoint - centroid).norm_squared()
            })
            .sum();
        let moments = TangentMoments {
            area: area * w * w,
            centroid: centroid * w,
            weighted_sensitivity: sensitivity / (area * area),
        };
        let finite = moments.area.is_finite()
            && moments.centroid.x.is_finite()
            && moments.centroid.y.is_finite()
            && moments.weighted_sensitivity.is_finite();
        (finite && moments.area > 0.0).then_some(moments)
    }

    /// Sorts the lines with their weights by key into `sorted`: a counting sort on the
    /// buckets counted by [`Tangents::record`], then each bucket in order (ties keep input
    /// order).
    fn sort(&mut self, lines: &[Line]) {
        let n = lines.len();
        let mut largest = 0;
        let mut start = 0;
        for count in &mut self.counts[1..] {
            largest = largest.max(*count);
            start += *count;
            *count = start;
        }
        // Now counts[j] is the start of bucket j. Every element is overwritten below, and
        // `resize` writes only new ones.
        self.sorted.truncate(n);
        self.sorted.resize(n, Tangent::default());
        for (line, &weight) in lines.iter().zip(&self.weights) {
            let bucket = self.bucket(line.key);
            let slot = &mut self.counts[bucket];
            self.sorted[*slot as usize] = Tangent {
                key: line.key,
                nx: line.nx,
                ny: line.ny,
                weight,
            };
            *slot += 1;
        }
        if largest <= INSERTION_BUCKET_MAX {
            // Every line is fewer than INSERTION_BUCKET_MAX places from its place.
            insertion_sort(&mut self.sorted);
            return;
        }
        // Now counts[j] is the end of bucket j.
        let mut start = 0usize;
        for &end in &self.counts[..n] {
            let end = end as usize;
            let bucket = &mut self.sorted[start..end];
            if bucket.len() > INSERTION_BUCKET_MAX as usize {
                bucket.sort_by(|a, b| a.key.total_cmp(&b.key));
            } else {
                insertion_sort(bucket);
            }
            start = end;
        }
    }

    /// Keeps the first of each run of keys within [`PARALLEL_TOL`] (also across the wrap from
    /// 4 to 0) at the front of `sorted`, with the `t_k` of the gaps between them in `gaps`;
    /// returns how many are kept. `None` for fewer than three, or a gap whose sine is not above
    /// [`PARALLEL_TOL`] (π or more: unbounded; false for NaN).
    fn merge_and_gaps(&mut self) -> Option<usize> {
        let gap = |a: &Tangent, b: &Tangent| {
            let cross = a.nx * b.ny - a.ny * b.nx;
            (cross > PARALLEL_TOL).then(|| cross / (1.0 + a.nx * b.nx + a.ny * b.ny))
        };
        let sorted = &mut self.sorted;
        self.gaps.clear();
        // gaps[0], the wrap, is set at the end.
        self.gaps.push(0.0);
        let mut kept = 1;
        for read in 1..sorted.len() {
            let (last, line) = (sorted[kept - 1], sorted[read]);
            if line.key - last.key < PARALLEL_TOL {
                continue;
            }
            self.gaps.push(gap(&last, &line)?);
            sorted[kept] = line;
            kept += 1;
        }
        while kept > 1 && sorted[0].key + 4.0 - sorted[kept - 1].key < PARALLEL_TOL {
            kept -= 1;
            self.gaps.pop();
        }
        if kept < 3 {
            return None;
        }
        let wrap = gap(&sorted[kept - 1], &sorted[0])?;
        self.gaps[0] = wrap;
        self.gaps.push(wrap);
        Some(kept)
    }

    /// Drops buffers above [`KEEP_MAX`] lines.
    fn trim(&mut self) {
        if self.sorted.capacity() > KEEP_MAX {
            *self = Self::default();
        }
    }
}

/// Stable insertion sort by key.
fn insertion_sort(lines: &mut [Tangent]) {
    for i in 1..lines.len() {
        let line = lines[i];
        let mut j = i;
        while j > 0 && lines[j - 1].key > line.key {
            lines[j] = lines[j - 1];
            j -= 1;
        }
        lines[j] = line;
    }
}

/// Runs `f` with this thread's [`Tangents`] buffers emptied for `count` lines (fresh buffers
/// if they are in use).
pub(super) fn with_tangents<R>(count: usize, f: impl FnOnce(&mut Tangents) -> R) -> R {
    thread_local! {
        static TANGENTS: RefCell<Tangents> = RefCell::new(Tangents::default());
    }
    let run = |tangents: &mut Tangents| {
        tangents.begin(count);
        let result = f(tangents);
        tangents.trim();
        result
    };
    TANGENTS.with(|cell| match cell.try_borrow_mut() {
        Ok(mut tangents) => run(&mut tangents),
        Err(_) => run(&mut Tangents::default()),
    })
}
