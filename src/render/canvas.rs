//! An RGB raster with rectangles and text, encoded as PNG.
//!
//! Text uses the ISO 8859-1 bitmap fonts of `embedded-graphics` (so `°`, `²` and `µ` are
//! available; other characters are drawn as `?`).

use embedded_graphics::mono_font::{iso_8859_1, MonoFont, MonoTextStyle};
use embedded_graphics::pixelcolor::Rgb888;
use embedded_graphics::prelude::{DrawTarget, OriginDimensions, Pixel, Point, Size};
use embedded_graphics::text::{Baseline, Text};
use embedded_graphics::Drawable;

use super::RenderError;

pub const WHITE: [u8; 3] = [255, 255, 255];
pub const BLACK: [u8; 3] = [0, 0, 0];
/// Text and frame colour.
pub const INK: [u8; 3] = [40, 40, 40];

/// Bold title font, 9 × 15 px.
pub const TITLE_FONT: &MonoFont<'static> = &iso_8859_1::FONT_9X15_BOLD;
/// Label font, 7 × 13 px.
pub const LABEL_FONT: &MonoFont<'static> = &iso_8859_1::FONT_7X13;

/// An RGB image being drawn; (0, 0) is the top-left pixel.
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pixels: Vec<u8>,
}

impl OriginDimensions for Canvas {
    fn size(&self) -> Size {
        Size::new(self.width, self.height)
    }
}

impl DrawTarget for Canvas {
    type Color = Rgb888;
    type Error = std::convert::Infallible;

    fn draw_iter<I: IntoIterator<Item = Pixel<Rgb888>>>(
        &mut self,
        pixels: I,
    ) -> Result<(), Self::Error> {
        for Pixel(point, colour) in pixels {
            if let (Ok(x), Ok(y)) = (u32::try_from(point.x), u32::try_from(point.y)) {
                self.set(x, y, [colour.r(), colour.g(), colour.b()]);
            }
        }
        Ok(())
    }
}

use embedded_graphics::pixelcolor::RgbColor;

/// Width in pixels of `text` in `font`.
pub fn text_width(font: &MonoFont<'_>, text: &str) -> u32 {
    let n = text.chars().count() as u32;
    if n == 0 {
        return 0;
    }
    n * font.character_size.width + (n - 1) * font.character_spacing
}

/// Height in pixels of a line of `font`.
pub fn text_height(font: &MonoFont<'_>) -> u32 {
    font.character_size.height
}

impl Canvas {
    pub fn new(width: u32, height: u32, background: [u8; 3]) -> Self {
        let pixels = background
            .iter()
            .copied()
            .cycle()
            .take((width as usize) * (height as usize) * 3)
            .collect();
        Self {
            width,
            height,
            pixels,
        }
    }

    /// Sets one pixel (ignored outside the image).
    pub fn set(&mut self, x: u32, y: u32, rgb: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = ((y as usize) * (self.width as usize) + x as usize) * 3;
            self.pixels[i..i + 3].copy_from_slice(&rgb);
        }
    }

    /// The colour of one pixel.
    pub fn get(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y as usize) * (self.width as usize) + x as usize) * 3;
        [self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]]
    }

    /// Fills `[x0, x1) × [y0, y1)`, clipped to the image.
    pub fn fill(&mut self, x0: u32, y0: u32, x1: u32, y1: u32, rgb: [u8; 3]) {
        for y in y0..y1.min(self.height) {
            for x in x0..x1.min(self.width) {
                self.set(x, y, rgb);
            }
        }
    }

    /// A one-pixel outline just outside `[x0, x1) × [y0, y1)`.
    pub fn frame(&mut self, x0: u32, y0: u32, x1: u32, y1: u32, rgb: [u8; 3]) {
        let (l, t) = (x0.saturating_sub(1), y0.saturating_sub(1));
        self.fill(l, t, x1 + 1, y0, rgb);
        self.fill(l, y1, x1 + 1, y1 + 1, rgb);
        self.fill(l, t, x0, y1 + 1, rgb);
        self.fill(x1, t, x1 + 1, y1 + 1, rgb);
    }

    /// Draws `text` with its top-left corner at (x, y); returns the x just after it.
    pub fn text(&mut self, x: u32, y: u32, text: &str, font: &MonoFont<'_>, rgb: [u8; 3]) -> u32 {
        let style = MonoTextStyle::new(font, Rgb888::new(rgb[0], rgb[1], rgb[2]));
        let origin = Point::new(x as i32, y as i32);
        let _ = Text::with_baseline(text, origin, style, Baseline::Top).draw(self);
        x + text_width(font, text)
    }

    /// Draws `text` ending at x (right-aligned).
    pub fn text_right(
        &mut self,
        right: u32,
        y: u32,
        text: &str,
        font: &MonoFont<'_>,
        rgb: [u8; 3],
    ) {
        let x = right.saturating_sub(text_width(font, text));
        self.text(x, y, text, font, rgb);
    }

    /// Draws `text` centred on x.
    pub fn text_centred(
        &mut self,
        centre: u32,
        y: u32,
        text: &str,
        font: &MonoFont<'_>,
        rgb: [u8; 3],
    ) {
        let x = centre.saturating_sub(text_width(font, text) / 2);
        self.text(x, y, text, font, rgb);
    }

    /// RGB PNG, 8 bits per channel.
    pub fn to_png(&self) -> Result<Vec<u8>, RenderError> {
        let err = |e: png::EncodingError| RenderError::Encoding {
            format: "PNG",
            message: e.to_string(),
        };
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            let mut writer = encoder.write_header().map_err(err)?;
            writer.write_image_data(&self.pixels).map_err(err)?;
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_drawn_where_its_width_says() {
        let mut c = Canvas::new(200, 40, WHITE);
        let end = c.text(10, 5, "42.2°N", LABEL_FONT, INK);
        assert_eq!(end, 10 + text_width(LABEL_FONT, "42.2°N"));
        let inked: Vec<u32> = (0..200)
            .filter(|&x| (0..40).any(|y| c.get(x, y) == INK))
            .collect();
        assert!(*inked.first().unwrap() >= 10, "{inked:?}");
        assert!(*inked.last().unwrap() < end, "{inked:?}");
        assert!(inked.len() > 20);
        assert!((0..200).all(|x| (20..40).all(|y| c.get(x, y) == WHITE)));
    }

    #[test]
    fn frame_surrounds_the_area() {
        let mut c = Canvas::new(10, 10, WHITE);
        c.frame(2, 2, 5, 6, BLACK);
        assert_eq!(c.get(1, 1), BLACK);
        assert_eq!(c.get(5, 6), BLACK);
        assert_eq!(c.get(3, 3), WHITE);
        assert_eq!(c.get(7, 7), WHITE);
    }
}
