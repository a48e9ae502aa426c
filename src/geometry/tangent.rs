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
//! The weighted sensitivity `Σ ω_k |∂c/∂b_k|² = Σ ω_k L_k² |m_k − c|² / S²` is expanded as
//! `(Σ ω L² |m|² − 2 c·Σ ω L² m + |c|² Σ ω L²) / S²`, so that one pass gives everything;
//! it is used only when it is at least [`EXPANSION_MIN`] of the terms it comes from (rounding
//! then stays below 1e-12 relative; c lies inside the polygon, so this holds unless the
//! polygon is extremely elongated), else `None`.
//!
//! Nothing is materialised but the sorted normals (no vertices, no tags): one sort and one
//! linear pass. From [`REGION_MIN`] lines on, when the streaming pass puts the lines (a
//! [`Sink`]), the sort is by regions of keys (`super::regions`), each sorted and walked in
//! the L1 cache. Otherwise the sort is a counting sort on one bucket per line (linear for spread-out
//! directions) of 24-byte records, with an insertion pass, or per-bucket sorts when a bucket
//! is crowded, to order each bucket; the weights travel alongside only when they differ.
//! Buffers are kept per thread between calls (up to [`KEEP_MAX`] lines), which spares the
//! page faults of fresh allocations. The bucket counts are taken while the caller builds its
//! lines ([`Tangents::record`], or a [`Sink`], which also keeps the key and normal
//! when the caller stores no line of its own), so the lines are read once, by the scatter.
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

use super::edges::{EdgeSums, EdgeWalk};
use super::regions::{Kept, Regions, Writer, REGION_MIN};
use super::sweep::Line;

/// Largest line count whose buffers are kept for the next call (about 5 MB).
const KEEP_MAX: usize = 1 << 17;
/// Two buckets per line from [`WIDE_MIN`] lines while that makes at most this many (256 kB
/// of counts): half as many
/// lines share a bucket with an earlier one, so the insertion pass moves half as many, at
/// the cost of a prefix pass twice as long. Beyond, the counts' share of the L2 cache costs
/// more than that saves (65 536 lines: 4 % slower with 2 buckets per line, 16 384: 4 %
/// faster; `benches/centroid_scipy` timings).
const WIDE_BUCKETS_MAX: usize = 1 << 16;
/// Below this many lines one bucket per line (at 4 096 two were 4 % slower in
/// `benches/estimate`, where everything stays in the L1 and L2 caches).
const WIDE_MIN: usize = 8192;
/// Largest bucket that the insertion pass over the whole array may meet; above, buckets are
/// sorted one by one.
pub(super) const INSERTION_BUCKET_MAX: u32 = 32;

/// One tangent line: its normal and the normal's pseudo-angle.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Tangent {
    pub(super) key: f64,
    pub(super) nx: f64,
    pub(super) ny: f64,
}

/// A line as the sort reads it: its key and normal.
pub(super) trait Normal {
    fn tangent(&self) -> Tangent;
}

impl Normal for Line {
    #[inline(always)]
    fn tangent(&self) -> Tangent {
        Tangent {
            key: self.key,
            nx: self.nx,
            ny: self.ny,
        }
    }
}

impl Normal for Tangent {
    #[inline(always)]
    fn tangent(&self) -> Tangent {
        *self
    }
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

/// What [`Tangents::moments`] needs beside the lines: the bucket counts of the sort and the
/// range of the offsets (all must be equal) and weights; plus the buffers of the sort.
#[derive(Debug, Default)]
pub(super) struct Tangents {
    /// `counts[j + 1]`: lines in bucket `j` (then running bucket starts and ends).
    counts: Vec<u32>,
    /// The lines in input order, when put with [`Tangents::keeper`] (the caller
    /// then keeps no line of its own for them).
    input: Vec<Tangent>,
    sorted: Vec<Tangent>,
    /// The weights in the order of `sorted`, when they differ (else empty).
    weights: Vec<f64>,
    /// Lines expected (fixes the bucket of a key).
    expected: usize,
    per_key: f64,
    last_bucket: u32,
    recorded: Recorded,
    /// The lines went to `regions` (from [`REGION_MIN`] on, see [`Tangents::writer`]).
    regions: Regions,
    in_regions: bool,
}

/// Whether the offsets and the weights' square roots (σ for a weight σ²) recorded are each
/// all the same: the OR and AND of their bits (equal when every value is the same; integer operations, which leave the
/// floating-point registers to the loop). A plain copy (the streaming loop keeps it in
/// registers: [`Tangents::recorded`], [`Tangents::set_recorded`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct Recorded {
    offset_or: u64,
    offset_and: u64,
    weight_or: u64,
    weight_and: u64,
    /// `Σ (offset + weight) · 0`: 0 while both are finite, NaN after.
    check: f64,
}

