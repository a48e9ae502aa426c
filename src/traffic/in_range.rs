//! Expected equipped vehicles within range of many points of one time bin, for pricing a map
//! before it runs ([`super::map`]).
//!
//! A prediction at local point `x` sums `mean_vehicles` over the bin's cells whose centres
//! lie within `radius_m` of `x` ([`super::predict::neighbourhood`], one pass over the bin).
//! A map prices every one of its cells this way, so the bin is indexed once: its cells by
//! row, each row's columns sorted with prefix sums. A query visits the rows within the radius
//! and finds each row's cells inside the disc by binary search with the *same* test,
//! `(x_c − east)² + (y_c − north)² ≤ r²`, so it selects the same cells as the prediction.
//! Only the order of the additions differs (the sum may differ in its last bits).
//!
//! Cost: building is a sort of the bin's cells; a query is `O(rows in range · log cells per
//! row)`, at most 2·radius/cell size + 1 rows.

use super::distribution::{Grid, TimeBin};

/// One row of a bin: its index and, sorted by column, the columns and the running sums of
/// their `mean_vehicles` (`prefix[j]` = sum of the first `j`).
struct Row {
    cy: u16,
    columns: Vec<u16>,
    prefix: Vec<f64>,
}

/// A time bin's cells indexed by row (module documentation).
pub struct InRangeSums<'a> {
    grid: &'a Grid,
    rows: Vec<Row>,
}

impl<'a> InRangeSums<'a> {
    /// Indexes `bin` on `grid`.
    pub fn new(grid: &'a Grid, bin: &TimeBin) -> Self {
        let mut cells: Vec<(u16, u16, f64)> = bin
            .cells
            .iter()
            .map(|c| (c.cy, c.cx, c.mean_vehicles))
            .collect();
        cells.sort_by_key(|&(cy, cx, _)| (cy, cx));
        let mut rows: Vec<Row> = Vec::new();
        for (cy, cx, mean) in cells {
            match rows.last_mut() {
                Some(row) if row.cy == cy => {
                    let last = row.prefix.last().copied().unwrap_or(0.0);
                    row.columns.push(cx);
                    row.prefix.push(last + mean);
                }
                _ => rows.push(Row {
                    cy,
                    columns: vec![cx],
                    prefix: vec![0.0, mean],
                }),
            }
        }
        InRangeSums { grid, rows }
    }

    /// `Σ mean_vehicles` over the cells whose centres lie within `radius_m` of local point
    /// (east, north), metres.
    pub fn equipped(&self, east: f64, north: f64, radius_m: f64) -> f64 {
        let r2 = radius_m * radius_m;
        let size = self.grid.cell_size_m;
        // Rows whose centre y = (cy + 0.5)·size lies within the radius (one row of slack on
        // either side; the disc test below decides).
        let lowest = ((north - radius_m) / size - 1.5).floor();
        let first = if lowest <= 0.0 {
            0
        } else {
            self.rows.partition_point(|row| f64::from(row.cy) < lowest)
        };
        let mut total = 0.0;
        for row in &self.rows[first..] {
            let (_, cy) = self.grid.cell_centre(0, row.cy);
            let dy2 = (cy - north).powi(2);
            if cy - north > radius_m + size {
                break;
            }
            if dy2 > r2 {
                continue;
            }
            let inside = |cx: u16| {
                let (x, _) = self.grid.cell_centre(cx, row.cy);
                (x - east).powi(2) + dy2 <= r2
            };
            let centre_x = |cx: u16| self.grid.cell_centre(cx, row.cy).0;
            // Inside the disc is one run of columns: before it every column is west of `east`
            // and outside, after it every column is east of `east` and outside.
            let lo = row
                .columns
                .partition_point(|&cx| centre_x(cx) < east && !inside(cx));
            let hi = row
                .columns
                .partition_point(|&cx| centre_x(cx) <= east || inside(cx));
            if hi > lo {
                total += row.prefix[hi] - row.prefix[lo];
            }
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traffic::distribution::CellStats;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The sum by the prediction's own test, one pass over the cells.
    fn brute_force(grid: &Grid, bin: &TimeBin, east: f64, north: f64, radius: f64) -> f64 {
        bin.cells
            .iter()
            .filter(|c| {
                let (x, y) = grid.cell_centre(c.cx, c.cy);
                (x - east).powi(2) + (y - north).powi(2) <= radius * radius
            })
            .map(|c| c.mean_vehicles)
            .sum()
    }

    #[test]
    fn sums_match_a_pass_over_every_cell() {
        let coverage = crate::traffic::BoundingBox {
            min_lat: 42.25,
            min_lon: -83.8,
            max_lat: 42.31,
            max_lon: -83.69,
        };
        let grid = Grid::new(&coverage, 100.0);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // A sparse 80 × 60 grid in random order, with cells exactly on the disc's edge too.
        let mut cells = Vec::new();
        for cx in 0..80u16 {
            for cy in 0..60u16 {
                if rng.random::<f64>() < 0.4 {
                    cells.push(CellStats {
                        cx,
                        cy,
                        mean_vehicles: rng.random_range(0.0..3.0),
                        heading_profile: 0,
                    });
                }
            }
        }
        let n = cells.len();
        for i in (1..n).rev() {
            cells.swap(i, rng.random_range(0..=i));
        }
        let bin = TimeBin {
            days_observed: 1,
            cells,
        };
        let sums = InRangeSums::new(&grid, &bin);
        let mut points: Vec<(f64, f64, f64)> = (0..300)
            .map(|_| {
                (
                    rng.random_range(-500.0..8500.0),
                    rng.random_range(-500.0..6500.0),
                    rng.random_range(0.0..2500.0),
                )
            })
            .collect();
        // Centred on a cell centre with a radius of exactly 3 cells: cells on the circle.
        points.push((2050.0, 1050.0, 300.0));
        points.push((50.0, 50.0, 0.0));
        for (east, north, radius) in points {
            let want = brute_force(&grid, &bin, east, north, radius);
            let got = sums.equipped(east, north, radius);
            assert!(
                (got - want).abs() <= 1e-9 * want.max(1.0),
                "({east}, {north}, {radius}): {got} vs {want}"
            );
        }
    }
}
