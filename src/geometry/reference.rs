//! The reference half-plane intersection: sort every boundary line by direction angle and
//! sweep with a deque, popping lines whose contribution is cut off (the classic O(N log N)
//! algorithm). [`super::intersect_half_planes`] computes the same polygon faster and falls back
//! to this one when Ω touches its bounding box (unbounded, or nearly so); the tests compare the
//! two on random and degenerate inputs.
//!
//! A large bounding box is added only to make the sweep well defined; whether Ω is unbounded is
//! decided separately and exactly from the normals (see [`normals_in_closed_half_circle`]), so
//! the box never hides unboundedness.
//!
//! Numerics: offsets are divided by their largest magnitude before the sweep, so the tolerances
//! below are relative. Parallel lines whose directions differ by less than [`PARALLEL_TOL`]
//! radians are merged, keeping the tighter one. A polygon whose area is within rounding of
//! zero (below [`ZERO_AREA_ULPS`] × machine epsilon × perimeter × coordinate magnitude) is
//! reported as empty: Ω is open, so constraints that only touch leave nothing.

use std::collections::VecDeque;
use std::f64::consts::PI;

use nalgebra::Vector2;

use super::{ConvexPolygon, HalfPlane, Intersection};

/// Directions closer than this (radians) are treated as parallel.
pub const PARALLEL_TOL: f64 = 1e-12;
/// A point is outside a half-plane only when `a·t − b` exceeds this (× (1 + |t|)), in
/// normalised units.
pub(super) const OUTSIDE_TOL: f64 = 1e-14;
/// An area at or below `ZERO_AREA_ULPS · ε · perimeter · (1 + max |vertex|)` is rounding noise
/// of a polygon with no interior.
pub const ZERO_AREA_ULPS: f64 = 64.0;
/// Half-widths of the bounding boxes tried, in normalised units (× largest |offset|).
pub(super) const BOX_HALF_WIDTHS: [f64; 2] = [1e6, 1e12];

/// A boundary line in sweep form; `tag == None` marks a bounding-box line.
#[derive(Debug, Clone, Copy)]
struct Line {
    normal: Vector2<f64>,
    offset: f64,
    angle: f64,
    tag: Option<usize>,
}

impl Line {
    fn new(normal: Vector2<f64>, offset: f64, tag: Option<usize>) -> Self {
        // Direction of travel with the interior on the left is the normal turned by −90°.
        let angle = (normal.x).atan2(-normal.y);
        Self {
            normal,
            offset,
            angle,
            tag,
        }
    }

    fn is_outside(&self, point: &Vector2<f64>) -> bool {
        self.normal.dot(point) - self.offset > OUTSIDE_TOL * (1.0 + point.norm())
    }

    fn direction(&self) -> Vector2<f64> {
        Vector2::new(-self.normal.y, self.normal.x)
    }

    /// Intersection point of two non-parallel boundary lines (Cramer's rule).
    fn meet(&self, other: &Line) -> Vector2<f64> {
        let (a, b) = (self.normal, other.normal);
        let det = a.x * b.y - a.y * b.x;
        Vector2::new(
            (self.offset * b.y - other.offset * a.y) / det,
            (a.x * other.offset - b.x * self.offset) / det,
        )
    }
}

fn cross(u: &Vector2<f64>, v: &Vector2<f64>) -> f64 {
    u.x * v.y - u.y * v.x
}

/// True when some direction `u ≠ 0` has `u·n ≥ 0` for every normal `n` (within
/// [`PARALLEL_TOL`]), i.e. the largest angular gap between consecutive normals is at least π.
/// Exactly then a non-empty intersection is unbounded (it has a recession direction `−u`).
pub fn normals_in_closed_half_circle(normals: impl Iterator<Item = Vector2<f64>>) -> bool {
    let mut angles: Vec<f64> = normals.map(|n| n.y.atan2(n.x)).collect();
    if angles.len() <= 2 {
        return true;
    }
    angles.sort_unstable_by(f64::total_cmp);
    let wrap_gap = angles[0] + 2.0 * PI - angles[angles.len() - 1];
    let max_gap = angles
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(wrap_gap, f64::max);
    max_gap >= PI - PARALLEL_TOL
}

