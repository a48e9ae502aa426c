//! Discarding redundant half-planes in linear time before the sort.
//!
//! At large N most constraints of Ω do not touch it. One pass keeps, for each of
//! [`BUCKETS`] direction buckets (equal ranges of the pseudo-angle key, centred on
//! `4j / BUCKETS`, the first one across the wrap from 4 to 0), the tightest line seen
//! from a point `r`; their intersection, the seed polygon `P`, contains Ω. The support
//! function of `P` about `r`, `h(u) = max_{v ∈ P} (v − r)·u`, is evaluated at the bucket
//! boundaries `u_j`. For a unit `a` between `u_j` and `u_{j+1}` (an arc of angle `δ_j < π/2`),
//! `a = α u_j + β u_{j+1}` with `α, β ≥ 0` and `α + β ≤ 1 / cos(δ_j / 2)`, and `h` is
//! sublinear, so `h(a) ≤ H_j = max(h(u_j), h(u_{j+1}), 0) / cos(δ_j / 2)`. A line
//! `a·t < b` with `b − a·r > H_j + margin` contains `P`, hence Ω, and is dropped: its removal
//! changes nothing. The margin (`PRUNE_MARGIN · (1 + |r|₁)`, normalised units) is far above
//! the rounding of `P`'s vertices. Seed lines satisfy `b − a·r ≤ h(a) ≤ H_j` and stay.
//!
//! When `r` is far from Ω the tightest line of a bucket seen from `r` is only roughly the
//! tightest seen from Ω (errors up to `δ·|r − Ω|`), so the pruning is repeated: a new seed
//! from the kept lines, seen from the first seed's vertex mean (any subset's intersection
//! contains Ω, so every round is exact).

use std::sync::OnceLock;

use nalgebra::Vector2;

use super::sweep::{box_lines, direction_of_key, merge_parallel, order, sweep, Line};

/// Direction buckets of the seed polygon.
pub(super) const BUCKETS: usize = 64;
const _: () = assert!(BUCKETS.is_power_of_two());
/// Seed-and-prune rounds at most.
const ROUNDS: usize = 3;
/// Safety margin of the redundancy test, relative to `1 + |r|₁` in normalised units.
const PRUNE_MARGIN: f64 = 1e-9;

/// Bucket boundary directions `u_j` (j = 0 ..= BUCKETS) and `1 / cos(δ_j / 2)` per bucket.
struct Buckets {
    boundaries: Vec<Vector2<f64>>,
    inverse_cos_half: Vec<f64>,
}

fn buckets() -> &'static Buckets {
    static TABLE: OnceLock<Buckets> = OnceLock::new();
    TABLE.get_or_init(|| {
        let boundaries: Vec<Vector2<f64>> = (0..=BUCKETS)
            .map(|j| {
                let key = 4.0 * (j as f64 - 0.5) / BUCKETS as f64;
                direction_of_key(key.rem_euclid(4.0))
            })
            .collect();
        let inverse_cos_half = boundaries
            .windows(2)
            // cos(δ/2) = sqrt((1 + cos δ) / 2); a hair below it keeps the bound conservative.
            .map(|w| 1.0 / (((1.0 + w[0].dot(&w[1])) / 2.0).sqrt() * (1.0 - 1e-12)))
            .collect();
        Buckets {
            boundaries,
            inverse_cos_half,
        }
    })
}

/// The bucket of a pseudo-angle key in [0, 4]: `key · BUCKETS / 4` rounded to the nearest
/// integer, modulo [`BUCKETS`] (so keys near 4 join keys near 0, the same directions). A key
/// on a boundary may go to either side: its direction is the boundary, which both buckets'
/// bounds cover. Rounding by adding 2⁵² and reading the low bits: three instructions where a
/// saturating cast and a clamp cost about ten. Other values (NaN) land in some bucket.
#[inline(always)]
pub(super) fn bucket_of(key: f64) -> usize {
    const ROUND: f64 = 4_503_599_627_370_496.0; // 2^52
    ((key * (BUCKETS as f64 / 4.0) + ROUND).to_bits() as usize) & (BUCKETS - 1)
}

/// The tightest line seen so far in each bucket, as `(slack b − a·r, position)`; an empty
/// bucket has slack +∞.
pub(super) type Tightest = [(f64, usize); BUCKETS];

