//! The accuracy map ([`AccuracyMap`]) as a PNG a person can read.
//!
//! Layout, top to bottom: a title (distribution, local time bin, and the estimator when one
//! is named), a line with the prediction parameters, the map (north up, one square of
//! `px_per_cell` pixels per cell, black where unobservable) framed and labelled with the
//! latitudes of its south and north edges and the longitudes of its west and east edges, a
//! scale bar, and the colour legend: the unobservable swatch, the colour bar with its ticks
//! in metres, and a caption that says whether the range is automatic or fixed.
//!
//! The scale bar is exact on the distribution's local plane, whose scale error against the
//! ground is below 0.2 % over the Ann Arbor box (see `traffic::distribution::Grid`).

use super::canvas::{text_height, text_width, Canvas, BLACK, INK, LABEL_FONT, TITLE_FONT, WHITE};
use super::{colour, label_number, ColourScale, RenderError, ScaleSource, AUTO_PERCENTILES};
use crate::traffic::map::AccuracyMap;

/// Target of the automatic size: the map's longer side in pixels.
pub const FIT_PIXELS: u32 = 720;
/// Largest `px_per_cell`.
pub const MAX_PX_PER_CELL: u32 = 64;
/// Largest automatic `px_per_cell` (a map of a few cells stays small).
pub const MAX_FIT_PX_PER_CELL: u32 = 48;
/// Largest side of the map area, pixels.
pub const MAX_MAP_SIDE: u32 = 8192;
/// Outer margin, pixels.
const MARGIN: u32 = 12;
/// Height of the swatch and the colour bar, pixels.
const BAR_HEIGHT: u32 = 14;
/// Narrowest colour bar, pixels.
const MIN_BAR_WIDTH: u32 = 300;

/// How to draw a map.
#[derive(Debug, Clone)]
pub struct MapPngOptions {
    /// Pixels per cell side; `None`: [`fit_px_per_cell`].
    pub px_per_cell: Option<u32>,
    pub scale: ColourScale,
    /// The estimator whose error the map shows, named in the title when given.
    pub estimator: Option<String>,
}

/// Pixels per cell that make the map's longer side about [`FIT_PIXELS`]: 23 for the
/// Ann Arbor box at 400 m (29 × 31 cells, 667 × 713 px), at most [`MAX_FIT_PX_PER_CELL`].
pub fn fit_px_per_cell(cols: u32, rows: u32) -> u32 {
    (FIT_PIXELS / cols.max(rows).max(1)).clamp(2, MAX_FIT_PX_PER_CELL)
}

/// Checks a requested `px_per_cell` against [1, [`MAX_PX_PER_CELL`]] and the largest map
/// side.
pub fn check_px_per_cell(px: u32, cols: u32, rows: u32) -> Result<u32, RenderError> {
    if !(1..=MAX_PX_PER_CELL).contains(&px) {
        return Err(RenderError::InvalidOption {
            name: "px_per_cell",
            message: format!("must be in [1, {MAX_PX_PER_CELL}], got {px}"),
        });
    }
    let side = u64::from(cols.max(rows)) * u64::from(px);
    if side > u64::from(MAX_MAP_SIDE) {
        return Err(RenderError::InvalidOption {
            name: "px_per_cell",
            message: format!(
                "{px} px per cell makes the map {side} px across, more than {MAX_MAP_SIDE}; \
                 lower it or coarsen cell_m"
            ),
        });
    }
    Ok(px)
}

/// `42.2197°N`, `83.8074°W`.
fn degrees(value: f64, positive: char, negative: char) -> String {
    let hemisphere = if value < 0.0 { negative } else { positive };
    format!("{:.4}°{hemisphere}", value.abs())
}

/// The title line: distribution, local time bin and estimator.
pub fn title(map: &AccuracyMap, estimator: Option<&str>) -> String {
    let mut title = map.distribution.clone();
    if let Some(t) = &map.time_bin {
        title.push_str(&format!(
            "  |  {} {:02}:00-{:02}:00 local time ({})",
            t.weekday,
            t.local_hour,
            t.local_hour + 1,
            t.time_zone
        ));
    }
    if let Some(e) = estimator {
        title.push_str(&format!("  |  estimator {e}"));
    }
    title
}

