//! The sort and sweep of the fast half-plane intersection ([`super::intersect_half_planes`]):
//! lines keyed by a pseudo-angle (no `atan2`), sorted by a bucket sort that is linear for
//! spread-out directions, and the deque sweep with each vertex computed once.
//!
//! Conventions are those of [`super::reference`]: offsets divided by their largest magnitude,
//! a bounding box of half-width [`BOX_HALF_WIDTH`], the same tolerances. The differences are
//! at the 1e-14 level: "outside" is tested against `OUTSIDE_TOL · (1 + |p|₁)` (L1 norm of the
//! vertex, no square root) instead of `(1 + |p|₂)`, at most √2 larger, and so is the perimeter
//! in the zero-area rule; parallel lines are merged when their keys (not angles) differ by less
//! than [`PARALLEL_TOL`], i.e. within 1 to 2 × [`PARALLEL_TOL`] radians.

use nalgebra::Vector2;

use super::reference::{BOX_HALF_WIDTHS, OUTSIDE_TOL, PARALLEL_TOL, ZERO_AREA_ULPS};

/// Offsets above this (normalised units) are the bounding box's: data offsets are at most 1.
const BOX_OFFSET_MIN: f64 = 2.0;
/// Half-width of the bounding box, normalised units (the reference's first box).
pub(super) const BOX_HALF_WIDTH: f64 = BOX_HALF_WIDTHS[0];
/// Up to this many lines, the standard library's pattern-defeating quicksort; above, buckets.
const SMALL_SORT: usize = 256;

/// A boundary line `{t : n·t = b}` of the half-plane `n·t < b`, with its sort key.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Line {
    /// [`pseudo_angle`] of the normal, in [0, 4].
    pub key: f64,
    pub nx: f64,
    pub ny: f64,
    /// Offset divided by the largest |offset| of the input.
    pub b: f64,
    /// The half-plane's tag (arbitrary for the bounding box, recognised by its offset).
    pub tag: usize,
}

/// A monotone stand-in for the angle of `(x, y)` (the "diamond angle"): with
/// `t = y / (|x| + |y|)`, `1 + t` for `x ≥ 0` and `3 − t` for `x < 0`. It runs from 0 at
/// `(0, −1)` through 1 at `(1, 0)`, 2 at `(0, 1)` and 3 at `(−1, 0)` to 4 at `(0, −1)` again,
/// with `dkey/dθ` between ½ and 1, so a key difference below [`PARALLEL_TOL`] means directions
/// within 2·[`PARALLEL_TOL`] radians. One division, no `atan2`.
#[inline(always)]
pub(super) fn pseudo_angle(x: f64, y: f64) -> f64 {
    let t = y / (x.abs() + y.abs());
    if x < 0.0 {
        3.0 - t
    } else {
        1.0 + t
    }
}

/// The unit direction whose [`pseudo_angle`] is `key` (0 ≤ key ≤ 4).
pub(super) fn direction_of_key(key: f64) -> Vector2<f64> {
    let (x, y) = if key <= 2.0 {
        let t = key - 1.0;
        (1.0 - t.abs(), t)
    } else {
        let t = 3.0 - key;
        (-(1.0 - t.abs()), t)
    };
    Vector2::new(x, y).normalize()
}

impl Line {
    pub(super) fn new(nx: f64, ny: f64, b: f64, tag: usize) -> Self {
        Self {
            key: pseudo_angle(nx, ny),
            nx,
            ny,
            b,
            tag,
        }
    }

    /// True when `p` is outside by more than `OUTSIDE_TOL · (1 + |p|₁)`.
    fn is_outside(&self, p: &Vector2<f64>) -> bool {
        self.nx * p.x + self.ny * p.y - self.b > OUTSIDE_TOL * (1.0 + p.x.abs() + p.y.abs())
    }

    /// Intersection point of two non-parallel boundary lines (Cramer's rule).
    fn meet(&self, other: &Line) -> Vector2<f64> {
        let det = self.nx * other.ny - self.ny * other.nx;
        Vector2::new(
            (self.b * other.ny - other.b * self.ny) / det,
            (self.nx * other.b - other.nx * self.b) / det,
        )
    }
}

