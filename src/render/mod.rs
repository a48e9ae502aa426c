//! Rendering of domain results into the formats people look at: the accuracy map as PNG
//! ([`png`]) or GeoJSON ([`geojson`]), and the line charts of `simulate` and `report` as SVG
//! ([`chart`]). The domain modules compute; nothing in them knows an image format.
//!
//! [`ColourScale`] maps an RMS error in metres onto the colour ramp [`colour`]: either a fixed
//! range `[0, scale_m]`, or a range taken from the map's own data ([`ColourScale::auto`]), so
//! that a daytime map whose cells all lie between 0.3 and 0.5 m is not drawn in one shade.

pub mod canvas;
pub mod chart;
pub mod geojson;
pub mod png;

use crate::traffic::map::AccuracyMap;

/// Errors of the rendering layer, each with a stable [`RenderError::code`].
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A rendering option out of range (a client error).
    #[error("invalid parameter {name}: {message}")]
    InvalidOption { name: &'static str, message: String },
    /// The encoder failed (a bug, or out of memory).
    #[error("{format} encoding failed: {message}")]
    Encoding {
        format: &'static str,
        message: String,
    },
}

impl RenderError {
    /// Stable machine-readable error code.
    pub fn code(&self) -> &'static str {
        match self {
            RenderError::InvalidOption { .. } => "invalid_parameter",
            RenderError::Encoding { .. } => "internal",
        }
    }
}

/// Where a [`ColourScale`]'s range comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScaleSource {
    /// From the map's observable cells: their 5th to 95th percentile, widened to round ticks.
    Auto,
    /// `[0, scale_m]`, given by the caller.
    Fixed,
}

/// A linear colour scale over `[min_m, max_m]` metres: blue at `min_m`, red at `max_m`;
/// values beyond either end take the end colour.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColourScale {
    pub min_m: f64,
    pub max_m: f64,
    /// Distance between labelled ticks, metres (ticks at `min_m + i·tick_m`).
    pub tick_m: f64,
    pub source: ScaleSource,
    /// Some observable cell lies below `min_m` (drawn in the end colour).
    pub below: bool,
    /// Some observable cell lies above `max_m` (drawn in the end colour).
    pub above: bool,
}

/// Default top of a fixed colour scale, metres.
pub const DEFAULT_SCALE_M: f64 = 1.0;
/// Percentiles of the observable cells that bound an automatic scale.
pub const AUTO_PERCENTILES: (f64, f64) = (0.05, 0.95);

/// The smallest of 1, 2, 2.5 and 5 × 10^k that is at least `raw` (> 0).
pub(crate) fn nice_step(raw: f64) -> f64 {
    let magnitude = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|&step| step >= raw * (1.0 - 1e-9))
        .unwrap_or(10.0 * magnitude)
}

/// The `q`-quantile (0..1) of sorted values, by linear interpolation.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let position = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (position.floor() as usize, position.ceil() as usize);
    sorted[lo] + (position - lo as f64) * (sorted[hi] - sorted[lo])
}

impl ColourScale {
    /// Checks the top of a fixed scale: finite and > 0 metres.
    pub fn check_top(scale_m: f64) -> Result<(), RenderError> {
        if !(scale_m.is_finite() && scale_m > 0.0) {
            return Err(RenderError::InvalidOption {
                name: "scale_m",
                message: format!("must be > 0 m, got {scale_m}"),
            });
        }
        Ok(())
    }

    /// `[0, scale_m]` (`scale_m` finite and > 0).
    pub fn fixed(scale_m: f64, map: &AccuracyMap) -> Result<Self, RenderError> {
        Self::check_top(scale_m)?;
        let mut scale = Self {
            min_m: 0.0,
            max_m: scale_m,
            tick_m: nice_step(scale_m / 4.0),
            source: ScaleSource::Fixed,
            below: false,
            above: false,
        };
        scale.mark_clipping(map);
        Ok(scale)
    }

    /// From the observable cells: the 5th and 95th percentiles of their RMS, widened outward
    /// to multiples of a round tick step (about 4 intervals), at least 0.02 m wide. A map
    /// without observable cells gets `[0, 1]` m.
    pub fn auto(map: &AccuracyMap) -> Self {
        Self::auto_over(&[map])
    }

