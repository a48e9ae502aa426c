//! Way segmentation: every pair of consecutive nodes of a road is a segment; its length and
//! bearing go, cut exactly at the cell boundaries, into the heading histograms of the cells it
//! crosses.
//!
//! **Bearing and length.** For a segment from (φ₁, λ₁) to (φ₂, λ₂), with φₘ the mean latitude,
//! `east = Δλ · N(φₘ) cos φₘ` and `north = Δφ · M(φₘ)` (WGS84 radii of curvature, radians),
//! `length = √(east² + north²)` metres and `bearing = atan2(east, north)` in degrees clockwise
//! from true north, in [0, 360): the BSM `Heading` convention. For segments under 1 km the
//! error against the geodesic is below 1e-7 relative. A direction of travel against the node
//! order adds `bearing + 180°`.
//!
//! **Cells.** The segment is mapped into the distribution's grid plane
//! ([`crate::traffic::distribution::Grid`]) and walked cell by cell (Amanatides–Woo): the
//! fraction of the segment inside each cell times its length is that cell's share, so the
//! shares add up to the segment's length and a cell gets exactly the road length inside it.
//!
//! **Determinism.** Weights are accumulated as integers (1e-3 vehicle-metres per day; road
//! lengths in millimetres), each contribution rounded once, so the sums do not depend on the
//! order of addition and the result does not depend on the thread count.
//!
//! Segments of zero length (repeated nodes) are counted and skipped; so are segments over
//! [`MAX_SEGMENT_M`] (a data error; it bounds the cell walk) and segments with a node that the
//! file does not contain.

use rustc_hash::FxHashMap as HashMap;

use serde::Serialize;

use super::network::RoadNetwork;
use super::tags::{RoadClass, Travel, CLASS_COUNT};
use crate::traffic::distribution::{Grid, HEADING_BINS};

/// Longest segment accepted, metres.
pub const MAX_SEGMENT_M: f64 = 20_000.0;
/// Heading weights are stored in units of 1e-3 vehicle-metres per day.
pub const WEIGHT_SCALE: f64 = 1000.0;

const WGS84_A: f64 = 6_378_137.0;
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// Length (m) and bearing (degrees clockwise from north, [0, 360)) of a short segment.
pub fn segment_length_bearing(a: (f64, f64), b: (f64, f64)) -> (f64, f64) {
    let phi = (0.5 * (a.0 + b.0)).to_radians();
    let (sin, cos) = phi.sin_cos();
    // w^(3/2) as w·√w: one square root serves both radii.
    let w = 1.0 - WGS84_E2 * sin * sin;
    let root = w.sqrt();
    let prime_vertical = WGS84_A / root;
    let meridian = WGS84_A * (1.0 - WGS84_E2) / (w * root);
    let east = (b.1 - a.1).to_radians() * prime_vertical * cos;
    let north = (b.0 - a.0).to_radians() * meridian;
    let bearing = east.atan2(north).to_degrees().rem_euclid(360.0);
    // Segments are at most MAX_SEGMENT_M, so the plain root cannot overflow.
    ((east * east + north * north).sqrt(), bearing)
}

/// The 10° bin of a bearing: bin `b` covers [10b, 10b + 10).
pub fn heading_bin(bearing_deg: f64) -> usize {
    let b = (bearing_deg.rem_euclid(360.0) / (360.0 / HEADING_BINS as f64)) as usize;
    if b >= HEADING_BINS {
        0
    } else {
        b
    }
}

/// What the roads put into one cell.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CellRoad {
    /// Vehicle-metres per day by heading bin, in units of 1e-3 ([`WEIGHT_SCALE`]).
    pub heading: [u64; HEADING_BINS],
    /// Road length by class (one count per way, whatever its directions), millimetres.
    pub length_mm: [u64; CLASS_COUNT],
}

impl Default for CellRoad {
    fn default() -> Self {
        Self {
            heading: [0; HEADING_BINS],
            length_mm: [0; CLASS_COUNT],
        }
    }
}

