//! Line charts as SVG (plotters), for the figures of `cmm-accuracy simulate` and `report`.
//!
//! What every chart gets, so that a figure reads on its own:
//! - tick labels on both axes, also on a log axis spanning less than a decade (1-2-5 ticks,
//!   or 1..9 × 10^k when those are too few);
//! - integers labelled as integers (`10`, not `10.0`);
//! - an axis range that holds every point, bar and marker (nothing is clipped);
//! - a missing value breaks the line instead of being bridged;
//! - distinct colours from the Tableau 10 palette, plus a marker shape per series.

use std::path::Path;

use std::ops::Range;

use plotters::coord::combinators::{IntoLogRange, LogCoord};
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{label_number, nice_step};

/// Tableau 10: ten colours that stay distinct from one another.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Linear or logarithmic axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    Linear,
    /// Positive values only; others are treated as missing.
    Log,
}

/// One series: `(x, y)` points, `None` where y is missing (the line breaks there).
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, Option<f64>)>,
    /// Index into [`PALETTE`]; series may share one (e.g. a value and its reference line).
    pub colour: usize,
    pub dashed: bool,
    /// Vertical error bars `(x, low, high)` in the series' colour.
    pub bars: Vec<(f64, f64, f64)>,
}

impl Series {
    /// A solid series in colour `colour`.
    pub fn new(name: impl Into<String>, colour: usize, points: Vec<(f64, Option<f64>)>) -> Self {
        Self {
            name: name.into(),
            points,
            colour,
            dashed: false,
            bars: Vec::new(),
        }
    }

    /// From defined points only.
    pub fn from_points(name: impl Into<String>, colour: usize, points: &[(f64, f64)]) -> Self {
        Self::new(
            name,
            colour,
            points.iter().map(|&(x, y)| (x, Some(y))).collect(),
        )
    }

    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }

    pub fn with_bars(mut self, bars: Vec<(f64, f64, f64)>) -> Self {
        self.bars = bars;
        self
    }
}

/// A vertical reference line across the whole plot, dashed, in a series colour.
#[derive(Debug, Clone)]
pub struct Vertical {
    pub name: String,
    pub x: f64,
    pub colour: usize,
}

/// Where the legend goes.
pub use plotters::chart::SeriesLabelPosition as LegendPosition;

/// A chart to draw.
#[derive(Debug, Clone)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_axis: Axis,
    pub y_axis: Axis,
    /// Start the y axis at 0 (linear axes only).
    pub y_from_zero: bool,
    /// Category names for x = 1, 2, …; `None`: numeric x.
    pub x_categories: Option<Vec<String>>,
    pub series: Vec<Series>,
    pub verticals: Vec<Vertical>,
    pub legend: LegendPosition,
    pub size: (u32, u32),
}

impl LineChart {
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            x_axis: Axis::Linear,
            y_axis: Axis::Linear,
            y_from_zero: false,
            x_categories: None,
            series: Vec::new(),
            verticals: Vec::new(),
            legend: LegendPosition::UpperRight,
            size: (900, 600),
        }
    }
}

/// A number for an axis label: integers without decimals, values below 1e-3 or from 1e4 on
/// in scientific notation, others with at most 4 significant decimals.
pub fn axis_label(value: f64) -> String {
    let magnitude = value.abs();
    if magnitude != 0.0 && !(1e-3..1e4).contains(&magnitude) {
        return format!("{value:.0e}");
    }
    if (value - value.round()).abs() < 1e-9 * magnitude.max(1.0) {
        return format!("{value:.0}");
    }
    let decimals = (4.0 - magnitude.log10().floor()).clamp(1.0, 6.0) as usize;
    label_number(value, decimals.min(6))
}

