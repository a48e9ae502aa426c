//! Intersection of half-planes `{t : a·t < b}` as an exact convex polygon, in near-linear time.
//!
//! Algorithm ([`intersect_half_planes`]):
//! 1. Offsets are divided by their largest magnitude (the tolerances are relative) and each
//!    normal gets a pseudo-angle key (`sweep::pseudo_angle`, one division, no `atan2`).
//! 2. From 128 lines on, redundant lines are discarded in linear time (`prune`): the tightest
//!    line of each of 64 direction buckets gives a seed polygon containing Ω, and a line is
//!    dropped when the seed's support function bounds it away. On the estimator's noisy Ω
//!    this leaves 11 of 256, 25 of 4 096 and about 105 of 65 536 lines (benches/estimate's
//!    roads, after two rounds), and all of them when every line touches Ω (e.g. tangents to
//!    one circle).
//! 3. The rest are sorted by key with a bucket sort (linear for spread-out directions) and
//!    swept with a deque inside a bounding box, as in the reference.
//! 4. When the bounding box is an edge of the result (Ω unbounded, or bounded but larger than
//!    10⁶ × the largest offset), the reference algorithm ([`intersect_half_planes_reference`],
//!    the classic O(N log N) angle sort and sweep with the exact half-circle test) decides.
//!
//! Both algorithms compute the same polygon; they differ only by rounding, and in which of
//! two identical constraints carries the edge's tag.
//!
//! For the centroid estimator, [`intersect_with_noise_free`] builds Ω and, in the same pass,
//! Ω₀; when every half-width is the same, Ω₀ is returned as its moments only, computed from
//! the sorted normals without a polygon (`super::tangent`). From 1 024 half-planes on, that
//! pass stores only the lines of Ω that a seed polygon from the lines before them does not
//! show redundant (`super::prune::Filter`, the same test as step 2, exact for the same
//! reason).

use nalgebra::Vector2;

use super::prune::{
    prune, record_tightest, scale_offsets, tightest, Filter, Seed, Tightest, NO_TIGHTEST,
};
use super::reference::intersect_half_planes_reference;
use super::sweep::{
    box_lines, circumscribed, merge_parallel, pseudo_angle, sort_lines, sweep, Line, SweptPolygon,
};
use super::tangent::{with_tangents, Recorded, Sink, Tangent, TangentMoments};
use super::ConvexPolygon;

/// Below this many half-planes the seed costs more than it saves.
const PRUNE_MIN_LINES: usize = 128;
/// The same after the streaming filter, which leaves few lines that touch Ω or nearly.
const FILTERED_PRUNE_MIN_LINES: usize = 512;
/// From this many half-planes on, [`intersect_with_noise_free`] stores only the lines that a
/// seed polygon from the lines before them does not show redundant ([`Filter`]): the seed is
/// taken after [`STREAM_FIRST_SEED`] lines and again each time the count read has grown
/// [`STREAM_SEED_GROWTH`]-fold (each seed costs about the lines stored, a small fraction).
const STREAM_MIN_LINES: usize = 1024;
/// Lines read before the first seed.
const STREAM_FIRST_SEED: usize = 256;
/// Growth of the count read between seeds.
const STREAM_SEED_GROWTH: usize = 16;

/// The open half-plane `{t : normal·t < offset}`. `normal` must be a unit vector; `tag` is
/// returned with the polygon edge that this half-plane supports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HalfPlane {
    pub normal: Vector2<f64>,
    pub offset: f64,
    pub tag: usize,
}

/// The intersection of a set of half-planes.
#[derive(Debug, Clone, PartialEq)]
pub enum Intersection {
    /// A non-empty bounded convex polygon.
    Bounded(ConvexPolygon),
    /// Non-empty with infinite area: the normals lie in a closed half-circle.
    Unbounded,
    /// Empty, or of zero area.
    Empty,
}