impl Default for Recorded {
    fn default() -> Self {
        Self {
            offset_or: 0,
            offset_and: u64::MAX,
            weight_or: 0,
            weight_and: u64::MAX,
            check: 0.0,
        }
    }
}

impl Recorded {
    /// Counts one line's offset and the square root `root` of its weight (σ for the weight
    /// σ²: the caller need not square it). No branches.
    #[inline(always)]
    pub(super) fn add(&mut self, offset: f64, root: f64) {
        self.check += (offset + root) * 0.0;
        let (offset, weight) = (offset.to_bits(), root.to_bits());
        self.offset_or |= offset;
        self.offset_and &= offset;
        self.weight_or |= weight;
        self.weight_and &= weight;
    }

    /// The offset, when all are the same (bit for bit).
    fn common_offset(&self) -> Option<f64> {
        (self.offset_or == self.offset_and).then(|| f64::from_bits(self.offset_and))
    }

    /// [`Recorded::add`] without the finiteness test (the caller tests `offset` and `root`
    /// itself).
    #[inline(always)]
    pub(super) fn add_values(&mut self, offset: f64, root: f64) {
        let (offset, weight) = (offset.to_bits(), root.to_bits());
        self.offset_or |= offset;
        self.offset_and &= offset;
        self.weight_or |= weight;
        self.weight_and &= weight;
    }

    /// The weight (the square of the root recorded), when all roots are the same (bit for
    /// bit).
    fn common_weight(&self) -> Option<f64> {
        (self.weight_or == self.weight_and).then(|| f64::from_bits(self.weight_and).powi(2))
    }
}

/// The bucket of a key in [0, 4]: `key · N / 4` rounded to the nearest integer (any
/// monotone map works; `per_key = N / 4`), at most `last_bucket = N − 1`. Rounding by adding
/// 2⁵² and reading the low bits costs three instructions where a saturating float-to-integer
/// cast costs about eight; exact for `N ≤ 2³¹`. Other values (NaN) land in some bucket.
#[inline(always)]
pub(super) fn bucket_of(key: f64, per_key: f64, last_bucket: u32) -> usize {
    const ROUND: f64 = 4_503_599_627_370_496.0; // 2^52
    ((key * per_key + ROUND).to_bits() as u32).min(last_bucket) as usize
}

/// Where the streaming pass puts each line's key, normal and σ: [`Keeper`] (the lines in
/// input order, with the bucket counts) or, from [`REGION_MIN`] lines on, the regions
/// ([`Writer`]). Compiled once per kind into the pass, whose locals stay in registers.
pub(super) trait Sink {
    /// Puts line `i` (`0 ≤ i <` the count announced to [`with_tangents`]).
    fn put(&mut self, i: usize, tangent: Tangent, sigma: f64);
}

/// [`Tangents`]' bucket counts and input slots ([`Tangents::keeper`]), as locals: line `i`
/// goes to slot `i`, so there is no length to keep up to date, as a push would.
pub(super) struct Keeper<'a> {
    counts: &'a mut [u32],
    input: &'a mut [Tangent],
    per_key: f64,
    last_bucket: u32,
}

impl Sink for Keeper<'_> {
    #[inline(always)]
    fn put(&mut self, i: usize, tangent: Tangent, _sigma: f64) {
        let bucket = bucket_of(tangent.key, self.per_key, self.last_bucket);
        if let Some(count) = self.counts.get_mut(bucket + 1) {
            *count += 1;
        }
        if let Some(slot) = self.input.get_mut(i) {
            *slot = tangent;
        }
    }
}

