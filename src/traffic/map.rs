//! The RMS field over a box, as in the paper's Fig. 9: one prediction per map cell, rendered
//! as PNG (colour scale, black where unobservable) or GeoJSON.
//!
//! Map cells are squares of `cell_m` metres (default [`DEFAULT_MAP_CELL_M`]) on the
//! distribution's local plane, starting at the box's south-west corner; each is evaluated at
//! its centre. A cell is drawn black when it has no observable draw or more than half of its
//! draws are unobservable. Colour: `rms_m / scale_m` from 0 (blue) through green and yellow
//! to red (1 and above); `scale_m` defaults to [`DEFAULT_SCALE_M`]. The PNG carries its own
//! legend (see [`AccuracyMap::to_png`]).

use serde::Serialize;

use super::cost::{admit, n_bound, prediction_cost, RequestShape};
use super::distribution::{BoundingBox, TimeBin};
use super::predict::PredictParams;
use super::service::{AccuracyResult, AccuracyService, TimeBinInfo};
use super::TrafficError;
use crate::cancel::CancelToken;

/// Default map cell side, metres.
pub const DEFAULT_MAP_CELL_M: f64 = 400.0;
/// Default draws per map cell (a map has hundreds of cells).
pub const DEFAULT_MAP_K: u32 = 64;
/// Default top of the colour scale, metres (red at and above).
pub const DEFAULT_SCALE_M: f64 = 1.0;
/// Pixels per map cell side in PNG output.
pub const PNG_PIXELS_PER_CELL: u32 = 8;

/// One map cell.
#[derive(Debug, Clone, Serialize)]
pub struct MapCell {
    pub col: u32,
    pub row: u32,
    /// South-west and north-east corners, degrees.
    pub min_lat: f64,
    pub min_lon: f64,
    pub max_lat: f64,
    pub max_lon: f64,
    pub rms_m: Option<f64>,
    pub unobservable_fraction: f64,
    pub n_vehicles: u64,
    pub observable: bool,
}

/// A computed map.
#[derive(Debug, Clone, Serialize)]
pub struct AccuracyMap {
    pub cols: u32,
    pub rows: u32,
    pub cell_m: f64,
    pub cap_m: f64,
    /// RMS drawn red, metres.
    pub scale_m: f64,
    pub cells: Vec<MapCell>,
    pub time_bin: Option<TimeBinInfo>,
    pub distribution: String,
}

/// Parses `minlon,minlat,maxlon,maxlat`.
pub fn parse_bbox(text: &str) -> Result<BoundingBox, TrafficError> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            TrafficError::InvalidBbox(format!("{text:?}: expected minlon,minlat,maxlon,maxlat"))
        })?;
    let [min_lon, min_lat, max_lon, max_lat] = parts[..] else {
        return Err(TrafficError::InvalidBbox(format!(
            "{text:?}: expected 4 numbers minlon,minlat,maxlon,maxlat"
        )));
    };
    for lat in [min_lat, max_lat] {
        if !(lat.is_finite() && (-90.0..=90.0).contains(&lat)) {
            return Err(TrafficError::InvalidLatitude(lat));
        }
    }
    for lon in [min_lon, max_lon] {
        if !(lon.is_finite() && (-180.0..=180.0).contains(&lon)) {
            return Err(TrafficError::InvalidLongitude(lon));
        }
    }
    if min_lat >= max_lat || min_lon >= max_lon {
        return Err(TrafficError::InvalidBbox(format!(
            "{text:?}: min must be below max"
        )));
    }
    Ok(BoundingBox {
        min_lat,
        min_lon,
        max_lat,
        max_lon,
    })
}

/// The cells of a map: `cols × rows` squares of `cell_m` metres from the south-west corner
/// `(x0, y0)` of the box clipped to the coverage (local plane of the distribution's grid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapGrid {
    pub cols: u32,
    pub rows: u32,
    pub cell_m: f64,
    x0: f64,
    y0: f64,
}

impl MapGrid {
    /// Number of cells.
    pub fn cells(&self) -> u64 {
        u64::from(self.cols) * u64::from(self.rows)
    }
}