/// Intersects the open half-planes `{t : a_i·t < b_i}`.
///
/// Returns the polygon with counter-clockwise vertices; each edge carries the tag of its
/// half-plane. An empty input is the whole plane ([`Intersection::Unbounded`]). Near-linear
/// time for typical inputs (module docs), O(N log N) at worst; never panics for finite input
/// (non-finite half-planes give `Empty`). A bounded result has finite vertices and area when
/// every `|b_i| ≤ 1e150` (the area scales as `b²`; the estimators' offsets are below
/// 2·10⁷ m). Of several identical half-planes, which one's tag the edge carries is unspecified.
///
/// ```
/// use cmm_accuracy::geometry::{intersect_half_planes, HalfPlane, Intersection};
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
/// let Intersection::Bounded(rectangle) = intersect_half_planes(&planes) else { panic!() };
/// assert!((rectangle.area() - 6.0).abs() < 1e-12);
/// assert!((rectangle.centroid() - Vector2::new(0.0, 1.5)).norm() < 1e-12);
/// // Dropping the bottom side leaves the normals in a closed half-circle: unbounded.
/// assert_eq!(intersect_half_planes(&planes[..3]), Intersection::Unbounded);
/// ```
pub fn intersect_half_planes(planes: &[HalfPlane]) -> Intersection {
    intersect_indexed(planes.len(), |i| planes[i])
}

/// What the algorithm needs to know of every half-plane read, stored or not. A plain copy
/// (the streaming loop keeps it in registers and writes it back).
#[derive(Debug, Clone, Copy)]
struct Stats {
    /// Largest |offset|.
    scale: f64,
    /// OR and AND of the offsets' bits: equal when every offset is the same (integer
    /// operations, which leave the floating-point registers to the loop).
    offset_or: u64,
    offset_and: u64,
    /// `Σ (b + a_x + a_y + key) · 0`: 0 while every offset, normal and key is finite, NaN
    /// after (a branch-free finiteness test: `±∞ · 0` and `∞ − ∞` are NaN; a key is NaN for
    /// a zero normal).
    check: f64,
}

impl Stats {
    const EMPTY: Self = Self {
        scale: 0.0,
        offset_or: 0,
        offset_and: u64::MAX,
        check: 0.0,
    };

    /// True when every offset, normal and key counted is finite.
    fn finite(&self) -> bool {
        self.check == 0.0
    }

    /// The offset, when every offset counted is the same (bit for bit).
    fn common_offset(&self) -> Option<f64> {
        (self.offset_or == self.offset_and).then(|| f64::from_bits(self.offset_and))
    }

    /// Counts half-plane `h` in the finiteness test and the scale only, not in the common
    /// offset (the streaming pass: [`Stats::set_common_offset`]). `extra` is its normal's
    /// pseudo-angle, plus any other values whose finiteness the caller wants tested.
    #[inline(always)]
    fn add_finite_scale(&mut self, h: &HalfPlane, extra: f64) {
        self.check += (h.offset + h.normal.x + h.normal.y + extra) * 0.0;
        let magnitude = h.offset.abs();
        if magnitude > self.scale {
            self.scale = magnitude;
        }
    }

    /// Sets the common offset of `count` lines read, of which `stored` were stored, after
    /// [`Stats::add_finite_scale`]: none unless every line was stored. Equal positive
    /// offsets with unit normals make every line tangent to one circle inscribed in the
    /// intersection, so none contains the streaming filter's seed polygon (which contains
    /// the intersection) and none is dropped; so when one was dropped the offsets differ, and
    /// otherwise they are all in `stored`. (Equal offsets that are not positive need no
    /// tracking: only positive ones take the circumscribed path.)
    fn set_common_offset(&mut self, stored: &[Line], count: usize) {
        // OR ≠ AND: no common offset.
        (self.offset_or, self.offset_and) = (u64::MAX, 0);
        if stored.len() == count {
            (self.offset_or, self.offset_and) = (0, u64::MAX);
            for line in stored {
                let bits = line.b.to_bits();
                self.offset_or |= bits;
                self.offset_and &= bits;
            }
        }
    }

    /// Counts half-plane `h`, whose normal has pseudo-angle `key`. (The comparison is
    /// written out so that it compiles to a max instruction. NaN offsets are caught by
    /// `check`, so it needs no NaN rule.)
    #[inline(always)]
    fn add(&mut self, h: &HalfPlane, key: f64) {
        self.check += (h.offset + h.normal.x + h.normal.y + key) * 0.0;
        let magnitude = h.offset.abs();
        if magnitude > self.scale {
            self.scale = magnitude;
        }
        let bits = h.offset.to_bits();
        self.offset_or |= bits;
        self.offset_and &= bits;
    }
}

/// Lines built from half-planes, with what the rest of the algorithm needs to know of them.
struct Built {
    lines: Vec<Line>,
    stats: Stats,
    /// The tightest line per direction bucket seen from the origin, for the seed polygon;
    /// `None` when it is left to [`Built::finish`] (which needs it only for unequal offsets).
    best: Option<Tightest>,
    /// The streaming filter (`refresh_filter`); the streaming loop stores only the lines it
    /// keeps (all lines are counted in the stats).
    filter: Option<Filter>,
}

