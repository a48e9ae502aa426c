//! PNG rendering of an [`AccuracyMap`]: the colour scale, black where unobservable, and a
//! legend strip (the "unobs" swatch and the colour bar labelled in metres).

use super::map::{AccuracyMap, PNG_PIXELS_PER_CELL};
use super::TrafficError;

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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::traffic::map::MapCell;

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