/// No line seen in any bucket.
pub(super) const NO_TIGHTEST: Tightest = [(f64::INFINITY, 0); BUCKETS];

/// Records `line` (at `position`) in `best` if it is the tightest of its bucket seen from the
/// point where its slack is measured.
#[inline(always)]
pub(super) fn record_tightest(best: &mut Tightest, line: &Line, slack: f64, position: usize) {
    let slot = &mut best[bucket_of(line.key)];
    if slack < slot.0 {
        *slot = (slack, position);
    }
}

/// The tightest line per bucket as seen from `origin`.
pub(super) fn tightest(lines: &[Line], origin: Vector2<f64>) -> Tightest {
    let mut best = NO_TIGHTEST;
    for (i, line) in lines.iter().enumerate() {
        let slack = line.b - (line.nx * origin.x + line.ny * origin.y);
        record_tightest(&mut best, line, slack, i);
    }
    best
}

/// The seed lines (offsets multiplied by `scale`) plus the bounding box, sorted and merged for
/// the sweep.
fn seed_lines(lines: &[Line], best: &Tightest, scale: f64) -> Vec<Line> {
    let mut body: Vec<Line> = best
        .iter()
        .filter(|(slack, _)| *slack < f64::INFINITY)
        .map(|&(_, i)| Line {
            b: lines[i].b * scale,
            ..lines[i]
        })
        .collect();
    // One line per bucket, in bucket order, which is key order but for a key near 4 in the
    // first bucket: it goes last. Then the four box lines (sorted) are merged in.
    if body.first().is_some_and(|l| l.key > 2.0) {
        body.rotate_left(1);
    }
    let mut seed = Vec::with_capacity(body.len() + 4);
    let mut boxes = box_lines().into_iter().peekable();
    for line in body {
        while let Some(side) = boxes.next_if(|side| order(side, &line).is_le()) {
            seed.push(side);
        }
        seed.push(line);
    }
    seed.extend(boxes);
    debug_assert!(seed.windows(2).all(|w| order(&w[0], &w[1]).is_le()));
    merge_parallel(&mut seed);
    seed
}

/// What the seed says about the whole set.
pub(super) enum Seed {
    /// The seed polygon is empty: so is the intersection of all lines.
    Empty,
    /// Redundant lines were removed from the set (the rest is unsorted).
    Pruned,
    /// The seed touches the bounding box: nothing can be removed.
    Unknown,
}

/// Removes from `lines` every line that provably contains the intersection (module docs),
/// after multiplying every offset by `scale` (normalising them in the same pass; the lines
/// left are normalised whatever the outcome, unless it is [`Seed::Empty`]). `best` is the
/// tightest line per bucket seen from the origin (recorded while the lines were built; a
/// positive scale keeps it). One linear pass over all lines; when the seed's centre is far
/// from the point the seed was chosen from, the seed is chosen again from that centre among
/// the lines kept (a small fraction) and they are pruned again, at most [`ROUNDS`] times in
/// all.
pub(super) fn prune(lines: &mut Vec<Line>, best: &Tightest, scale: f64) -> Seed {
    let mut origin = Vector2::zeros();
    let mut best = *best;
    let mut scale = scale;
    for _round in 0..ROUNDS {
        let Some(seed) = sweep(seed_lines(lines, &best, scale)) else {
            return Seed::Empty;
        };
        if seed.touches_box() {
            scale_offsets(lines, scale);
            return Seed::Unknown;
        }
        let mean = seed.vertices.iter().sum::<Vector2<f64>>() / seed.vertices.len() as f64;
        let radius = seed
            .vertices
            .iter()
            .map(|v| (v - mean).amax())
            .fold(0.0, f64::max);
        let far = (mean - origin).amax() > 0.05 * radius;
        remove_redundant(lines, &seed.vertices, mean, scale);
        scale = 1.0;
        if !far {
            break;
        }
        origin = mean;
        best = tightest(lines, origin);
    }
    Seed::Pruned
}

/// Multiplies every offset by `scale`.
pub(super) fn scale_offsets(lines: &mut [Line], scale: f64) {
    if scale != 1.0 {
        for line in lines {
            line.b *= scale;
        }
    }
}