impl Sink for Writer<'_> {
    #[inline(always)]
    fn put(&mut self, _i: usize, tangent: Tangent, sigma: f64) {
        self.push(Kept { tangent, sigma });
    }
}

/// `Σ ω_k L_k² |m_k − c|²` is taken from the expanded sums only when it is at least this
/// fraction of the terms it is computed from (so rounding stays below 1e-12 relative); else
/// the general path decides.
const EXPANSION_MIN: f64 = 1e-4;

impl Tangents {
    /// Empties the set for `count` lines (the bucket of a key depends on it).
    fn begin(&mut self, count: usize) {
        let buckets = if (WIDE_MIN..=WIDE_BUCKETS_MAX / 2).contains(&count) {
            2 * count
        } else {
            count
        };
        self.counts.clear();
        self.counts.resize(buckets + 1, 0);
        self.expected = count;
        self.per_key = buckets as f64 / 4.0;
        self.last_bucket = buckets.saturating_sub(1).min(i32::MAX as usize) as u32;
        self.recorded = Recorded::default();
        self.in_regions = false;
    }

    /// The bucket of a key ([`bucket_of`]).
    #[inline(always)]
    fn bucket(&self, key: f64) -> usize {
        bucket_of(key, self.per_key, self.last_bucket)
    }

    /// Records the next line's key, offset and weight's square root (the line itself is
    /// passed to [`Tangents::moments`]). Nothing is stored per line.
    #[inline(always)]
    pub(super) fn record(&mut self, key: f64, offset: f64, root: f64) {
        self.count(key);
        self.recorded.add(offset, root);
    }

    /// Counts the next line's key in its bucket.
    #[inline(always)]
    fn count(&mut self, key: f64) {
        let bucket = self.bucket(key);
        if let Some(count) = self.counts.get_mut(bucket + 1) {
            *count += 1;
        }
    }

    /// Whether the lines announced go to the regions ([`Tangents::writer`]) rather than to
    /// [`Tangents::keeper`].
    pub(super) fn by_regions(&self) -> bool {
        self.expected >= REGION_MIN
    }