impl Built {
    /// `track_tightest`: record the seed lines while building (else `finish` finds them in a
    /// pass of its own, only if it needs them).
    fn with_capacity(count: usize, track_tightest: bool) -> Self {
        Self {
            lines: Vec::with_capacity(count + 4),
            stats: Stats::EMPTY,
            best: track_tightest.then_some(NO_TIGHTEST),
            filter: None,
        }
    }

    /// Adds half-plane `h`, whose normal has pseudo-angle `key` (inlined into the build
    /// loops).
    #[inline(always)]
    fn push(&mut self, h: &HalfPlane, key: f64) {
        self.stats.add(h, key);
        self.store(h, key);
    }

    /// Stores half-plane `h` (already counted in the stats), with its pseudo-angle `key`.
    #[inline(always)]
    fn store(&mut self, h: &HalfPlane, key: f64) {
        let line = Line {
            key,
            nx: h.normal.x,
            ny: h.normal.y,
            b: h.offset,
            tag: h.tag,
        };
        if let Some(best) = &mut self.best {
            record_tightest(best, &line, h.offset, self.lines.len());
        }
        self.lines.push(line);
    }

    /// Drops the stored lines that the streaming filter shows redundant (those stored before
    /// it was set, the seeds' own lines among them); the tightest lines are then found again
    /// by [`Built::finish`].
    fn compact(&mut self) {
        let Some(filter) = &self.filter else {
            return;
        };
        self.lines.retain(|l| filter.keeps(l.key, l.nx, l.ny, l.b));
        self.best = None;
    }

    /// Sets the streaming filter from the seed polygon of the lines stored so far, seen
    /// from the previous filter's centre (at first the origin); it is kept when that seed
    /// cannot filter. Exact: the seed contains the intersection of the stored lines, hence
    /// the final one, so every line it shows redundant is redundant.
    fn refresh_filter(&mut self) {
        if !(self.stats.finite() && self.lines.len() >= 3) {
            return;
        }
        let origin = self
            .filter
            .as_ref()
            .map_or(Vector2::zeros(), Filter::centre);
        if let Some(filter) = Filter::of_seed(&self.lines, origin) {
            self.filter = Some(filter);
        }
    }

    /// The intersection of the lines; `reference` computes it the reference way when needed.
    fn finish(self, reference: impl FnOnce() -> Intersection) -> Intersection {
        if self.lines.is_empty() {
            return Intersection::Unbounded;
        }
        if !self.stats.finite() {
            // Non-finite input (`Empty` there) or a zero normal: the reference's rules apply.
            return reference();
        }
        let prune_min = if self.filter.is_some() {
            FILTERED_PRUNE_MIN_LINES
        } else {
            PRUNE_MIN_LINES
        };
        let Built {
            mut lines, best, ..
        } = self;
        let (polygon, scale) = if self.stats.common_offset().is_some_and(|b| b > 0.0) {
            // Equal offsets with unit normals: every line is tangent to one circle about the
            // origin, so every direction is an edge (nothing to prune, no sweep, no box, and
            // no tolerance that needs normalised offsets).
            sort_lines(&mut lines);
            merge_parallel(&mut lines);
            let Some(polygon) = circumscribed(lines) else {
                // Unbounded (or fewer than three directions): the reference decides.
                return reference();
            };
            (polygon, 1.0)
        } else {
            let scale = self.stats.scale;
            let scale = if scale > 0.0 { scale } else { 1.0 };
            // The offsets are normalised by `general` (in its pruning pass when it prunes);
            // the tightest lines do not depend on a positive scale.
            let Some(polygon) = general(lines, best, 1.0 / scale, prune_min) else {
                return Intersection::Empty;
            };
            if polygon.touches_box() {
                // Unbounded, or bounded beyond the box: the reference's exact half-circle
                // test and larger box decide.
                return reference();
            }
            (polygon, scale)
        };
        let mut vertices = polygon.vertices;
        if scale != 1.0 {
            for v in &mut vertices {
                *v *= scale;
            }
        }
        Intersection::Bounded(ConvexPolygon {
            vertices,
            edge_tags: polygon.lines.iter().map(|l| l.tag).collect(),
        })
    }
}