/// Ticks on a log axis over `[lo, hi]` (0 < lo < hi): 1-2-5 × 10^k, or every 1..9 × 10^k
/// when that gives fewer than 3, or only 10^k when it gives more than 12.
pub fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    let pick = |mantissas: &[f64]| -> Vec<f64> {
        (k0..=k1)
            .flat_map(|k| mantissas.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|&t| t >= lo * (1.0 - 1e-9) && t <= hi * (1.0 + 1e-9))
            .collect()
    };
    let ticks = pick(&[1.0, 2.0, 5.0]);
    if ticks.len() < 3 {
        return pick(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);
    }
    if ticks.len() > 12 {
        return pick(&[1.0]);
    }
    ticks
}

/// Ticks on a linear axis over `[lo, hi]`: multiples of a round step, about 6 of them.
pub fn linear_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let step = nice_step((hi - lo) / 6.0);
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    (first..=last)
        .map(|i| (i as f64 * step * 1e12).round() / 1e12)
        .collect()
}

/// The range of an axis that holds `values` with a margin.
fn range(
    values: impl Iterator<Item = f64>,
    axis: Axis,
    from_zero: bool,
    pad: f64,
) -> Option<(f64, f64)> {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite() && (axis == Axis::Linear || *v > 0.0)) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return None;
    }
    Some(match axis {
        Axis::Log => {
            let (lo, hi) = if hi / lo < 1.5 {
                (lo / 1.2, hi * 1.2)
            } else {
                (lo, hi)
            };
            let ratio = (hi / lo).powf(pad);
            (lo / ratio, hi * ratio)
        }
        Axis::Linear => {
            let lo = if from_zero { lo.min(0.0) } else { lo };
            let span = if hi > lo { hi - lo } else { hi.abs().max(1.0) };
            let lo = if from_zero && lo >= 0.0 {
                0.0
            } else {
                lo - pad * span
            };
            (lo, hi + pad * span)
        }
    })
}

fn failed(path: &Path, e: impl std::fmt::Display) -> String {
    format!("plot {}: {e}", path.display())
}

/// Draws `chart` into an SVG file at `path`.
pub fn write_svg(path: &Path, chart: &LineChart) -> Result<(), String> {
    let ys = chart.series.iter().flat_map(|s| {
        s.points
            .iter()
            .filter_map(|p| p.1)
            .chain(s.bars.iter().flat_map(|b| [b.1, b.2]))
    });
    let (y0, y1) = range(ys, chart.y_axis, chart.y_from_zero, 0.08)
        .ok_or_else(|| failed(path, "nothing to plot"))?;
    let (x0, x1) = match &chart.x_categories {
        Some(c) => (0.5, c.len() as f64 + 0.5),
        None => {
            let xs = chart
                .series
                .iter()
                .flat_map(|s| s.points.iter().map(|p| p.0))
                .chain(chart.verticals.iter().map(|v| v.x));
            range(xs, chart.x_axis, false, 0.03).ok_or_else(|| failed(path, "no x values"))?
        }
    };
    let x_ticks = match (&chart.x_categories, chart.x_axis) {
        (Some(c), _) => (1..=c.len()).map(|i| i as f64).collect(),
        (None, Axis::Log) => log_ticks(x0, x1),
        (None, Axis::Linear) => linear_ticks(x0, x1),
    };
    let y_ticks = match chart.y_axis {
        Axis::Log => log_ticks(y0, y1),
        Axis::Linear => linear_ticks(y0, y1),
    };
    let root = SVGBackend::new(path, chart.size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| failed(path, e))?;
    let x = TickedAxis::new(chart.x_axis, x0, x1, x_ticks);
    let y = TickedAxis::new(chart.y_axis, y0, y1, y_ticks);
    let result = draw(&root, chart, x, y, (y0, y1));
    result.map_err(|e| failed(path, e))?;
    root.present().map_err(|e| failed(path, e))
}