/// Intersects the open half-planes `{t : a_i·t < b_i}` by the O(N log N) angle sort and deque
/// sweep (the reference for [`super::intersect_half_planes`], which returns the same result).
///
/// Returns the polygon with counter-clockwise vertices; each edge carries the tag of its
/// half-plane. An empty input is the whole plane ([`Intersection::Unbounded`]). Runs in
/// O(N log N); never panics for finite input (non-finite half-planes give `Empty`). A bounded
/// result has finite vertices and area when every `|b_i| ≤ 1e150` (the area scales as `b²`;
/// the estimators' offsets are below 2·10⁷ m).
///
/// ```
/// use cmm_accuracy::geometry::{intersect_half_planes_reference, HalfPlane, Intersection};
/// use nalgebra::Vector2;
///
/// // |x| < 1 and 0 < y < 3: a 2 m × 3 m rectangle centred at (0, 1.5).
/// let plane = |x: f64, y: f64, offset: f64, tag: usize| HalfPlane {
///     normal: Vector2::new(x, y),
///     offset,
///     tag,
/// };
/// let planes = [plane(1.0, 0.0, 1.0, 0), plane(-1.0, 0.0, 1.0, 1),
///               plane(0.0, 1.0, 3.0, 2), plane(0.0, -1.0, 0.0, 3)];
/// let Intersection::Bounded(rectangle) = intersect_half_planes_reference(&planes) else { panic!() };
/// assert!((rectangle.area() - 6.0).abs() < 1e-12);
/// assert!((rectangle.centroid() - Vector2::new(0.0, 1.5)).norm() < 1e-12);
/// // Dropping the bottom side leaves the normals in a closed half-circle: unbounded.
/// assert_eq!(intersect_half_planes_reference(&planes[..3]), Intersection::Unbounded);
/// ```
pub fn intersect_half_planes_reference(planes: &[HalfPlane]) -> Intersection {
    if planes.is_empty() {
        return Intersection::Unbounded;
    }
    if planes
        .iter()
        .any(|h| !(h.offset.is_finite() && h.normal.x.is_finite() && h.normal.y.is_finite()))
    {
        return Intersection::Empty;
    }
    let scale = planes
        .iter()
        .map(|h| h.offset.abs())
        .fold(0.0_f64, f64::max);
    let scale = if scale > 0.0 { scale } else { 1.0 };
    let unbounded_directions = normals_in_closed_half_circle(planes.iter().map(|h| h.normal));

    let mut lines: Vec<Line> = planes
        .iter()
        .map(|h| Line::new(h.normal, h.offset / scale, Some(h.tag)))
        .collect();
    sort_and_merge_parallel(&mut lines);

    for (attempt, &half_width) in BOX_HALF_WIDTHS.iter().enumerate() {
        let Some(polygon) = sweep(&lines, half_width) else {
            return Intersection::Empty;
        };
        if unbounded_directions {
            return Intersection::Unbounded;
        }
        let touches_box = polygon.iter().any(|(_, line)| line.tag.is_none());
        if !touches_box {
            let vertices: Vec<Vector2<f64>> = polygon.iter().map(|(v, _)| v * scale).collect();
            let edge_tags = polygon
                .iter()
                .map(|(_, line)| line.tag.unwrap_or(usize::MAX))
                .collect();
            return Intersection::Bounded(ConvexPolygon {
                vertices,
                edge_tags,
            });
        }
        if attempt + 1 == BOX_HALF_WIDTHS.len() {
            // Bounded in exact arithmetic but larger than 1e12 × the data scale: nearly
            // parallel constraints. Numerically indistinguishable from unbounded.
            return Intersection::Unbounded;
        }
    }
    Intersection::Unbounded
}