    /// [`ColourScale::auto`] over the observable cells of several maps (one scale for maps
    /// that are to be compared).
    pub fn auto_over(maps: &[&AccuracyMap]) -> Self {
        let mut values: Vec<f64> = maps.iter().flat_map(|m| observable_rms(m)).collect();
        values.sort_by(f64::total_cmp);
        let (lo, hi) = if values.is_empty() {
            (0.0, DEFAULT_SCALE_M)
        } else {
            let (lo, hi) = (
                quantile(&values, AUTO_PERCENTILES.0),
                quantile(&values, AUTO_PERCENTILES.1),
            );
            let centre = 0.5 * (lo + hi);
            if hi - lo < 0.02 {
                ((centre - 0.01).max(0.0), (centre - 0.01).max(0.0) + 0.02)
            } else {
                (lo, hi)
            }
        };
        let tick_m = nice_step((hi - lo) / 4.0);
        // Rounded to 1e-12 m so that 6 × 0.05 prints, and compares, as 0.3.
        let round = |x: f64| (x * 1e12).round() / 1e12;
        let min_m = round((lo / tick_m + 1e-9).floor() * tick_m);
        let max_m = round(((hi / tick_m - 1e-9).ceil() * tick_m).max(min_m + tick_m));
        let mut scale = Self {
            min_m,
            max_m,
            tick_m,
            source: ScaleSource::Auto,
            below: false,
            above: false,
        };
        for map in maps {
            scale.mark_clipping(map);
        }
        scale
    }

    fn mark_clipping(&mut self, map: &AccuracyMap) {
        for rms in observable_rms(map) {
            self.below |= rms < self.min_m - 1e-9;
            self.above |= rms > self.max_m + 1e-9;
        }
    }

    /// Position of `rms_m` on the ramp, clamped to [0, 1].
    pub fn position(&self, rms_m: f64) -> f64 {
        ((rms_m - self.min_m) / (self.max_m - self.min_m)).clamp(0.0, 1.0)
    }

    /// The labelled tick values, `min_m` to `max_m` inclusive.
    pub fn ticks(&self) -> Vec<f64> {
        let count = ((self.max_m - self.min_m) / self.tick_m).round() as usize;
        (0..=count.min(20))
            .map(|i| self.min_m + i as f64 * self.tick_m)
            .collect()
    }
}

/// RMS of the cells drawn in colour (observable ones).
fn observable_rms(map: &AccuracyMap) -> impl Iterator<Item = f64> + '_ {
    map.cells
        .iter()
        .filter(|c| c.observable)
        .filter_map(|c| c.rms_m)
}

/// Blue → cyan → green → yellow → red for `x` in [0, 1] (clamped).
pub fn colour(x: f64) -> [u8; 3] {
    let x = x.clamp(0.0, 1.0);
    let stops: [(f64, [f64; 3]); 5] = [
        (0.0, [0.0, 0.0, 255.0]),
        (0.25, [0.0, 200.0, 255.0]),
        (0.5, [0.0, 200.0, 0.0]),
        (0.75, [255.0, 220.0, 0.0]),
        (1.0, [220.0, 0.0, 0.0]),
    ];
    for w in stops.windows(2) {
        let ((a, ca), (b, cb)) = (w[0], w[1]);
        if x <= b {
            let t = (x - a) / (b - a);
            let mut out = [0u8; 3];
            for i in 0..3 {
                out[i] = (ca[i] + t * (cb[i] - ca[i])).round() as u8;
            }
            return out;
        }
    }
    [220, 0, 0]
}