/// [`intersect_half_planes`] of the half-planes `plane(0), …, plane(count − 1)`, without
/// materialising them (the estimators generate theirs from the vehicles). `plane` is called
/// once per half-plane (and once more each in the rare fallback to the reference).
pub(crate) fn intersect_indexed(count: usize, plane: impl Fn(usize) -> HalfPlane) -> Intersection {
    let mut built = Built::with_capacity(count, true);
    for i in 0..count {
        let h = plane(i);
        built.push(&h, pseudo_angle(h.normal.x, h.normal.y));
    }
    built.finish(|| intersect_half_planes_reference(&(0..count).map(&plane).collect::<Vec<_>>()))
}

/// Ω and the moments of Ω₀ of the one-sided centroid estimator, from one pass over the input:
/// `plane(i) = (h, w, σ)` gives Ω's half-plane `h` and Ω₀'s half-plane
/// `{t : h.normal·t < w}` (same tag) with the weight `σ²` of its sensitivity. Ω is that of
/// [`intersect_half_planes`]. When every `w` is the same Ω₀ is a polygon circumscribing a
/// circle and its moments come straight from the sorted normals ([`super::tangent`]). From
/// [`STREAM_MIN_LINES`] on, Ω's lines are filtered while they are read (see the constant);
/// otherwise (or when that path declines: unbounded, degenerate) Ω₀ is intersected in a
/// second pass over `plane` and returned as a polygon.
///
/// `None` as soon as a `plane(i)` is `None` (the estimator's two-sided lanes, which this
/// function does not handle: checking them in this pass spares one of its own over the
/// input). `plane` must depend on `i` only: once every `plane(i)` was `Some`, the fallbacks
/// call it again.
pub(crate) fn intersect_with_noise_free(
    count: usize,
    plane: impl Fn(usize) -> Option<(HalfPlane, f64, f64)>,
) -> Option<(Intersection, NoiseFree)> {
    with_tangents(count, |tangents| {
        let streaming = count >= STREAM_MIN_LINES;
        let capacity = if streaming {
            (count / 8).max(2 * STREAM_FIRST_SEED)
        } else {
            count
        };
        let mut omega = Built::with_capacity(capacity, true);
        let mut recorded = tangents.recorded();
        if tangents.by_regions() {
            read_all(
                count,
                &plane,
                &mut omega,
                &mut tangents.writer(),
                &mut recorded,
            )?;
        } else {
            read_all(
                count,
                &plane,
                &mut omega,
                &mut tangents.keeper(),
                &mut recorded,
            )?;
        }
        tangents.set_recorded(recorded);
        // Every plane(i) was `Some`, so this default is never used.
        let plane = |i| plane(i).unwrap_or((never_used_plane(), f64::NAN, f64::NAN));
        omega.stats.set_common_offset(&omega.lines, count);
        if streaming {
            // A last seed from all the lines stored, for the final filter.
            omega.refresh_filter();
        }
        omega.compact();
        let finite = omega.stats.finite();
        let omega0 = match tangents.recorded_moments(finite, |i| plane(i).2.powi(2)) {
            Some(moments) => NoiseFree::Tangent(moments),
            None => NoiseFree::Polygon(intersect_indexed(count, |i| {
                let (h, offset, _) = plane(i);
                HalfPlane { offset, ..h }
            })),
        };
        let omega = omega.finish(|| {
            intersect_half_planes_reference(&(0..count).map(|i| plane(i).0).collect::<Vec<_>>())
        });
        Some((omega, omega0))
    })
}

/// [`intersect_with_noise_free`]'s pass over the input, in rounds of [`stream`] between the
/// seeds (one round when not streaming). `None` at the first `plane(i)` that is `None`.
fn read_all(
    count: usize,
    plane: &impl Fn(usize) -> Option<(HalfPlane, f64, f64)>,
    omega: &mut Built,
    sink: &mut impl Sink,
    recorded: &mut Recorded,
) -> Option<()> {
    let streaming = count >= STREAM_MIN_LINES;
    let mut start = 0;
    let mut end = if streaming { STREAM_FIRST_SEED } else { count };
    // Bounded: `end` grows STREAM_SEED_GROWTH-fold per round up to `count`.
    while start < count {
        let filter = omega.filter.clone();
        match &filter {
            Some(filter) => stream(start..end, plane, filter, omega, sink, recorded)?,
            None => stream(start..end, plane, &NoFilter, omega, sink, recorded)?,
        }
        if end < count {
            omega.refresh_filter();
        }
        (start, end) = (end, (end * STREAM_SEED_GROWTH).min(count));
    }
    Some(())
}

/// The streaming filter's test as [`stream`] uses it: false when the line
/// `n·t < b` with pseudo-angle `key` may be dropped.
trait Keeps {
    fn keeps(&self, key: f64, nx: f64, ny: f64, b: f64) -> bool;
}