impl CellRoad {
    fn add(&mut self, o: &CellRoad) {
        self.heading
            .iter_mut()
            .zip(&o.heading)
            .for_each(|(a, b)| *a += b);
        self.length_mm
            .iter_mut()
            .zip(&o.length_mm)
            .for_each(|(a, b)| *a += b);
    }

    /// The heading histogram in vehicle-metres per day.
    pub fn heading_weights(&self) -> Vec<f64> {
        self.heading
            .iter()
            .map(|&w| w as f64 / WEIGHT_SCALE)
            .collect()
    }

    /// Total vehicle-metres per day.
    pub fn total_weight(&self) -> f64 {
        self.heading.iter().sum::<u64>() as f64 / WEIGHT_SCALE
    }
}

/// Segmentation counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SegmentCounts {
    pub segments: u64,
    pub zero_length: u64,
    pub too_long: u64,
    /// Segments with a node missing from the file.
    pub missing_node: u64,
    /// Road length inside the grid, by class, millimetres.
    pub length_in_grid_mm: [u64; CLASS_COUNT],
    /// Road length outside the grid, millimetres.
    pub length_outside_mm: u64,
    /// Length of roads whose half-width comes from a `width` tag, millimetres (in grid).
    pub width_tagged_mm: u64,
    /// Σ half-width (mm) × length (m) over roads in the grid, for the length-weighted mean.
    pub half_width_mm_times_m: u64,
}

impl SegmentCounts {
    fn add(&mut self, o: &SegmentCounts) {
        self.segments += o.segments;
        self.zero_length += o.zero_length;
        self.too_long += o.too_long;
        self.missing_node += o.missing_node;
        for (a, b) in self.length_in_grid_mm.iter_mut().zip(&o.length_in_grid_mm) {
            *a += b;
        }
        self.length_outside_mm += o.length_outside_mm;
        self.width_tagged_mm += o.width_tagged_mm;
        self.half_width_mm_times_m += o.half_width_mm_times_m;
    }

    /// Length-weighted mean lane half-width over the roads in the grid, metres.
    pub fn mean_half_width_m(&self) -> Option<f64> {
        let metres = self.length_in_grid_mm.iter().sum::<u64>() as f64 / 1000.0;
        (metres > 0.0).then(|| self.half_width_mm_times_m as f64 / 1000.0 / metres)
    }
}

/// The roads of a network on a grid: one [`CellRoad`] per cell with roads, keyed by
/// `cy · nx + cx`, in key order.
#[derive(Debug, Clone)]
pub struct CellRoads {
    pub grid: Grid,
    pub cells: Vec<(u32, CellRoad)>,
    pub counts: SegmentCounts,
}

impl CellRoads {
    /// (cx, cy) of a key.
    pub fn cell_of_key(&self, key: u32) -> (u16, u16) {
        ((key % self.grid.nx) as u16, (key / self.grid.nx) as u16)
    }

    /// The cell at (cx, cy), if it has roads.
    pub fn get(&self, cx: u16, cy: u16) -> Option<&CellRoad> {
        let key = u32::from(cy) * self.grid.nx + u32::from(cx);
        self.cells
            .binary_search_by_key(&key, |(k, _)| *k)
            .ok()
            .map(|i| &self.cells[i].1)
    }
}