/// A number for a label: at most `decimals` decimals, trailing zeros dropped.
pub fn label_number(value: f64, decimals: usize) -> String {
    let text = format!("{value:.decimals$}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::traffic::distribution::BoundingBox;
    use crate::traffic::map::MapCell;
    use crate::traffic::predict::PredictParams;

    /// A `cols × rows` map whose cell (col, row) has RMS `rms(col, row)` (`None`:
    /// unobservable), spanning 0.01° per cell from (42°, −84°).
    pub(crate) fn map_with(
        cols: u32,
        rows: u32,
        rms: impl Fn(u32, u32) -> Option<f64>,
    ) -> AccuracyMap {
        let cells = (0..rows)
            .flat_map(|row| (0..cols).map(move |col| (col, row)))
            .map(|(col, row)| {
                let r = rms(col, row);
                MapCell {
                    col,
                    row,
                    min_lat: 42.0 + 0.01 * f64::from(row),
                    min_lon: -84.0 + 0.01 * f64::from(col),
                    max_lat: 42.01 + 0.01 * f64::from(row),
                    max_lon: -83.99 + 0.01 * f64::from(col),
                    rms_m: r,
                    unobservable_fraction: if r.is_some() { 0.0 } else { 1.0 },
                    n_vehicles: 10,
                    observable: r.is_some(),
                }
            })
            .collect();
        AccuracyMap {
            cols,
            rows,
            cell_m: 400.0,
            cap_m: 3.0,
            extent: BoundingBox {
                min_lat: 42.0,
                min_lon: -84.0,
                max_lat: 42.0 + 0.01 * f64::from(rows),
                max_lon: -84.0 + 0.01 * f64::from(cols),
            },
            params: PredictParams::default(),
            cells,
            time_bin: None,
            distribution: "test".into(),
        }
    }

    #[test]
    fn nice_steps_and_quantiles() {
        assert_eq!(nice_step(0.04), 0.05);
        assert_eq!(nice_step(0.05), 0.05);
        assert_eq!(nice_step(0.21), 0.25);
        assert_eq!(nice_step(0.3), 0.5);
        assert_eq!(nice_step(7.0), 10.0);
        assert_eq!(quantile(&[0.0, 1.0, 2.0, 3.0, 4.0], 0.5), 2.0);
        assert!((quantile(&[0.0, 10.0], 0.05) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn auto_scale_spans_the_data_with_round_ends() {
        // A daytime-like map: 0.30 .. 0.49 m in 0.01 m steps, plus one outlier at 2.5 m.
        let map = map_with(21, 1, |col, _| {
            Some(if col == 20 {
                2.5
            } else {
                0.30 + 0.01 * f64::from(col)
            })
        });
        let s = ColourScale::auto(&map);
        assert_eq!(s.source, ScaleSource::Auto);
        // p5 = 0.31, p95 = 0.49; step nice(0.045) = 0.05 → [0.30, 0.50].
        assert!((s.min_m - 0.30).abs() < 1e-12, "{s:?}");
        assert!((s.max_m - 0.50).abs() < 1e-12, "{s:?}");
        assert!((s.tick_m - 0.05).abs() < 1e-12);
        assert_eq!(s.ticks().len(), 5);
        assert!(s.above && !s.below, "the 2.5 m outlier lies above");
        // Most cells are spread over the ramp instead of one shade.
        let shades: std::collections::BTreeSet<[u8; 3]> = map
            .cells
            .iter()
            .map(|c| colour(s.position(c.rms_m.unwrap())))
            .collect();
        assert!(shades.len() >= 15, "{}", shades.len());
        // The fixed default scale puts the same cells in a quarter of the ramp.
        let fixed = ColourScale::fixed(DEFAULT_SCALE_M, &map).unwrap();
        assert!(fixed.position(0.49) < 0.5 && fixed.position(0.30) > 0.25);
        assert!(fixed.above);
    }

    #[test]
    fn degenerate_and_empty_maps_get_a_usable_scale() {
        let flat = map_with(3, 3, |_, _| Some(0.4));
        let s = ColourScale::auto(&flat);
        assert!(s.min_m <= 0.4 && s.max_m >= 0.4, "{s:?}");
        assert!(s.max_m - s.min_m >= 0.02 - 1e-9, "{s:?}");
        let empty = map_with(3, 3, |_, _| None);
        let s = ColourScale::auto(&empty);
        assert_eq!((s.min_m, s.max_m), (0.0, DEFAULT_SCALE_M));
        assert!(ColourScale::fixed(0.0, &empty).is_err());
        assert!(ColourScale::fixed(f64::NAN, &empty).is_err());
    }

    #[test]
    fn labels_drop_trailing_zeros() {
        assert_eq!(label_number(1.0, 2), "1");
        assert_eq!(label_number(0.5, 2), "0.5");
        assert_eq!(label_number(1.25, 2), "1.25");
        assert_eq!(label_number(42.2197, 4), "42.2197");
        assert_eq!(label_number(1500.0, 0), "1500");
    }

    #[test]
    fn ramp_ends_and_middle() {
        assert_eq!(colour(0.0), [0, 0, 255]);
        assert_eq!(colour(0.5), [0, 200, 0]);
        assert_eq!(colour(1.0), [220, 0, 0]);
        assert_eq!(colour(7.0), [220, 0, 0]);
    }
}