/// Runs of consecutive defined (and, on a log axis, positive) points.
pub fn segments(points: &[(f64, Option<f64>)], axis: Axis) -> Vec<Vec<(f64, f64)>> {
    let mut runs = vec![Vec::new()];
    for &(x, y) in points {
        match y.filter(|y| y.is_finite() && (axis == Axis::Linear || *y > 0.0)) {
            Some(y) => runs.last_mut().expect("never empty").push((x, y)),
            None if !runs.last().expect("never empty").is_empty() => runs.push(Vec::new()),
            None => {}
        }
    }
    runs.retain(|r| !r.is_empty());
    runs
}

/// A linear or log axis whose labelled ticks are given (plotters' own log ticks are only
/// powers of ten, so a range under a decade had no labels at all).
struct TickedAxis {
    coord: AxisCoord,
    ticks: Vec<f64>,
}

enum AxisCoord {
    Linear(RangedCoordf64),
    Log(LogCoord<f64>),
}

impl TickedAxis {
    fn new(axis: Axis, lo: f64, hi: f64, ticks: Vec<f64>) -> Self {
        let coord = match axis {
            Axis::Linear => AxisCoord::Linear((lo..hi).into()),
            Axis::Log => AxisCoord::Log((lo..hi).log_scale().into()),
        };
        Self { coord, ticks }
    }
}

impl Ranged for TickedAxis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        match &self.coord {
            AxisCoord::Linear(c) => c.map(value, limit),
            AxisCoord::Log(c) => c.map(value, limit),
        }
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        // Only bold (labelled) points; every k-th tick when there is no room for all.
        if hint.weight().allow_light_points() {
            return Vec::new();
        }
        let room = hint.max_num_points().max(2);
        let every = self.ticks.len().div_ceil(room).max(1);
        self.ticks.iter().copied().step_by(every).collect()
    }

    fn range(&self) -> Range<f64> {
        match &self.coord {
            AxisCoord::Linear(c) => c.range(),
            AxisCoord::Log(c) => c.range(),
        }
    }
}