/// Keeps the lines that the polygon with these vertices, containing `centre`, does not show
/// to be redundant (module docs), after multiplying their offsets by `scale`.
fn remove_redundant(
    lines: &mut Vec<Line>,
    vertices: &[Vector2<f64>],
    centre: Vector2<f64>,
    scale: f64,
) {
    let margin = PRUNE_MARGIN * (1.0 + centre.x.abs() + centre.y.abs());
    let mut bound = bucket_bounds(vertices, centre);
    for b in &mut bound {
        *b += margin;
    }
    // A plain compaction loop: `retain_mut` costs about twice as many instructions here.
    let mut kept = 0;
    for read in 0..lines.len() {
        let mut line = lines[read];
        line.b *= scale;
        if line.b - (line.nx * centre.x + line.ny * centre.y) <= bound[bucket_of(line.key)] {
            lines[kept] = line;
            kept += 1;
        }
    }
    lines.truncate(kept);
}

/// `H_j = max(h(u_j), h(u_{j+1}), 0) / cos(δ_j / 2)` per bucket (module docs), without the
/// margin, for the polygon with these vertices about `centre`.
fn bucket_bounds(vertices: &[Vector2<f64>], centre: Vector2<f64>) -> [f64; BUCKETS] {
    let table = buckets();
    let support = support_at(vertices, centre, &table.boundaries);
    std::array::from_fn(|j| support[j].max(support[j + 1]).max(0.0) * table.inverse_cos_half[j])
}

/// The redundancy test of [`prune`] against a seed polygon known before the lines are
/// stored, so that lines it shows redundant are never stored (the centroid estimator's
/// streaming pass, `super::halfplane`). In the input's units (metres), not normalised: the
/// seed was computed at the scale `scale` of the lines it came from, and the margin is
/// `PRUNE_MARGIN · (scale + |r|₁ + |b|)`, far above the rounding of the seed's vertices
/// (relative to `scale`) and of the line's slack (relative to `|b| + |r|₁`).
#[derive(Debug, Clone)]
pub(super) struct Filter {
    centre: Vector2<f64>,
    /// `H_j + PRUNE_MARGIN · (scale + |r|₁)` per bucket.
    bound: [f64; BUCKETS],
}

impl Filter {
    /// The filter of the seed polygon of `lines` (input units, finite) seen from `origin`:
    /// the tightest line of each bucket as seen from there, intersected as in [`prune`]'s
    /// rounds. `None` when that polygon is empty or touches the bounding box (nothing can
    /// be filtered then).
    pub(super) fn of_seed(lines: &[Line], origin: Vector2<f64>) -> Option<Self> {
        let scale = lines.iter().map(|l| l.b.abs()).fold(0.0, f64::max);
        if !(scale > 0.0 && scale.is_finite()) {
            return None;
        }
        let best = tightest(lines, origin);
        let seed = sweep(seed_lines(lines, &best, 1.0 / scale))?;
        if seed.touches_box() {
            return None;
        }
        let vertices: Vec<Vector2<f64>> = seed.vertices.iter().map(|v| v * scale).collect();
        vertices
            .iter()
            .all(|v| v.x.is_finite() && v.y.is_finite())
            .then(|| Self::new(&vertices, scale))
    }

    /// The point the filter's bounds are measured from (inside the seed polygon).
    pub(super) fn centre(&self) -> Vector2<f64> {
        self.centre
    }

    /// The filter of the polygon with these vertices (input units, counter-clockwise, at
    /// least three), about their mean; `scale` as in the type's docs.
    pub(super) fn new(vertices: &[Vector2<f64>], scale: f64) -> Self {
        let centre = vertices.iter().sum::<Vector2<f64>>() / vertices.len() as f64;
        let margin = PRUNE_MARGIN * (scale + centre.x.abs() + centre.y.abs());
        let mut bound = bucket_bounds(vertices, centre);
        for b in &mut bound {
            *b += margin;
        }
        Self { centre, bound }
    }

    /// False when the line `n·t < b` with pseudo-angle `key` contains the seed polygon (by
    /// more than the margin), hence the intersection: it may be dropped. NaN keeps.
    #[inline(always)]
    pub(super) fn keeps(&self, key: f64, nx: f64, ny: f64, b: f64) -> bool {
        let slack = b - (nx * self.centre.x + ny * self.centre.y);
        !(slack > self.bound[bucket_of(key)] + PRUNE_MARGIN * b.abs())
    }
}