/// Sorts lines by direction angle and keeps only the tightest of each parallel group.
fn sort_and_merge_parallel(lines: &mut Vec<Line>) {
    // Inputs are finite here (checked by the caller), so total_cmp orders them numerically.
    lines.sort_unstable_by(|a, b| {
        a.angle
            .total_cmp(&b.angle)
            .then(a.offset.total_cmp(&b.offset))
    });
    let mut merged: Vec<Line> = Vec::with_capacity(lines.len());
    for line in lines.drain(..) {
        match merged.last_mut() {
            Some(last) if line.angle - last.angle < PARALLEL_TOL => {
                // Same direction: keep the tighter (smaller offset) of the two.
                if line.offset < last.offset {
                    *last = line;
                }
            }
            _ => merged.push(line),
        }
    }
    // Directions near +π and near −π are the same direction.
    while merged.len() > 1 {
        let (first, last) = (merged[0], merged[merged.len() - 1]);
        if first.angle + 2.0 * PI - last.angle < PARALLEL_TOL {
            if last.offset < first.offset {
                merged[0] = last;
            }
            merged.pop();
        } else {
            break;
        }
    }
    *lines = merged;
}

/// The deque sweep over angle-sorted lines plus a box of the given half-width. Returns the
/// polygon as (vertex, line of the edge that starts at that vertex), or `None` when empty.
fn sweep(sorted: &[Line], box_half_width: f64) -> Option<Vec<(Vector2<f64>, Line)>> {
    let r = box_half_width;
    let box_lines = [
        Line::new(Vector2::new(1.0, 0.0), r, None),
        Line::new(Vector2::new(0.0, 1.0), r, None),
        Line::new(Vector2::new(-1.0, 0.0), r, None),
        Line::new(Vector2::new(0.0, -1.0), r, None),
    ];
    let mut all: Vec<Line> = Vec::with_capacity(sorted.len() + 4);
    all.extend_from_slice(sorted);
    all.extend_from_slice(&box_lines);
    sort_and_merge_parallel(&mut all);

    let mut deque: VecDeque<Line> = VecDeque::with_capacity(all.len());
    for line in all {
        while deque.len() > 1
            && line.is_outside(&deque[deque.len() - 1].meet(&deque[deque.len() - 2]))
        {
            deque.pop_back();
        }
        while deque.len() > 1 && line.is_outside(&deque[0].meet(&deque[1])) {
            deque.pop_front();
        }
        if let Some(back) = deque.back() {
            let (d_back, d_new) = (back.direction(), line.direction());
            if cross(&d_back, &d_new).abs() < PARALLEL_TOL {
                if d_back.dot(&d_new) < 0.0 {
                    // Opposite parallel lines left adjacent: their strips do not overlap.
                    return None;
                }
                continue;
            }
        }
        deque.push_back(line);
    }
    while deque.len() > 2
        && deque[0].is_outside(&deque[deque.len() - 1].meet(&deque[deque.len() - 2]))
    {
        deque.pop_back();
    }
    while deque.len() > 2 && deque[deque.len() - 1].is_outside(&deque[0].meet(&deque[1])) {
        deque.pop_front();
    }
    if deque.len() < 3 {
        return None;
    }
    let n = deque.len();
    // Vertex k is where line k-1 meets line k; the edge from vertex k runs along line k.
    let polygon: Vec<(Vector2<f64>, Line)> = (0..n)
        .map(|k| (deque[(k + n - 1) % n].meet(&deque[k]), deque[k]))
        .collect();
    let origin = polygon[0].0;
    let twice_area: f64 = (1..n.saturating_sub(1))
        .map(|k| cross(&(polygon[k].0 - origin), &(polygon[k + 1].0 - origin)))
        .sum();
    let perimeter: f64 = (0..n)
        .map(|k| (polygon[(k + 1) % n].0 - polygon[k].0).norm())
        .sum();
    let magnitude = polygon.iter().map(|(v, _)| v.amax()).fold(0.0, f64::max);
    let zero_area = ZERO_AREA_ULPS * f64::EPSILON * perimeter * (1.0 + magnitude);
    if !(0.5 * twice_area > zero_area)
        || polygon
            .iter()
            .any(|(v, _)| !v.x.is_finite() || !v.y.is_finite())
    {
        return None;
    }
    Some(polygon)
}