/// The parameter line under the title. `K <= k` when the adaptive K may stop a cell earlier
/// (`target_rel_stderr > 0`), `K = k` when every cell runs all its draws.
fn subtitle(map: &AccuracyMap) -> String {
    let p = &map.params;
    format!(
        "Predicted RMS error of CMM per {} m cell: K {} {} draws, radius {} m, sigma² {} m², \
         w {} m, penetration {}",
        label_number(map.cell_m, 1),
        if p.target_rel_stderr > 0.0 { "<=" } else { "=" },
        p.k,
        label_number(p.radius_m, 1),
        label_number(p.sigma2_m2, 3),
        label_number(p.half_width_m, 2),
        label_number(p.penetration, 4)
    )
}

/// A round scale-bar length (1, 2 or 5 × 10^k m) of at most `max_m`, and its label.
pub fn scale_bar(max_m: f64) -> (f64, String) {
    let magnitude = 10f64.powf(max_m.log10().floor());
    let length = [5.0, 2.0, 1.0]
        .into_iter()
        .map(|m| m * magnitude)
        .find(|&l| l <= max_m * (1.0 + 1e-9))
        .unwrap_or(magnitude);
    let label = if length >= 1000.0 {
        format!("{} km", label_number(length / 1000.0, 1))
    } else {
        format!("{} m", label_number(length, 1))
    };
    (length, label)
}

/// Decimals that show a tick step exactly (0.05 → 2).
fn tick_decimals(step: f64) -> usize {
    (0..4)
        .find(|&d| {
            let scaled = step * 10f64.powi(d as i32);
            (scaled - scaled.round()).abs() < 1e-6
        })
        .unwrap_or(4)
}

/// Pixel positions of the parts of a map image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub width: u32,
    pub height: u32,
    pub px: u32,
    pub map_left: u32,
    pub map_top: u32,
    pub map_right: u32,
    pub map_bottom: u32,
    pub scale_top: u32,
    pub legend_top: u32,
    pub bar_left: u32,
    pub bar_right: u32,
}

const UNOBSERVABLE: &str = "unobservable";

/// The caption under the colour bar.
fn caption(scale: &ColourScale) -> String {
    match scale.source {
        ScaleSource::Auto => format!(
            "RMS error (m). Automatic range: {:.0}th-{:.0}th percentile of the observable cells, \
             rounded (scale_m fixes it).",
            AUTO_PERCENTILES.0 * 100.0,
            AUTO_PERCENTILES.1 * 100.0
        ),
        ScaleSource::Fixed => format!(
            "RMS error (m). Fixed range 0-{} m (scale_m).",
            label_number(scale.max_m, 3)
        ),
    }
}

/// Where everything goes, for `map` drawn at `px` pixels per cell.
pub fn layout(map: &AccuracyMap, options: &MapPngOptions, px: u32) -> Layout {
    let line = text_height(LABEL_FONT);
    let lat_labels = [
        degrees(map.extent.min_lat, 'N', 'S'),
        degrees(map.extent.max_lat, 'N', 'S'),
    ];
    let gutter = lat_labels
        .iter()
        .map(|l| text_width(LABEL_FONT, l))
        .max()
        .unwrap_or(0);
    let map_left = MARGIN + gutter + 6;
    let map_top = MARGIN + text_height(TITLE_FONT) + 4 + line + 12;
    let map_right = map_left + map.cols * px;
    let map_bottom = map_top + map.rows * px;
    let scale_top = map_bottom + 4 + line + 8;
    let legend_top = scale_top + line + 12;
    let bar_left = map_left + BAR_HEIGHT + 4 + text_width(LABEL_FONT, UNOBSERVABLE) + 16;
    let bar_right = map_right.max(bar_left + MIN_BAR_WIDTH);
    let texts = [
        MARGIN + text_width(TITLE_FONT, &title(map, options.estimator.as_deref())),
        MARGIN + text_width(LABEL_FONT, &subtitle(map)),
        map_left + text_width(LABEL_FONT, &caption(&options.scale)),
        bar_right + 24,
        map_right,
    ];
    Layout {
        width: texts.into_iter().max().unwrap_or(map_right) + MARGIN,
        height: legend_top + BAR_HEIGHT + 6 + line + 6 + line + MARGIN,
        px,
        map_left,
        map_top,
        map_right,
        map_bottom,
        scale_top,
        legend_top,
        bar_left,
        bar_right,
    }
}