/// `h(u) = max_k (v_k − centre)·u` for each direction `u`, with the vertices counter-clockwise
/// and the directions in increasing angle: the maximising vertex only moves forward, so after
/// one full scan for the first direction each step is a short walk (O(V + directions) in all;
/// each walk is capped at V steps). On a convex polygon the dot products along the vertices are
/// unimodal, so the walk stops at the maximum, up to rounding on a near-plateau (far below
/// [`PRUNE_MARGIN`]).
fn support_at(
    vertices: &[Vector2<f64>],
    centre: Vector2<f64>,
    directions: &[Vector2<f64>],
) -> Vec<f64> {
    let v: Vec<Vector2<f64>> = vertices.iter().map(|p| p - centre).collect();
    let n = v.len();
    let Some(first) = directions.first() else {
        return Vec::new();
    };
    let mut k = (0..n)
        .max_by(|&a, &b| v[a].dot(first).total_cmp(&v[b].dot(first)))
        .unwrap_or(0);
    directions
        .iter()
        .map(|u| {
            let mut steps = 0;
            while steps < n && v[(k + 1) % n].dot(u) >= v[k].dot(u) {
                k = (k + 1) % n;
                steps += 1;
            }
            v.get(k).map_or(f64::INFINITY, |p| p.dot(u))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::super::reference::intersect_half_planes_reference;
    use super::super::sweep::pseudo_angle;
    use super::super::{HalfPlane, Intersection};
    use super::*;

    fn cross(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
        a.x * b.y - a.y * b.x
    }

    /// Every direction lies on the arc from its bucket's first boundary to the next (angles
    /// from atan2, independent of the key), including the bucket across the wrap.
    #[test]
    fn a_direction_lies_between_its_buckets_boundaries() {
        let table = buckets();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut angles: Vec<f64> = (0..20_000)
            .map(|_| rng.random_range(-std::f64::consts::PI..std::f64::consts::PI))
            .collect();
        // The boundaries themselves and the four axes.
        angles.extend((0..=BUCKETS).map(|j| {
            let u = table.boundaries[j];
            u.y.atan2(u.x)
        }));
        angles.extend([0.0, 0.5, 1.0, 1.5, -0.5].map(|q| q * std::f64::consts::PI));
        for angle in angles {
            let d = Vector2::new(angle.cos(), angle.sin());
            let j = bucket_of(pseudo_angle(d.x, d.y));
            let (from, to) = (table.boundaries[j], table.boundaries[j + 1]);
            assert!(
                cross(from, d) >= -1e-12 && cross(d, to) >= -1e-12 && from.dot(&d) > 0.0,
                "angle {angle} in bucket {j}"
            );
        }
    }

    /// The filter of a prefix's seed drops only lines that contain the whole intersection
    /// (checked on the reference polygon's vertices), and on the estimator-like lines most
    /// of those after the prefix.
    #[test]
    fn the_streaming_filter_drops_only_redundant_lines() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for round in 0..6 {
            let centre = Vector2::new(rng.random_range(-50.0..50.0), rng.random_range(-5.0..5.0));
            let planes: Vec<HalfPlane> = (0..4_000)
                .map(|tag| {
                    let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    let normal = Vector2::new(angle.cos(), angle.sin());
                    let slack = 2.0 - rng.random_range(-1.5..1.5);
                    HalfPlane {
                        normal,
                        offset: slack + normal.dot(&centre),
                        tag,
                    }
                })
                .collect();
            let lines: Vec<Line> = planes
                .iter()
                .map(|h| Line::new(h.normal.x, h.normal.y, h.offset, h.tag))
                .collect();
            let Intersection::Bounded(omega) = intersect_half_planes_reference(&planes) else {
                panic!("bounded by construction");
            };
            let origin = if round % 2 == 0 {
                Vector2::zeros()
            } else {
                centre
            };
            let filter = Filter::of_seed(&lines[..256], origin).expect("a bounded seed");
            let mut dropped = 0;
            for line in &lines[256..] {
                if !filter.keeps(line.key, line.nx, line.ny, line.b) {
                    dropped += 1;
                    for v in &omega.vertices {
                        assert!(line.nx * v.x + line.ny * v.y <= line.b + 1e-9);
                    }
                }
            }
            assert!(dropped > 3_000, "dropped {dropped} of 3 744");
        }
    }
}