/// Validates `cell_m`, clips `bbox` to the coverage and counts the cells (at most the
/// service's `max_map_cells`). Cheap: no prediction.
pub fn map_grid(
    service: &AccuracyService,
    bbox: &BoundingBox,
    cell_m: f64,
) -> Result<MapGrid, TrafficError> {
    if !(cell_m.is_finite() && (50.0..=10_000.0).contains(&cell_m)) {
        return Err(TrafficError::InvalidParameter {
            name: "cell_m",
            message: format!("must be in [50, 10000] m, got {cell_m}"),
        });
    }
    let distribution = service.distribution();
    let coverage = distribution.metadata.coverage;
    let clipped = BoundingBox {
        min_lat: bbox.min_lat.max(coverage.min_lat),
        min_lon: bbox.min_lon.max(coverage.min_lon),
        max_lat: bbox.max_lat.min(coverage.max_lat),
        max_lon: bbox.max_lon.min(coverage.max_lon),
    };
    if clipped.min_lat >= clipped.max_lat || clipped.min_lon >= clipped.max_lon {
        return Err(TrafficError::OutsideCoverage {
            lat: bbox.min_lat,
            lon: bbox.min_lon,
            coverage,
        });
    }
    let grid = &distribution.grid;
    let (x0, y0) = grid.to_local(clipped.min_lat, clipped.min_lon);
    let (x1, y1) = grid.to_local(clipped.max_lat, clipped.max_lon);
    let cols = ((x1 - x0) / cell_m).ceil().max(1.0) as u64;
    let rows = ((y1 - y0) / cell_m).ceil().max(1.0) as u64;
    let max_cells = service.limits().max_map_cells;
    if cols.saturating_mul(rows) > max_cells {
        return Err(TrafficError::BboxTooLarge {
            cells: cols.saturating_mul(rows),
            limit: max_cells,
        });
    }
    Ok(MapGrid {
        cols: cols as u32,
        rows: rows as u32,
        cell_m,
        x0,
        y0,
    })
}

/// Evaluates the map of `bbox` (clipped to coverage) in one time bin, on up to `threads`
/// threads. `cancel` is checked between cells (and between draws inside each cell).
#[allow(clippy::too_many_arguments)]
pub fn compute_map(
    service: &AccuracyService,
    table: &TimeBin,
    time_bin: Option<TimeBinInfo>,
    bbox: &BoundingBox,
    cell_m: f64,
    params: &PredictParams,
    threads: usize,
    cancel: &CancelToken,
) -> Result<AccuracyMap, TrafficError> {
    let map = map_grid(service, bbox, cell_m)?;
    evaluate_map(service, table, time_bin, &map, params, threads, cancel)
}

/// Evaluates every cell of `map`.
#[allow(clippy::too_many_arguments)]
fn evaluate_map(
    service: &AccuracyService,
    table: &TimeBin,
    time_bin: Option<TimeBinInfo>,
    map: &MapGrid,
    params: &PredictParams,
    threads: usize,
    cancel: &CancelToken,
) -> Result<AccuracyMap, TrafficError> {
    let distribution = service.distribution();
    let grid = &distribution.grid;
    let info = time_bin.clone().unwrap_or(TimeBinInfo {
        hour_of_week: 0,
        weekday: String::new(),
        local_hour: 0,
        time_zone: distribution.metadata.time_zone.clone(),
    });
    let MapGrid {
        cols,
        rows,
        cell_m,
        x0,
        y0,
    } = *map;
    let evaluate = |index: u32| -> Result<MapCell, TrafficError> {
        let (col, row) = (index % cols, index / cols);
        let (sx, sy) = (x0 + f64::from(col) * cell_m, y0 + f64::from(row) * cell_m);
        let (min_lat, min_lon) = grid.to_geodetic(sx, sy);
        let (max_lat, max_lon) = grid.to_geodetic(sx + cell_m, sy + cell_m);
        let (clat, clon) = grid.to_geodetic(sx + cell_m / 2.0, sy + cell_m / 2.0);
        let r: AccuracyResult =
            service.compute(table, clat, clon, None, params, info.clone(), 1, cancel)?;
        let observable = r.rms_m.is_some() && r.unobservable_fraction <= 0.5;
        Ok(MapCell {
            col,
            row,
            min_lat,
            min_lon,
            max_lat,
            max_lon,
            rms_m: r.rms_m,
            unobservable_fraction: r.unobservable_fraction,
            n_vehicles: r.n_vehicles,
            observable,
        })
    };
    let cells = evaluate_parallel(cols * rows, threads, cancel, evaluate)?;
    Ok(AccuracyMap {
        cols,
        rows,
        cell_m,
        cap_m: params.cap_m,
        scale_m: DEFAULT_SCALE_M,
        cells,
        time_bin,
        distribution: distribution.metadata.name.clone(),
    })
}