impl Keeps for Filter {
    #[inline(always)]
    fn keeps(&self, key: f64, nx: f64, ny: f64, b: f64) -> bool {
        Filter::keeps(self, key, nx, ny, b)
    }
}

/// No filter yet: every line is stored.
struct NoFilter;

impl Keeps for NoFilter {
    #[inline(always)]
    fn keeps(&self, _: f64, _: f64, _: f64, _: f64) -> bool {
        true
    }
}

/// One round of [`intersect_with_noise_free`]'s pass over the input: lines `range` of
/// `plane` are counted (Ω's finiteness and scale, Ω₀'s offsets, σ and bucket counts), Ω₀'s
/// key, normal and σ go to `sink`, and Ω's line is stored when `filter` keeps it. `None` at the
/// first `plane(i)` that is `None`. Compiled once per filter type, so that the loop has no
/// test of its own for the filter's presence; the running statistics are locals, kept in
/// registers, and one NaN accumulator serves Ω and Ω₀ (a non-finite half-width or σ then
/// sends Ω to the reference too, which is only slower).
#[inline(always)]
fn stream(
    range: std::ops::Range<usize>,
    plane: &impl Fn(usize) -> Option<(HalfPlane, f64, f64)>,
    filter: &impl Keeps,
    omega: &mut Built,
    sink: &mut impl Sink,
    recorded: &mut Recorded,
) -> Option<()> {
    let mut stats = omega.stats;
    let mut local = *recorded;
    for i in range {
        let (h, w, sigma) = plane(i)?;
        let (nx, ny) = (h.normal.x, h.normal.y);
        let key = pseudo_angle(nx, ny);
        stats.add_finite_scale(&h, key + w + sigma);
        local.add_values(w, sigma);
        sink.put(i, Tangent { key, nx, ny }, sigma);
        if filter.keeps(key, nx, ny, h.offset) {
            omega.store(&h, key);
        }
    }
    omega.stats = stats;
    *recorded = local;
    Some(())
}

/// A non-finite half-plane, where one is needed but never used.
fn never_used_plane() -> HalfPlane {
    HalfPlane {
        normal: Vector2::new(f64::NAN, f64::NAN),
        offset: f64::NAN,
        tag: 0,
    }
}

/// Ω₀ alone, as [`intersect_with_noise_free`] computes it: `plane(i) = (h, σ)`, the weight
/// of the sensitivity being `σ²`.
pub(crate) fn intersect_noise_free(
    count: usize,
    plane: impl Fn(usize) -> (HalfPlane, f64),
) -> NoiseFree {
    with_tangents(count, |tangents| {
        let mut built = Built::with_capacity(count, false);
        for i in 0..count {
            let (h, sigma) = plane(i);
            let key = pseudo_angle(h.normal.x, h.normal.y);
            built.push(&h, key);
            tangents.record(key, h.offset, sigma);
        }
        let finite = built.stats.finite();
        match tangents.moments(&built.lines, finite, |i| plane(i).1.powi(2)) {
            Some(moments) => NoiseFree::Tangent(moments),
            None => NoiseFree::Polygon(built.finish(|| {
                intersect_half_planes_reference(&(0..count).map(|i| plane(i).0).collect::<Vec<_>>())
            })),
        }
    })
}

/// Ω₀ as [`intersect_with_noise_free`] returns it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum NoiseFree {
    /// Equal offsets: the circumscribed polygon's moments.
    Tangent(TangentMoments),
    /// The intersection itself.
    Polygon(Intersection),
}

/// Normalise (offsets × `inverse_scale`), prune (from `prune_min` lines on), sort and sweep
/// for the general case (`best`: the tightest line per bucket seen from the origin, found
/// here if `None`). `None` when the intersection is empty.
fn general(
    mut lines: Vec<Line>,
    best: Option<Tightest>,
    inverse_scale: f64,
    prune_min: usize,
) -> Option<SweptPolygon> {
    if lines.len() >= prune_min {
        let best = best.unwrap_or_else(|| tightest(&lines, Vector2::zeros()));
        match prune(&mut lines, &best, inverse_scale) {
            Seed::Empty => return None,
            Seed::Pruned | Seed::Unknown => {}
        }
    } else {
        scale_offsets(&mut lines, inverse_scale);
    }
    lines.extend(box_lines());
    sort_lines(&mut lines);
    merge_parallel(&mut lines);
    sweep(lines)
}