/// Walks the segment from `a` to `b` (grid-plane metres) and calls `emit(cx, cy, fraction)`
/// for every cell it crosses; returns the fraction outside the grid.
fn walk_cells(grid: &Grid, a: (f64, f64), b: (f64, f64), mut emit: impl FnMut(u32, f64)) -> f64 {
    let s = grid.cell_size_m;
    let (x0, y0, x1, y1) = (a.0 / s, a.1 / s, b.0 / s, b.1 / s);
    let (dx, dy) = (x1 - x0, y1 - y0);
    let (mut ix, mut iy) = (x0.floor(), y0.floor());
    let (step_x, step_y) = (dx.signum(), dy.signum());
    let boundary = |i: f64, start: f64, d: f64| {
        if d > 0.0 {
            (i + 1.0 - start) / d
        } else if d < 0.0 {
            (i - start) / d
        } else {
            f64::INFINITY
        }
    };
    let (mut t_max_x, mut t_max_y) = (boundary(ix, x0, dx), boundary(iy, y0, dy));
    let t_delta_x = if dx != 0.0 {
        1.0 / dx.abs()
    } else {
        f64::INFINITY
    };
    let t_delta_y = if dy != 0.0 {
        1.0 / dy.abs()
    } else {
        f64::INFINITY
    };
    let steps = (x1.floor() - ix).abs() + (y1.floor() - iy).abs() + 2.0;
    let (nx, ny) = (f64::from(grid.nx), f64::from(grid.ny));
    let mut t = 0.0;
    let mut outside = 0.0;
    for _ in 0..steps as u64 {
        let next = t_max_x.min(t_max_y).min(1.0);
        let fraction = next - t;
        if fraction > 0.0 {
            if ix >= 0.0 && iy >= 0.0 && ix < nx && iy < ny {
                emit(iy as u32 * grid.nx + ix as u32, fraction);
            } else {
                outside += fraction;
            }
        }
        if next >= 1.0 {
            break;
        }
        t = next;
        if t_max_x <= t_max_y {
            ix += step_x;
            t_max_x += t_delta_x;
        } else {
            iy += step_y;
            t_max_y += t_delta_y;
        }
    }
    outside
}

fn rasterise_ways(
    network: &RoadNetwork,
    ways: &[super::network::RoadWay],
    grid: &Grid,
) -> (HashMap<u32, CellRoad>, SegmentCounts) {
    let mut cells: HashMap<u32, CellRoad> = HashMap::default();
    let mut counts = SegmentCounts::default();
    for way in ways {
        let refs = network.way_refs(way);
        let attrs = &way.attrs;
        let class = attrs.class.index();
        let weight = attrs.daily_per_direction;
        let half_width_mm = (attrs.half_width_m * 1000.0).round() as u64;
        // The previous node: (lat, lon) degrees and grid-plane metres; the last node found
        // (its index is where the search for the next one starts).
        let mut previous: Option<((f64, f64), (f64, f64))> = None;
        let mut hint = network.nodes.len() / 2;
        for (i, &id) in refs.iter().enumerate() {
            let here = network.nodes.get_near(id, hint).map(|(p, index)| {
                hint = index;
                (p, grid.to_local(p.0, p.1))
            });
            if i > 0 {
                counts.segments += 1;
            }
            let (Some((a, pa)), Some((b, pb))) = (previous, here) else {
                if i > 0 {
                    counts.missing_node += 1;
                }
                previous = here;
                continue;
            };
            previous = here;
            let (length, bearing) = segment_length_bearing(a, b);
            if !(length >= 1e-3) {
                counts.zero_length += 1;
                continue;
            }
            if length > MAX_SEGMENT_M {
                counts.too_long += 1;
                continue;
            }
            let bins = match attrs.travel {
                Travel::Forward => [Some(heading_bin(bearing)), None],
                Travel::Backward => [Some(heading_bin(bearing + 180.0)), None],
                Travel::Both => [
                    Some(heading_bin(bearing)),
                    Some(heading_bin(bearing + 180.0)),
                ],
            };
            let outside = walk_cells(grid, pa, pb, |key, fraction| {
                let metres = fraction * length;
                let cell = cells.entry(key).or_default();
                let w = (metres * weight * WEIGHT_SCALE).round() as u64;
                for bin in bins.iter().flatten() {
                    cell.heading[*bin] += w;
                }
                let mm = (metres * 1000.0).round() as u64;
                cell.length_mm[class] += mm;
                counts.length_in_grid_mm[class] += mm;
                counts.half_width_mm_times_m += (half_width_mm as f64 * metres).round() as u64;
                if attrs.width_tagged {
                    counts.width_tagged_mm += mm;
                }
            });
            counts.length_outside_mm += (outside * length * 1000.0).round() as u64;
        }
    }
    (cells, counts)
}