/// `evaluate(i)` for `i` in `0..total`, in index order, on up to `threads` threads
/// (interleaved, so expensive regions are shared). Stops at the first error or once `cancel`
/// is cancelled. A panic in a worker is resumed on the caller's thread, so it reaches the
/// pool as a panic (a logged 500), never as a client error.
pub fn evaluate_parallel<T, F>(
    total: u32,
    threads: usize,
    cancel: &CancelToken,
    evaluate: F,
) -> Result<Vec<T>, TrafficError>
where
    T: Send,
    F: Fn(u32) -> Result<T, TrafficError> + Sync,
{
    let threads = threads.clamp(1, 64) as u32;
    let failed = std::sync::atomic::AtomicBool::new(false);
    let worker = |t: u32| -> Result<Vec<(u32, T)>, TrafficError> {
        let mut out = Vec::new();
        for i in (t..total).step_by(threads as usize) {
            if failed.load(std::sync::atomic::Ordering::Relaxed) {
                break;
            }
            cancel.check()?;
            match evaluate(i) {
                Ok(value) => out.push((i, value)),
                Err(err) => {
                    failed.store(true, std::sync::atomic::Ordering::Relaxed);
                    return Err(err);
                }
            }
        }
        Ok(out)
    };
    let results: Vec<Result<Vec<(u32, T)>, TrafficError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (1..threads)
            .map(|t| {
                let worker = &worker;
                scope.spawn(move || worker(t))
            })
            .collect();
        let mut results = vec![worker(0)];
        for handle in handles {
            match handle.join() {
                Ok(result) => results.push(result),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        results
    });
    let mut all = Vec::with_capacity(total as usize);
    for result in results {
        all.extend(result?);
    }
    cancel.check()?;
    all.sort_by_key(|(i, _)| *i);
    Ok(all.into_iter().map(|(_, value)| value).collect())
}

/// A map request as the service receives it.
#[derive(Debug, Clone, PartialEq)]
pub struct MapQuery {
    /// RFC 3339 time with offset; picks the hour-of-week bin.
    pub time: String,
    /// Defaults to the whole coverage.
    pub bbox: Option<BoundingBox>,
    pub cell_m: f64,
    pub scale_m: f64,
    pub params: PredictParams,
}

impl AccuracyService {
    /// Validates a map query, refuses it when its cost (cells × K × N_bound, see
    /// [`super::cost`]) is over the budget, then evaluates it on the service's threads.
    pub fn map(&self, query: &MapQuery, cancel: &CancelToken) -> Result<AccuracyMap, TrafficError> {
        let time_bin = self.time_bin(&query.time)?;
        query.params.validate(self.limits())?;
        let bbox = query.bbox.unwrap_or(self.distribution().metadata.coverage);
        let grid = map_grid(self, &bbox, query.cell_m)?;
        let table = &self.distribution().hour_of_week[usize::from(time_bin.hour_of_week)];
        let n = n_bound(table, None, query.params.penetration, self.limits().max_n);
        let per_cell = prediction_cost(&query.params, n);
        admit(
            RequestShape::Map {
                cells: grid.cells(),
                cell_m: grid.cell_m,
            },
            per_cell.saturating_mul(grid.cells()),
            per_cell,
            query.params.k,
            self.limits().max_cost,
        )?;
        // Checked before the draws so a bad scale costs nothing.
        AccuracyMap::check_scale(query.scale_m)?;
        evaluate_map(
            self,
            table,
            Some(time_bin),
            &grid,
            &query.params,
            self.threads(),
            cancel,
        )?
        .with_scale(query.scale_m)
    }
}

/// Height of the legend strip under a PNG map, pixels.
pub const LEGEND_HEIGHT: u32 = 34;
/// Narrowest PNG map, pixels: room for the legend.
pub const MIN_PNG_WIDTH: u32 = 200;
const WHITE: [u8; 3] = [255, 255, 255];
const BLACK: [u8; 3] = [0, 0, 0];
const INK: [u8; 3] = [40, 40, 40];
/// Legend geometry (pixels from the strip's top-left): the colour bar's left end, the
/// margin, the bar's and the labels' top rows, and the glyph magnification.
const BAR_LEFT: u32 = 70;
const MARGIN: u32 = 8;
const BAR_TOP: u32 = 5;
const BAR_HEIGHT: u32 = 10;
const LABEL_TOP: u32 = 20;
const GLYPH_SCALE: u32 = 2;