    /// The regions' writer, for [`REGION_MIN`] lines or more ([`Tangents::by_regions`]).
    pub(super) fn writer(&mut self) -> Writer<'_> {
        self.regions.begin(self.expected);
        self.in_regions = true;
        self.regions.writer()
    }

    /// The bucket counts and the input slots of the `count` lines announced to
    /// [`with_tangents`]. The slots are overwritten by the caller; their content from
    /// earlier calls is never read.
    pub(super) fn keeper(&mut self) -> Keeper<'_> {
        let count = self.expected;
        if self.input.len() < count {
            self.input.resize(count, Tangent::default());
        }
        Keeper {
            counts: &mut self.counts[..],
            input: &mut self.input[..count],
            per_key: self.per_key,
            last_bucket: self.last_bucket,
        }
    }

    /// The offsets' and weights' range so far.
    pub(super) fn recorded(&self) -> Recorded {
        self.recorded
    }

    /// Replaces the offsets' and weights' range (by the copy updated from
    /// [`Tangents::recorded`]).
    pub(super) fn set_recorded(&mut self, recorded: Recorded) {
        self.recorded = recorded;
    }

    /// [`Tangents::moments`] of the lines put by the streaming pass ([`Sink`]).
    pub(super) fn recorded_moments(
        &mut self,
        finite: bool,
        weight: impl Fn(usize) -> f64,
    ) -> Option<TangentMoments> {
        if self.in_regions {
            let (n, w) = (self.expected, self.usable_offset(self.expected, finite)?);
            let sums = match self.recorded.common_weight() {
                Some(common) => self.regions.edge_sums(false, n)?.weighted(common),
                None => self.regions.edge_sums(true, n)?,
            };
            return moments_of_sums(sums, w);
        }
        let mut input = std::mem::take(&mut self.input);
        input.truncate(self.expected);
        let moments = self.moments(&input, finite, weight);
        self.input = input;
        moments
    }

    /// The moments of the polygon circumscribing `|t| = w` tangent to `lines` (in the order
    /// recorded; `finite`: their keys and normals are finite), or `None` (module docs).
    /// `weight(i)` is the weight of line `i` (called only when the weights differ).
    pub(super) fn moments<L: Normal>(
        &mut self,
        lines: &[L],
        finite: bool,
        weight: impl Fn(usize) -> f64,
    ) -> Option<TangentMoments> {
        let w = self.usable_offset(lines.len(), finite)?;
        let common = self.recorded.common_weight();
        self.sort(lines, common.is_none().then_some(weight));
        let sums = match common {
            // A weight of 1 folds away in the pass; the common weight is applied once.
            Some(common) => self.edge_sums(|_| 1.0)?.weighted(common),
            None => self.edge_sums(|k| self.weights[k])?,
        };
        moments_of_sums(sums, w)
    }

    /// The common offset of the `n` lines recorded, when [`Tangents::moments`] can take
    /// them (`finite`: their keys and normals are finite; see the module docs).
    fn usable_offset(&self, n: usize, finite: bool) -> Option<f64> {
        let recorded = self.recorded;
        let w = recorded.common_offset()?;
        let usable = finite
            && n == self.expected
            && (3..i32::MAX as usize).contains(&n)
            && w > 0.0
            && w.is_finite()
            && recorded.check == 0.0;
        usable.then_some(w)
    }

    /// Sorts the lines with their weights by key into `sorted`: a counting sort on the
    /// buckets counted by [`Tangents::record`], then each bucket in order (ties keep input
    /// order).
    fn sort<L: Normal>(&mut self, lines: &[L], weight: Option<impl Fn(usize) -> f64>) {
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
        self.weights.clear();
        if weight.is_some() {
            self.weights.resize(n, 0.0);
        }
        for (i, line) in lines.iter().enumerate() {
            let tangent = line.tangent();
            let bucket = self.bucket(tangent.key);
            let slot = &mut self.counts[bucket];
            let at = *slot as usize;
            *slot += 1;
            self.sorted[at] = tangent;
            if let Some(weight) = &weight {
                self.weights[at] = weight(i);
            }
        }
        let weighted = weight.is_some();
        if largest <= INSERTION_BUCKET_MAX {
            // Every line is fewer than INSERTION_BUCKET_MAX places from its place.
            if weighted {
                insertion_sort(&mut self.sorted, Some(&mut self.weights[..]));
            } else {
                insertion_sort_keys(&mut self.sorted);
            }
            return;
        }
        // Now counts[j] is the end of bucket j.
        let mut start = 0usize;
        for &end in &self.counts[..self.counts.len() - 1] {
            let end = end as usize;
            let bucket = &mut self.sorted[start..end];
            let weights = weighted.then(|| &mut self.weights[start..end]);
            if bucket.len() <= INSERTION_BUCKET_MAX as usize {
                insertion_sort(bucket, weights);
            } else if let Some(weights) = weights {
                let mut pairs: Vec<(Tangent, f64)> = bucket
                    .iter()
                    .copied()
                    .zip(weights.iter().copied())
                    .collect();
                pairs.sort_by(|a, b| a.0.key.total_cmp(&b.0.key));
                for ((line, weight), (to_line, to_weight)) in pairs
                    .into_iter()
                    .zip(bucket.iter_mut().zip(weights.iter_mut()))
                {
                    (*to_line, *to_weight) = (line, weight);
                }
            } else {
                bucket.sort_by(|a, b| a.key.total_cmp(&b.key));
            }
            start = end;
        }
    }

    /// The edge pass ([`EdgeWalk`]) over all the sorted lines.
    fn edge_sums(&self, weight: impl Fn(usize) -> f64) -> Option<EdgeSums> {
        let mut walk = EdgeWalk::default();
        walk.feed(&self.sorted, 0, &weight);
        walk.finish()
    }

    /// Drops buffers above [`KEEP_MAX`] lines.
    fn trim(&mut self) {
        let lines = self.sorted.capacity().max(self.input.capacity());
        // The regions' pool holds about 1/8 more than the lines (one block per region).
        if lines > KEEP_MAX || self.regions.capacity() > KEEP_MAX + KEEP_MAX / 4 {
            *self = Self::default();
        }
    }
}