fn draw(
    root: &DrawingArea<SVGBackend<'_>, Shift>,
    spec: &LineChart,
    x: TickedAxis,
    y: TickedAxis,
    (y0, y1): (f64, f64),
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let mut chart = ChartBuilder::on(root)
        .caption(&spec.title, ("sans-serif", 19))
        .margin(15)
        .x_label_area_size(48)
        .y_label_area_size(78)
        .build_cartesian_2d(x, y)
        .map_err(e)?;
    let categories = spec.x_categories.clone();
    let x_format = move |v: &f64| match &categories {
        Some(c) => {
            let i = v.round() as usize;
            if (v - v.round()).abs() < 1e-6 && (1..=c.len()).contains(&i) {
                c[i - 1].clone()
            } else {
                String::new()
            }
        }
        None => axis_label(*v),
    };
    chart
        .configure_mesh()
        .x_desc(&spec.x_label)
        .y_desc(&spec.y_label)
        .x_labels(40)
        .y_labels(20)
        .x_label_formatter(&x_format)
        .y_label_formatter(&|v| axis_label(*v))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.12))
        .draw()
        .map_err(e)?;
    for (k, s) in spec.series.iter().enumerate() {
        let colour = PALETTE[s.colour % PALETTE.len()];
        let style = colour.stroke_width(2);
        let mut labelled = false;
        for run in segments(&s.points, spec.y_axis) {
            let drawn = if s.dashed {
                chart.draw_series(DashedLineSeries::new(run.clone(), 8, 5, style))
            } else {
                chart.draw_series(LineSeries::new(run.clone(), style))
            }
            .map_err(e)?;
            if !labelled {
                let dashed = s.dashed;
                drawn.label(&s.name).legend(move |(lx, ly)| {
                    let line: DynElement<_, _> = if dashed {
                        PathElement::new(vec![(lx, ly), (lx + 9, ly)], style).into_dyn()
                    } else {
                        PathElement::new(vec![(lx, ly), (lx + 20, ly)], style).into_dyn()
                    };
                    line
                });
                labelled = true;
            }
            // A marker shape per series: circle, triangle, square, cross.
            let fill = colour.filled();
            match k % 4 {
                0 => chart.draw_series(run.into_iter().map(|p| Circle::new(p, 4, fill))),
                1 => chart.draw_series(run.into_iter().map(|p| TriangleMarker::new(p, 5, fill))),
                2 => chart.draw_series(
                    run.into_iter()
                        .map(|p| EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], fill)),
                ),
                _ => chart.draw_series(
                    run.into_iter()
                        .map(|p| Cross::new(p, 5, colour.stroke_width(2))),
                ),
            }
            .map_err(e)?;
        }
        for &(bx, lo, hi) in &s.bars {
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(bx, lo), (bx, hi)],
                    colour.stroke_width(1),
                )))
                .map_err(e)?;
        }
    }
    for v in &spec.verticals {
        let colour = PALETTE[v.colour % PALETTE.len()];
        let style = colour.stroke_width(1);
        chart
            .draw_series(DashedLineSeries::new(
                vec![(v.x, y0), (v.x, y1)],
                6,
                4,
                style,
            ))
            .map_err(e)?
            .label(&v.name)
            .legend(move |(lx, ly)| PathElement::new(vec![(lx, ly), (lx + 9, ly)], style));
    }
    chart
        .configure_series_labels()
        .position(spec.legend.clone())
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.88))
        .border_style(BLACK)
        .draw()
        .map_err(e)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn log_ticks_cover_short_ranges() {
        // Fig. 3's y range is under a decade: 1-2-5 alone gives one tick (0.05).
        let short = log_ticks(0.022, 0.085);
        assert!(
            close(&short, &[0.03, 0.04, 0.05, 0.06, 0.07, 0.08]),
            "{short:?}"
        );
        let wide = log_ticks(1e-4, 1e2);
        assert!(
            close(&wide, &[1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0]),
            "{wide:?}"
        );
        let mid = log_ticks(0.04, 60.0);
        assert!(
            close(
                &mid,
                &[0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0]
            ),
            "{mid:?}"
        );
    }

    #[test]
    fn linear_ticks_are_round() {
        let t = linear_ticks(0.0, 1.2);
        assert!(close(&t, &[0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2]), "{t:?}");
        let t = linear_ticks(0.5, 24.5);
        assert!(close(&t, &[5.0, 10.0, 15.0, 20.0]), "{t:?}");
    }

    #[test]
    fn integers_are_labelled_as_integers() {
        assert_eq!(axis_label(10.0), "10");
        assert_eq!(axis_label(0.25), "0.25");
        assert_eq!(axis_label(0.03), "0.03");
        assert_eq!(axis_label(1e-4), "1e-4");
        assert_eq!(axis_label(1000.0), "1000");
        assert_eq!(axis_label(100_000.0), "1e5");
        assert_eq!(axis_label(0.0), "0");
    }

    #[test]
    fn missing_values_break_the_line() {
        let points = [
            (1.0, Some(1.0)),
            (2.0, Some(2.0)),
            (3.0, None),
            (4.0, Some(4.0)),
        ];
        assert_eq!(
            segments(&points, Axis::Linear),
            vec![vec![(1.0, 1.0), (2.0, 2.0)], vec![(4.0, 4.0)]]
        );
        let with_zero = [(1.0, Some(0.0)), (2.0, Some(2.0))];
        assert_eq!(segments(&with_zero, Axis::Log), vec![vec![(2.0, 2.0)]]);
    }

    #[test]
    fn ranges_hold_every_value() {
        // Fig. 6's peak at 0.41 must not be clipped.
        let (lo, hi) = range([0.0, 0.2, 0.41].into_iter(), Axis::Linear, true, 0.08).unwrap();
        assert_eq!(lo, 0.0);
        assert!(hi > 0.41);
        let (lo, hi) = range([0.03, 0.05].into_iter(), Axis::Log, false, 0.08).unwrap();
        assert!(lo < 0.03 && hi > 0.05);
        assert!(range(std::iter::empty(), Axis::Linear, true, 0.1).is_none());
    }
}