/// Renders `map` as an RGB PNG (see the module documentation for the layout).
pub fn map_png(map: &AccuracyMap, options: &MapPngOptions) -> Result<Vec<u8>, RenderError> {
    let px = match options.px_per_cell {
        Some(px) => check_px_per_cell(px, map.cols, map.rows)?,
        None => fit_px_per_cell(map.cols, map.rows),
    };
    let l = layout(map, options, px);
    let mut c = Canvas::new(l.width, l.height, WHITE);
    let line = text_height(LABEL_FONT);

    c.text(
        MARGIN,
        MARGIN,
        &title(map, options.estimator.as_deref()),
        TITLE_FONT,
        INK,
    );
    c.text(
        MARGIN,
        MARGIN + text_height(TITLE_FONT) + 4,
        &subtitle(map),
        LABEL_FONT,
        INK,
    );

    // The cells, north up, and their frame.
    for cell in &map.cells {
        let rgb = match (cell.observable, cell.rms_m) {
            (true, Some(r)) => colour(options.scale.position(r)),
            _ => BLACK,
        };
        let x = l.map_left + cell.col * px;
        let y = l.map_top + (map.rows - 1 - cell.row) * px;
        c.fill(x, y, x + px, y + px, rgb);
    }
    c.frame(l.map_left, l.map_top, l.map_right, l.map_bottom, INK);

    // Coordinates of the edges.
    let label_right = l.map_left - 6;
    c.text_right(
        label_right,
        l.map_top,
        &degrees(map.extent.max_lat, 'N', 'S'),
        LABEL_FONT,
        INK,
    );
    c.text_right(
        label_right,
        l.map_bottom - line,
        &degrees(map.extent.min_lat, 'N', 'S'),
        LABEL_FONT,
        INK,
    );
    c.text(
        l.map_left,
        l.map_bottom + 4,
        &degrees(map.extent.min_lon, 'E', 'W'),
        LABEL_FONT,
        INK,
    );
    c.text_right(
        l.map_right,
        l.map_bottom + 4,
        &degrees(map.extent.max_lon, 'E', 'W'),
        LABEL_FONT,
        INK,
    );

    // Scale bar: at most 40 % of the map width (and 100 px at least).
    let metres_per_px = map.cell_m / f64::from(px);
    let max_px = (f64::from(l.map_right - l.map_left) * 0.4).max(100.0);
    let (length_m, label) = scale_bar(max_px * metres_per_px);
    let length_px = (length_m / metres_per_px).round() as u32;
    let (x0, x1, y) = (l.map_left, l.map_left + length_px, l.scale_top);
    c.fill(x0, y + 5, x1, y + 8, INK);
    c.fill(x0, y + 1, x0 + 2, y + 12, INK);
    c.fill(x1 - 2, y + 1, x1, y + 12, INK);
    c.text(x1 + 6, y, &label, LABEL_FONT, INK);

    // Legend: the unobservable swatch, the colour bar, its ticks and the caption.
    let top = l.legend_top;
    c.fill(
        l.map_left,
        top,
        l.map_left + BAR_HEIGHT,
        top + BAR_HEIGHT,
        BLACK,
    );
    c.text(
        l.map_left + BAR_HEIGHT + 4,
        top + (BAR_HEIGHT - line) / 2,
        UNOBSERVABLE,
        LABEL_FONT,
        INK,
    );
    let span = l.bar_right - l.bar_left - 1;
    for x in l.bar_left..l.bar_right {
        let rgb = colour(f64::from(x - l.bar_left) / f64::from(span));
        c.fill(x, top, x + 1, top + BAR_HEIGHT, rgb);
    }
    let scale = &options.scale;
    let ticks = scale.ticks();
    let decimals = tick_decimals(scale.tick_m);
    for (i, &t) in ticks.iter().enumerate() {
        let x = l.bar_left + (scale.position(t) * f64::from(span)).round() as u32;
        c.fill(x, top + BAR_HEIGHT, x + 1, top + BAR_HEIGHT + 5, INK);
        let mut text = label_number(t, decimals);
        if i == 0 && scale.below {
            text.insert(0, '<');
        }
        if i + 1 == ticks.len() {
            if scale.above {
                text.insert(0, '>');
            }
            text.push_str(" m");
        }
        c.text_centred(x, top + BAR_HEIGHT + 6, &text, LABEL_FONT, INK);
    }
    c.text(
        l.map_left,
        top + BAR_HEIGHT + 6 + line + 6,
        &caption(scale),
        LABEL_FONT,
        INK,
    );
    c.to_png()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::tests::map_with;
    use crate::traffic::service::TimeBinInfo;

    fn decode(png: &[u8]) -> (u32, u32, Vec<u8>) {
        let decoder = ::png::Decoder::new(png);
        let mut reader = decoder.read_info().unwrap();
        let mut pixels = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut pixels).unwrap();
        assert_eq!(info.color_type, ::png::ColorType::Rgb);
        (info.width, info.height, pixels)
    }

    fn pixel(pixels: &[u8], width: u32, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * width + x) * 3) as usize;
        [pixels[i], pixels[i + 1], pixels[i + 2]]
    }

    #[test]
    fn ann_arbor_sized_maps_are_at_least_600_px_across() {
        // The Ann Arbor box at 400 m is 29 × 31 cells.
        let px = fit_px_per_cell(29, 31);
        assert_eq!(px, 23);
        assert!(29 * px >= 600);
        assert_eq!(fit_px_per_cell(5, 3), MAX_FIT_PX_PER_CELL);
        assert_eq!(fit_px_per_cell(2000, 10), 2);
        assert!(check_px_per_cell(0, 5, 5).is_err());
        assert!(check_px_per_cell(65, 5, 5).is_err());
        assert!(check_px_per_cell(64, 200, 10).is_err(), "12 800 px across");
        assert_eq!(check_px_per_cell(8, 29, 31).unwrap(), 8);
    }

    #[test]
    fn scale_bars_are_round_lengths() {
        assert_eq!(scale_bar(4_300.0), (2_000.0, "2 km".to_string()));
        assert_eq!(scale_bar(5_000.0), (5_000.0, "5 km".to_string()));
        assert_eq!(scale_bar(999.0), (500.0, "500 m".to_string()));
        assert_eq!(scale_bar(150.0), (100.0, "100 m".to_string()));
        assert_eq!(tick_decimals(0.05), 2);
        assert_eq!(tick_decimals(0.25), 2);
        assert_eq!(tick_decimals(0.5), 1);
        assert_eq!(tick_decimals(2.0), 0);
    }

    #[test]
    fn titles_name_the_distribution_time_and_estimator() {
        let mut map = map_with(2, 2, |_, _| Some(0.4));
        map.time_bin = Some(TimeBinInfo {
            hour_of_week: 8,
            weekday: "Monday".into(),
            local_hour: 8,
            time_zone: "America/Detroit".into(),
        });
        assert_eq!(
            title(&map, None),
            "test  |  Monday 08:00-09:00 local time (America/Detroit)"
        );
        assert!(title(&map, Some("weighted")).ends_with("|  estimator weighted"));
        let adaptive = map.params.target_rel_stderr > 0.0;
        let expected = if adaptive {
            "K <= 200 draws"
        } else {
            "K = 200 draws"
        };
        assert!(subtitle(&map).contains(expected), "{}", subtitle(&map));
        map.params.target_rel_stderr = if adaptive { 0.0 } else { 0.1 };
        let expected = if adaptive {
            "K = 200 draws"
        } else {
            "K <= 200 draws"
        };
        assert!(subtitle(&map).contains(expected), "{}", subtitle(&map));
    }

    #[test]
    fn png_has_the_cells_frame_labels_scale_bar_and_legend() {
        // The south-west cell unobservable, the others from 0.3 to 0.5 m.
        let map = map_with(6, 4, |col, row| {
            (col + row > 0).then(|| 0.3 + 0.2 * f64::from(col + row) / 8.0)
        });
        let scale = ColourScale::auto(&map);
        let options = MapPngOptions {
            px_per_cell: Some(20),
            scale,
            estimator: None,
        };
        let (w, h, pixels) = decode(&map_png(&map, &options).unwrap());
        let l = layout(&map, &options, 20);
        assert_eq!((w, h), (l.width, l.height));
        assert_eq!(
            (l.map_right - l.map_left, l.map_bottom - l.map_top),
            (120, 80)
        );
        let at = |x: u32, y: u32| pixel(&pixels, w, x, y);
        // South-west cell (bottom-left) black; north-east (top-right) at the top of the data.
        assert_eq!(at(l.map_left + 10, l.map_bottom - 10), BLACK);
        assert_eq!(
            at(l.map_right - 10, l.map_top + 10),
            colour(scale.position(0.5))
        );
        assert_eq!(
            at(l.map_left + 30, l.map_bottom - 10),
            colour(scale.position(0.325))
        );
        // Frame just outside the cells.
        assert_eq!(at(l.map_left - 1, l.map_top + 40), INK);
        assert_eq!(at(l.map_right, l.map_top + 40), INK);
        let ink = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1).any(|y| (x0..x1).any(|x| at(x, y) == INK))
        };
        // Title, latitude labels left of the map, longitude labels under it.
        assert!(ink(0, w, 0, l.map_top - 12));
        assert!(ink(0, l.map_left - 2, l.map_top, l.map_top + 13));
        assert!(ink(
            l.map_left,
            l.map_left + 60,
            l.map_bottom + 4,
            l.map_bottom + 17
        ));
        // Scale bar: 400 m cells at 20 px are 20 m/px; 40 % of 120 px is under 100 px, so
        // the bar may be up to 100 px = 2 000 m: 2 km.
        assert_eq!(at(l.map_left + 50, l.scale_top + 6), INK);
        assert_eq!(at(l.map_left + 102, l.scale_top + 6), WHITE);
        // Legend: swatch black, bar from the ramp's start to its end.
        let y = l.legend_top + BAR_HEIGHT / 2;
        assert_eq!(at(l.map_left + 3, y), BLACK);
        assert_eq!(at(l.bar_left, y), colour(0.0));
        assert_eq!(at(l.bar_right - 1, y), colour(1.0));
        assert!(
            ink(l.bar_left - 10, l.bar_right + 20, y + 10, y + 25),
            "tick labels"
        );
        assert!(ink(0, w, h - 26, h - MARGIN), "caption");
        // Nothing below the caption's bottom margin.
        assert!(!ink(0, w, h - MARGIN + 1, h));
    }

    #[test]
    fn default_size_fits_and_tiny_maps_still_have_room_for_the_legend() {
        let map = map_with(1, 1, |_, _| Some(0.4));
        let scale = ColourScale::auto(&map);
        let options = MapPngOptions {
            px_per_cell: None,
            scale,
            estimator: None,
        };
        let (w, _, _) = decode(&map_png(&map, &options).unwrap());
        let l = layout(&map, &options, fit_px_per_cell(1, 1));
        assert!(w >= l.bar_right + 24 && l.bar_right - l.bar_left >= MIN_BAR_WIDTH);
    }
}