/// The four sides of the bounding box `|t_x|, |t_y| < BOX_HALF_WIDTH`.
pub(super) fn box_lines() -> [Line; 4] {
    let r = BOX_HALF_WIDTH;
    [
        Line::new(0.0, -1.0, r, 0),
        Line::new(1.0, 0.0, r, 1),
        Line::new(0.0, 1.0, r, 2),
        Line::new(-1.0, 0.0, r, 3),
    ]
}

/// The order of [`sort_lines`]: by key, then by offset.
pub(super) fn order(a: &Line, b: &Line) -> std::cmp::Ordering {
    a.key.total_cmp(&b.key).then(a.b.total_cmp(&b.b))
}

/// Insertion sort by (key, offset), for small or nearly sorted slices.
fn insertion_sort(lines: &mut [Line]) {
    for i in 1..lines.len() {
        let mut j = i;
        while j > 0 && order(&lines[j - 1], &lines[j]).is_gt() {
            lines.swap(j - 1, j);
            j -= 1;
        }
    }
}

/// Sorts by (key, offset). Above [`SMALL_SORT`] lines: one bucket per line over the key range
/// (a counting pass and a scatter), then each bucket sorted on its own, so the cost is linear
/// when directions are spread out and never worse than one comparison sort of the largest
/// bucket. Keys must be in [0, 4] (others land in the first or last bucket, still sorted).
pub(super) fn sort_lines(lines: &mut Vec<Line>) {
    let n = lines.len();
    if n <= SMALL_SORT || n > u32::MAX as usize {
        lines.sort_unstable_by(order);
        return;
    }
    let per_key = n as f64 / 4.0;
    let bucket = |key: f64| ((key * per_key) as usize).min(n - 1);
    // ends[j]: first the count of bucket j − 1, then the running end of bucket j.
    let mut ends = vec![0u32; n + 1];
    for line in lines.iter() {
        ends[bucket(line.key) + 1] += 1;
    }
    for j in 0..n {
        ends[j + 1] += ends[j];
    }
    let mut sorted = vec![Line::default(); n];
    for line in lines.iter() {
        let slot = &mut ends[bucket(line.key)];
        sorted[*slot as usize] = *line;
        *slot += 1;
    }
    // Now ends[j] is the end of bucket j, and bucket j starts where bucket j − 1 ends.
    let mut start = 0usize;
    for &end in &ends[..n] {
        let end = end as usize;
        match end - start {
            0 | 1 => {}
            2..=16 => insertion_sort(&mut sorted[start..end]),
            _ => sorted[start..end].sort_unstable_by(order),
        }
        start = end;
    }
    *lines = sorted;
}

/// Keeps only the tightest of each group of parallel lines (keys within [`PARALLEL_TOL`],
/// including across the wrap from 4 to 0). `lines` must be sorted by [`sort_lines`].
pub(super) fn merge_parallel(lines: &mut Vec<Line>) {
    let mut kept = 0;
    for read in 0..lines.len() {
        let line = lines[read];
        if kept > 0 && line.key - lines[kept - 1].key < PARALLEL_TOL {
            if line.b < lines[kept - 1].b {
                lines[kept - 1] = line;
            }
        } else {
            lines[kept] = line;
            kept += 1;
        }
    }
    lines.truncate(kept);
    while lines.len() > 1 {
        let (first, last) = (lines[0], lines[lines.len() - 1]);
        if first.key + 4.0 - last.key < PARALLEL_TOL {
            if last.b < first.b {
                lines[0] = last;
            }
            lines.pop();
        } else {
            break;
        }
    }
}

/// A convex polygon from the sweep: vertex `k` is where line `k − 1` meets line `k`, and the
/// edge from vertex `k` runs along line `k` (counter-clockwise).
pub(super) struct SweptPolygon {
    pub vertices: Vec<Vector2<f64>>,
    pub lines: Vec<Line>,
}

impl SweptPolygon {
    /// True when a side of the bounding box is an edge.
    pub fn touches_box(&self) -> bool {
        // Parallel merging keeps the tighter line, so a box offset here is the box's side.
        self.lines.iter().any(|l| l.b > BOX_OFFSET_MIN)
    }
}