/// Segments every road of `network` onto `grid`, on up to `threads` threads.
pub fn rasterise(network: &RoadNetwork, grid: &Grid, threads: usize) -> CellRoads {
    let threads = threads.clamp(1, network.ways.len().max(1));
    let chunk = network.ways.len().div_ceil(threads).max(1);
    let partials: Vec<(HashMap<u32, CellRoad>, SegmentCounts)> = std::thread::scope(|scope| {
        let handles: Vec<_> = network
            .ways
            .chunks(chunk)
            .map(|ways| scope.spawn(move || rasterise_ways(network, ways, grid)))
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("segmentation thread panicked"))
            .collect()
    });
    let mut merged: HashMap<u32, CellRoad> = HashMap::default();
    let mut counts = SegmentCounts::default();
    for (cells, c) in partials {
        counts.add(&c);
        for (key, cell) in cells {
            merged.entry(key).or_default().add(&cell);
        }
    }
    let mut cells: Vec<(u32, CellRoad)> = merged.into_iter().collect();
    cells.sort_by_key(|(k, _)| *k);
    CellRoads {
        grid: *grid,
        cells,
        counts,
    }
}

/// The class with the most road length in a cell.
pub fn dominant_class(cell: &CellRoad) -> RoadClass {
    let i = (0..CLASS_COUNT)
        .max_by_key(|&i| (cell.length_mm[i], std::cmp::Reverse(i)))
        .unwrap_or(0);
    super::tags::CLASSES[i]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traffic::BoundingBox;

    fn grid() -> Grid {
        Grid::new(
            &BoundingBox {
                min_lat: 42.0,
                min_lon: -84.0,
                max_lat: 42.05,
                max_lon: -83.95,
            },
            200.0,
        )
    }

    #[test]
    fn walk_splits_exactly_at_boundaries() {
        let g = grid();
        // From (150, 50) to (650, 250): crosses x = 200, 400, 600 and y = 200.
        let mut pieces = Vec::new();
        let outside = walk_cells(&g, (150.0, 50.0), (650.0, 250.0), |k, f| {
            pieces.push((k, f))
        });
        assert_eq!(outside, 0.0);
        let total: f64 = pieces.iter().map(|p| p.1).sum();
        assert!((total - 1.0).abs() < 1e-12);
        // x = 200 at t = 0.1, y = 200 at t = 0.75, x = 400 at t = 0.5, x = 600 at t = 0.9.
        let nx = g.nx;
        let expected = [(0, 0.1), (1, 0.4), (2, 0.25), (nx + 2, 0.15), (nx + 3, 0.1)];
        assert_eq!(pieces.len(), expected.len(), "{pieces:?}");
        for ((k, f), (ek, ef)) in pieces.iter().zip(expected) {
            assert_eq!(*k, ek);
            assert!((f - ef).abs() < 1e-12, "{pieces:?}");
        }
        let outside = walk_cells(&g, (-100.0, 100.0), (100.0, 100.0), |_, _| {});
        assert!((outside - 0.5).abs() < 1e-12);
    }

    #[test]
    fn bearings_follow_the_bsm_convention() {
        let (l, b) = segment_length_bearing((42.0, -84.0), (42.001, -84.0));
        assert!(b.abs() < 1e-9 && (l - 111.08).abs() < 0.05, "{l} {b}");
        let (_, b) = segment_length_bearing((42.0, -84.0), (42.0, -83.999));
        assert!((b - 90.0).abs() < 1e-9);
        let (_, b) = segment_length_bearing((42.0, -84.0), (41.999, -84.001));
        assert!(b > 180.0 && b < 270.0);
        assert_eq!(heading_bin(359.999), 35);
        assert_eq!(heading_bin(360.0), 0);
        assert_eq!(heading_bin(185.0), 18);
    }
}