/// An RGB image being drawn.
struct Canvas {
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

impl Canvas {
    fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        let pixels = background
            .iter()
            .copied()
            .cycle()
            .take((width * height * 3) as usize)
            .collect();
        Self {
            width,
            height,
            pixels,
        }
    }

    /// Fills `[x0, x1) × [y0, y1)`, clipped to the image.
    fn fill(&mut self, x0: u32, y0: u32, x1: u32, y1: u32, rgb: [u8; 3]) {
        for y in y0..y1.min(self.height) {
            for x in x0..x1.min(self.width) {
                let i = ((y * self.width + x) * 3) as usize;
                self.pixels[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }

    /// Draws `text` with its top-left corner at (x, y); returns the x after it.
    fn text(&mut self, mut x: u32, y: u32, text: &str, rgb: [u8; 3]) -> u32 {
        let g = GLYPH_SCALE;
        for c in text.chars() {
            for (row, bits) in glyph(c).iter().enumerate() {
                for col in 0..3u32 {
                    if bits & (0b100 >> col) != 0 {
                        let (px, py) = (x + col * g, y + row as u32 * g);
                        self.fill(px, py, px + g, py + g, rgb);
                    }
                }
            }
            x += 4 * g;
        }
        x
    }
}

/// Width in pixels of `text` as [`Canvas::text`] draws it.
fn text_width(text: &str) -> u32 {
    (text.chars().count() as u32 * 4).saturating_sub(1) * GLYPH_SCALE
}

/// A 3 × 5 pixel glyph, one row per entry, bit 2 the left column; blank for characters the
/// legend never uses.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b001, 0b001, 0b001],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        'm' => [0b000, 0b000, 0b111, 0b111, 0b101],
        'u' => [0b000, 0b000, 0b101, 0b101, 0b111],
        'n' => [0b000, 0b000, 0b110, 0b101, 0b101],
        'o' => [0b000, 0b000, 0b111, 0b101, 0b111],
        'b' => [0b100, 0b100, 0b111, 0b101, 0b111],
        's' => [0b000, 0b000, 0b011, 0b010, 0b110],
        _ => [0; 5],
    }
}

/// A legend number: at most 2 decimals, trailing zeros dropped (`0.5`, `1`, `1.25`).
fn legend_number(value: f64) -> String {
    let text = format!("{value:.2}");
    text.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The legend strip whose top row is `top`: the unobservable swatch, then the colour bar
/// over `[0, scale_m]` with tick marks and labels at 0, `scale_m / 2` and `scale_m`.
fn draw_legend(canvas: &mut Canvas, top: u32, scale_m: f64) {
    let (bar_top, label_top) = (top + BAR_TOP, top + LABEL_TOP);
    canvas.fill(
        MARGIN / 2,
        bar_top,
        MARGIN / 2 + BAR_HEIGHT,
        bar_top + BAR_HEIGHT,
        BLACK,
    );
    canvas.text(MARGIN / 2 + BAR_HEIGHT + 4, bar_top, "unobs", INK);
    let bar_right = canvas.width - MARGIN;
    let span = bar_right - BAR_LEFT - 1;
    for x in BAR_LEFT..bar_right {
        let rgb = colour(f64::from(x - BAR_LEFT) / f64::from(span));
        canvas.fill(x, bar_top, x + 1, bar_top + BAR_HEIGHT, rgb);
    }
    let labels = [
        (BAR_LEFT, "0".to_string()),
        (BAR_LEFT + span / 2, legend_number(scale_m / 2.0)),
        (bar_right - 1, format!("{} m", legend_number(scale_m))),
    ];
    for (i, (x, label)) in labels.iter().enumerate() {
        canvas.fill(*x, bar_top + BAR_HEIGHT, x + 1, label_top - 1, INK);
        let width = text_width(label);
        // Left end left-aligned, middle centred, right end right-aligned.
        let left = match i {
            0 => *x,
            1 => x.saturating_sub(width / 2),
            _ => (x + 1).saturating_sub(width),
        };
        canvas.text(left, label_top, label, INK);
    }
}

/// Blue → cyan → green → yellow → red for `x` in [0, 1].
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

impl AccuracyMap {
    /// Checks a top of the colour scale (metres, finite and > 0).
    pub fn check_scale(scale_m: f64) -> Result<(), TrafficError> {
        if !(scale_m.is_finite() && scale_m > 0.0) {
            return Err(TrafficError::InvalidParameter {
                name: "scale_m",
                message: format!("must be > 0 m, got {scale_m}"),
            });
        }
        Ok(())
    }

    /// Sets the top of the colour scale (metres, > 0).
    pub fn with_scale(mut self, scale_m: f64) -> Result<Self, TrafficError> {
        Self::check_scale(scale_m)?;
        self.scale_m = scale_m;
        Ok(self)
    }

    /// RGB PNG, north up, [`PNG_PIXELS_PER_CELL`] pixels per cell, black where unobservable,
    /// with a legend strip of [`LEGEND_HEIGHT`] pixels underneath: a black swatch marked
    /// "unobs", and the colour bar from 0 to `scale_m` with its ends and middle labelled in
    /// metres. The image is at least [`MIN_PNG_WIDTH`] pixels wide (white beside a narrow
    /// map).
    pub fn to_png(&self) -> Result<Vec<u8>, TrafficError> {
        let s = PNG_PIXELS_PER_CELL;
        let map_height = self.rows * s;
        let mut canvas = Canvas::new(
            (self.cols * s).max(MIN_PNG_WIDTH),
            map_height + LEGEND_HEIGHT,
            WHITE,
        );
        for cell in &self.cells {
            let rgb = match (cell.observable, cell.rms_m) {
                (true, Some(r)) => colour(r / self.scale_m),
                _ => BLACK,
            };
            let top = (self.rows - 1 - cell.row) * s;
            canvas.fill(cell.col * s, top, (cell.col + 1) * s, top + s, rgb);
        }
        draw_legend(&mut canvas, map_height, self.scale_m);
        let mut out = Vec::new();
        let err = |e: png::EncodingError| TrafficError::Serialise(format!("PNG encoding: {e}"));
        {
            let mut encoder = png::Encoder::new(&mut out, canvas.width, canvas.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(err)?;
            writer.write_image_data(&canvas.pixels).map_err(err)?;
        }
        Ok(out)
    }

    /// GeoJSON FeatureCollection, one polygon per cell with its statistics.
    pub fn to_geojson(&self) -> serde_json::Value {
        let features: Vec<serde_json::Value> = self
            .cells
            .iter()
            .map(|c| {
                serde_json::json!({
                    "type": "Feature",
                    "geometry": {
                        "type": "Polygon",
                        "coordinates": [[
                            [c.min_lon, c.min_lat], [c.max_lon, c.min_lat],
                            [c.max_lon, c.max_lat], [c.min_lon, c.max_lat],
                            [c.min_lon, c.min_lat]
                        ]]
                    },
                    "properties": {
                        "rms_m": c.rms_m,
                        "unobservable_fraction": c.unobservable_fraction,
                        "n_vehicles": c.n_vehicles,
                        "observable": c.observable,
                    }
                })
            })
            .collect();
        serde_json::json!({
            "type": "FeatureCollection",
            "features": features,
            "properties": {
                "distribution": self.distribution,
                "time_bin": self.time_bin,
                "cell_m": self.cell_m,
                "cap_m": self.cap_m,
                "scale_m": self.scale_m,
                "cols": self.cols,
                "rows": self.rows,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(cols: u32, rows: u32, scale_m: f64) -> AccuracyMap {
        let cells = (0..rows)
            .flat_map(|row| (0..cols).map(move |col| (col, row)))
            .map(|(col, row)| MapCell {
                col,
                row,
                min_lat: 0.0,
                min_lon: 0.0,
                max_lat: 0.0,
                max_lon: 0.0,
                // The south-west cell is unobservable, the others at half the scale.
                rms_m: (col + row > 0).then_some(scale_m / 2.0),
                unobservable_fraction: if col + row > 0 { 0.0 } else { 1.0 },
                n_vehicles: 10,
                observable: col + row > 0,
            })
            .collect();
        AccuracyMap {
            cells,
            cols,
            rows,
            cell_m: 400.0,
            cap_m: 3.0,
            scale_m,
            time_bin: None,
            distribution: "test".into(),
        }
    }

    fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
        let decoder = png::Decoder::new(png);
        let mut reader = decoder.read_info().unwrap();
        let mut pixels = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut pixels).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        (info.width, info.height, pixels)
    }

    fn pixel(pixels: &[u8], width: u32, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * width + x) * 3) as usize;
        [pixels[i], pixels[i + 1], pixels[i + 2]]
    }

    #[test]
    fn png_has_the_map_and_a_legend_strip() {
        for (cols, rows, scale_m) in [(40, 30, 1.0), (3, 2, 2.5)] {
            let m = map(cols, rows, scale_m);
            let (w, h, pixels) = decode(&m.to_png().unwrap());
            let s = PNG_PIXELS_PER_CELL;
            assert_eq!(w, (cols * s).max(MIN_PNG_WIDTH));
            assert_eq!(h, rows * s + LEGEND_HEIGHT);
            // Map: the south-west cell (bottom-left) black, the others the mid colour.
            assert_eq!(pixel(&pixels, w, 1, rows * s - 2), BLACK);
            assert_eq!(pixel(&pixels, w, s + 1, 1), colour(0.5));
            // Beside a narrow map: white, not black (which means unobservable).
            if cols * s < w {
                assert_eq!(pixel(&pixels, w, w - 1, 0), WHITE);
            }
            // Legend: the swatch, and the bar from colour(0) to colour(1).
            let bar_y = rows * s + BAR_TOP + BAR_HEIGHT / 2;
            assert_eq!(pixel(&pixels, w, MARGIN / 2 + 2, bar_y), BLACK);
            assert_eq!(pixel(&pixels, w, BAR_LEFT, bar_y), colour(0.0));
            assert_eq!(pixel(&pixels, w, w - MARGIN - 1, bar_y), colour(1.0));
            let mid = pixel(
                &pixels,
                w,
                BAR_LEFT + (w - MARGIN - BAR_LEFT - 1) / 2,
                bar_y,
            );
            let expected = colour(0.5);
            assert!(
                mid.iter().zip(expected).all(|(a, b)| a.abs_diff(b) <= 6),
                "{mid:?}"
            );
            // Some ink in the label row, none in the gap below it.
            let ink_in =
                |y0: u32, y1: u32| (y0..y1).any(|y| (0..w).any(|x| pixel(&pixels, w, x, y) == INK));
            let label_top = rows * s + LABEL_TOP;
            assert!(ink_in(label_top, label_top + 5 * GLYPH_SCALE));
            assert!(!ink_in(label_top + 5 * GLYPH_SCALE, h));
        }
    }

    #[test]
    fn a_worker_panic_is_a_panic_not_a_client_error() {
        // Before: the panicking worker's cells were dropped and the map answered
        // `invalid_parameter` "map computation failed" (a 400).
        for threads in [1, 3] {
            let outcome = std::panic::catch_unwind(|| {
                evaluate_parallel(40, threads, &CancelToken::never(), |i| {
                    if i == 37 {
                        panic!("cell 37 exploded");
                    }
                    Ok(i)
                })
            });
            let panic = outcome.expect_err("the panic must propagate");
            let text = panic.downcast_ref::<&str>().copied().unwrap_or_default();
            assert_eq!(text, "cell 37 exploded");
        }
    }

    #[test]
    fn evaluation_keeps_order_and_stops_when_cancelled() {
        let squares = evaluate_parallel(50, 4, &CancelToken::never(), |i| Ok(i * i)).unwrap();
        assert_eq!(squares, (0..50).map(|i| i * i).collect::<Vec<_>>());
        let cancel = CancelToken::new();
        let evaluated = std::sync::atomic::AtomicU32::new(0);
        let result = evaluate_parallel(1_000, 2, &cancel, |i| {
            evaluated.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            if i == 10 {
                cancel.cancel();
            }
            Ok(i)
        });
        assert!(matches!(result, Err(TrafficError::Cancelled)));
        assert!(evaluated.into_inner() < 20);
    }

    #[test]
    fn legend_numbers_and_glyph_widths() {
        assert_eq!(legend_number(1.0), "1");
        assert_eq!(legend_number(0.5), "0.5");
        assert_eq!(legend_number(1.25), "1.25");
        assert_eq!(legend_number(3.0), "3");
        assert_eq!(text_width("0"), 3 * GLYPH_SCALE);
        assert_eq!(text_width("1 m"), 11 * GLYPH_SCALE);
        for c in "0123456789.munobs".chars() {
            assert!(glyph(c).iter().any(|&row| row != 0), "{c}");
        }
    }
}