/// The deque sweep over sorted, merged lines (which must include the bounding box), in place:
/// the deque lives in `lines` itself (it never holds more lines than have been read). `None`
/// when the intersection is empty or of zero area (as in the reference: area at most
/// `ZERO_AREA_ULPS · ε · perimeter · (1 + max |vertex|)`, the perimeter here in the L1 norm),
/// or when a vertex is not finite. Every loop runs at most `lines.len()` times.
pub(super) fn sweep(mut lines: Vec<Line>) -> Option<SweptPolygon> {
    // lines[lo..hi] is the deque; vertex[k] = meet(lines[k − 1], lines[k]) for lo < k < hi.
    let mut vertex: Vec<Vector2<f64>> = Vec::with_capacity(lines.len());
    let (mut lo, mut hi) = (0usize, 0usize);
    for read in 0..lines.len() {
        let line = lines[read];
        while hi - lo > 1 && line.is_outside(&vertex[hi - 1]) {
            hi -= 1;
            vertex.pop();
        }
        while hi - lo > 1 && line.is_outside(&vertex[lo + 1]) {
            lo += 1;
        }
        if hi > lo {
            let back = lines[hi - 1];
            let cross = back.nx * line.ny - back.ny * line.nx;
            if cross.abs() < PARALLEL_TOL {
                if back.nx * line.nx + back.ny * line.ny < 0.0 {
                    // Opposite parallel lines left adjacent: their strips do not overlap.
                    return None;
                }
                continue;
            }
            vertex.push(back.meet(&line));
        } else {
            vertex.push(Vector2::zeros());
        }
        lines[hi] = line;
        hi += 1;
    }
    while hi - lo > 2 && lines[lo].is_outside(&vertex[hi - 1]) {
        hi -= 1;
        vertex.pop();
    }
    while hi - lo > 2 && lines[hi - 1].is_outside(&vertex[lo + 1]) {
        lo += 1;
    }
    if hi - lo < 3 {
        return None;
    }
    vertex[lo] = lines[hi - 1].meet(&lines[lo]);
    vertex.drain(..lo);
    lines.truncate(hi);
    lines.drain(..lo);
    if has_zero_area(&vertex) {
        return None;
    }
    Some(SweptPolygon {
        vertices: vertex,
        lines,
    })
}

/// The reference's zero-area rule (see [`sweep`]), also true for a non-finite vertex.
fn has_zero_area(vertices: &[Vector2<f64>]) -> bool {
    let n = vertices.len();
    let origin = vertices[0];
    let mut twice_area = 0.0;
    let mut perimeter = 0.0;
    let mut magnitude = 0.0_f64;
    for k in 0..n {
        let (a, b) = (vertices[k], vertices[(k + 1) % n]);
        let (u, v) = (a - origin, b - origin);
        twice_area += u.x * v.y - u.y * v.x;
        perimeter += (b.x - a.x).abs() + (b.y - a.y).abs();
        magnitude = magnitude.max(a.x.abs()).max(a.y.abs());
    }
    let zero_area = ZERO_AREA_ULPS * f64::EPSILON * perimeter * (1.0 + magnitude);
    // NaN anywhere makes the comparison false, hence "zero area".
    !(0.5 * twice_area > zero_area && magnitude.is_finite())
}

/// The intersection when every line has the same positive offset `b`: all are tangent to the
/// circle `|t| = b`, so after [`sort_lines`] and [`merge_parallel`] (without the bounding box)
/// every line is an edge and vertex `k` is `b (n_{k−1} + n_k) / (1 + n_{k−1}·n_k)` (on both
/// lines: `n_{k−1}·t = n_k·t = b`). One linear pass, no deque. `None` when two consecutive
/// normals are π − [`PARALLEL_TOL`] or more apart (the normals lie in a closed half-circle:
/// unbounded), or too few lines are left; the caller then asks the reference.
pub(super) fn circumscribed(lines: Vec<Line>) -> Option<SweptPolygon> {
    let n = lines.len();
    if n < 3 {
        return None;
    }
    let mut vertices = Vec::with_capacity(n);
    let mut previous = lines[n - 1];
    for line in &lines {
        let cross = previous.nx * line.ny - previous.ny * line.nx;
        // sin of the gap: at most PARALLEL_TOL for a gap of at least π − PARALLEL_TOL (gaps
        // below PARALLEL_TOL were merged); false for NaN.
        if !(cross > PARALLEL_TOL) {
            return None;
        }
        let f = line.b / (1.0 + previous.nx * line.nx + previous.ny * line.ny);
        vertices.push(Vector2::new(
            (previous.nx + line.nx) * f,
            (previous.ny + line.ny) * f,
        ));
        previous = *line;
    }
    Some(SweptPolygon { vertices, lines })
}