/// The moments from the edge sums of the circumscribed polygon in units of the offset `w`
/// (module docs), or `None`.
fn moments_of_sums(sums: EdgeSums, w: f64) -> Option<TangentMoments> {
    let centroid = Vector2::new(sums.moment_x, sums.moment_y) / (3.0 * sums.area);
    let s1 = Vector2::new(sums.s1_x, sums.s1_y);
    // Σ ω L² |m − c|², expanded.
    let terms = sums.s2 + 2.0 * centroid.dot(&s1).abs() + centroid.norm_squared() * sums.s0;
    let sensitivity = sums.s2 - 2.0 * centroid.dot(&s1) + centroid.norm_squared() * sums.s0;
    if !(sensitivity >= EXPANSION_MIN * terms) {
        return None;
    }
    let moments = TangentMoments {
        area: sums.area * w * w,
        centroid: centroid * w,
        weighted_sensitivity: sensitivity / (sums.area * sums.area),
    };
    let finite = moments.area.is_finite()
        && moments.centroid.x.is_finite()
        && moments.centroid.y.is_finite()
        && moments.weighted_sensitivity.is_finite();
    (finite && moments.area > 0.0).then_some(moments)
}

/// Stable insertion sort by key, moving `weights` (same length) alongside if given. Lines
/// already in place are not written.
pub(super) fn insertion_sort(lines: &mut [Tangent], mut weights: Option<&mut [f64]>) {
    for i in 1..lines.len() {
        let line = lines[i];
        if !(lines[i - 1].key > line.key) {
            continue;
        }
        let weight = weights.as_deref().map(|w| w[i]);
        let mut j = i;
        while j > 0 && lines[j - 1].key > line.key {
            lines[j] = lines[j - 1];
            if let Some(w) = weights.as_deref_mut() {
                w[j] = w[j - 1];
            }
            j -= 1;
        }
        lines[j] = line;
        if let (Some(w), Some(weight)) = (weights.as_deref_mut(), weight) {
            w[j] = weight;
        }
    }
}

/// [`insertion_sort`] without weights, with the largest key so far in a register: a line not
/// below it (most lines: each is fewer than [`INSERTION_BUCKET_MAX`] places from its place)
/// costs one load and one comparison.
pub(super) fn insertion_sort_keys(lines: &mut [Tangent]) {
    let Some(first) = lines.first() else {
        return;
    };
    let mut largest = first.key;
    for i in 1..lines.len() {
        let key = lines[i].key;
        if !(largest > key) {
            largest = key;
            continue;
        }
        // `lines[i − 1]` holds the largest key so far, which stays the largest.
        let line = lines[i];
        let mut j = i;
        while j > 0 && lines[j - 1].key > key {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The moments of lines with these normal angles (radians), offsets and weights (given as
    /// their square roots to `record`).
    fn moments_of(lines: &[(f64, f64, f64)]) -> Option<TangentMoments> {
        with_tangents(lines.len(), |tangents| {
            let built: Vec<Line> = lines
                .iter()
                .enumerate()
                .map(|(i, &(angle, offset, weight))| {
                    let line = Line::new(angle.cos(), angle.sin(), offset, i);
                    tangents.record(line.key, offset, weight.sqrt());
                    line
                })
                .collect();
            tangents.moments(&built, true, |i| lines[i].2)
        })
    }

    /// The square |x|, |y| < w: area 4w², centroid 0; each edge has L = 2w, m = w n, so
    /// ∂c/∂b_k = 2w · w n_k / (4w²) = n_k / 2 and Σ ω_k |∂c/∂b_k|² = Σ ω_k / 4.
    #[test]
    fn a_square_has_its_closed_form() {
        let quarter = std::f64::consts::FRAC_PI_2;
        for (w, weights) in [(1.0, [1.0; 4]), (3.0, [1.0, 4.0, 9.0, 16.0])] {
            let lines: Vec<(f64, f64, f64)> = (0..4)
                .map(|k| (quarter * k as f64 + 0.3, w, weights[k]))
                .collect();
            let m = moments_of(&lines).expect("bounded");
            assert!((m.area - 4.0 * w * w).abs() < 1e-12 * w * w);
            assert!(m.centroid.norm() < 1e-12 * w);
            let expected = weights.iter().sum::<f64>() / 4.0;
            assert!((m.weighted_sensitivity - expected).abs() < 1e-12 * expected);
        }
    }

    #[test]
    fn degenerate_sets_are_declined() {
        let third = 2.0 * std::f64::consts::PI / 3.0;
        let triangle = |offset: [f64; 3], weight: [f64; 3]| -> Vec<(f64, f64, f64)> {
            (0..3)
                .map(|k| (third * k as f64, offset[k], weight[k]))
                .collect()
        };
        assert!(moments_of(&triangle([1.0; 3], [1.0; 3])).is_some());
        // Unequal offsets, non-positive or non-finite offsets, non-finite weights.
        assert!(moments_of(&triangle([1.0, 1.0, 2.0], [1.0; 3])).is_none());
        assert!(moments_of(&triangle([0.0; 3], [1.0; 3])).is_none());
        assert!(moments_of(&triangle([f64::INFINITY; 3], [1.0; 3])).is_none());
        assert!(moments_of(&triangle([1.0; 3], [1.0, f64::NAN, 2.0])).is_none());
        assert!(moments_of(&triangle([1.0; 3], [f64::INFINITY, 1.0, 1.0])).is_none());
        // Normals in a half-circle (a gap of π or more): unbounded.
        let half: Vec<(f64, f64, f64)> = [0.0, 1.0, 3.0].iter().map(|&a| (a, 1.0, 1.0)).collect();
        assert!(moments_of(&half).is_none());
        // Fewer than three distinct directions.
        let two: Vec<(f64, f64, f64)> = [0.0, 0.0, 3.0].iter().map(|&a| (a, 1.0, 1.0)).collect();
        assert!(moments_of(&two).is_none());
    }

    /// The unweighted insertion pass against a stable comparison sort, on keys quantised so
    /// that ties are common, each line fewer than `INSERTION_BUCKET_MAX` places from its
    /// place (as after the counting scatter), including the empty and one-line cases.
    #[test]
    fn the_insertion_pass_is_a_stable_sort() {
        use rand::{Rng, SeedableRng};
        use rand_chacha::ChaCha8Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in [0usize, 1, 2, 3, 9, 100, 5_000] {
            for levels in [2.0f64, 50.0, 1e6] {
                // Sorted, then shuffled within blocks of at most INSERTION_BUCKET_MAX.
                let mut keys: Vec<f64> = (0..n)
                    .map(|_| (rng.random_range(0.0..4.0) * levels).floor() / levels)
                    .collect();
                keys.sort_by(f64::total_cmp);
                let mut lines: Vec<Tangent> = keys
                    .iter()
                    .enumerate()
                    .map(|(i, &key)| Tangent {
                        key,
                        nx: i as f64,
                        ny: 0.0,
                    })
                    .collect();
                // Blocks from position 17 on (and the first 17), so that blocks do not all
                // start at multiples of INSERTION_BUCKET_MAX.
                let (head, tail) = lines.split_at_mut(n.min(17));
                let blocks =
                    std::iter::once(head).chain(tail.chunks_mut(INSERTION_BUCKET_MAX as usize));
                for block in blocks {
                    for i in (1..block.len()).rev() {
                        block.swap(i, rng.random_range(0..=i));
                    }
                }
                let mut expected = lines.clone();
                expected.sort_by(|a, b| a.key.total_cmp(&b.key));
                insertion_sort_keys(&mut lines);
                let order = |l: &[Tangent]| l.iter().map(|t| (t.key, t.nx)).collect::<Vec<_>>();
                assert_eq!(
                    order(&lines),
                    order(&expected),
                    "n = {n}, levels = {levels}"
                );
            }
        }
    }
}
