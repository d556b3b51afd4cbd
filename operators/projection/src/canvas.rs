//! A small RGB8 raster with the drawing the renderers need: alpha blending, convex/simple
//! polygon fill with a per-pixel acceptance test (the depth test of the Affordance RGB), discs,
//! thick segments, labels in the embedded font, and PNG encoding.
//!
//! Pixel (x, y) covers `[x, x+1) x [y, y+1)`; a shape covers a pixel when it contains the
//! pixel's centre. No anti-aliasing, so output is bit-exact and golden tests are stable.

use dataflow_api::messages::sensor::{ImageView, PixelEncoding};

use crate::error::ProjectionError;
use crate::font;

pub type Rgb = [u8; 3];

pub const BLACK: Rgb = [0, 0, 0];
pub const WHITE: Rgb = [255, 255, 255];

/// An RGB8 image, rows top to bottom.
#[derive(Debug, Clone, PartialEq)]
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Canvas {
    pub fn new(width: u32, height: u32, fill: Rgb) -> Canvas {
        let mut data = Vec::with_capacity(width as usize * height as usize * 3);
        for _ in 0..width as usize * height as usize {
            data.extend_from_slice(&fill);
        }
        Canvas { width, height, data }
    }

    /// A copy of an image as RGB (rgba drops alpha, mono is replicated).
    pub fn from_image(image: &ImageView<'_>) -> Canvas {
        let data = match image.encoding {
            PixelEncoding::Rgb8 => image.data.to_vec(),
            PixelEncoding::Rgba8 => image.data.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
            PixelEncoding::Mono8 => image.data.iter().flat_map(|&g| [g, g, g]).collect(),
        };
        Canvas { width: image.width, height: image.height, data }
    }

    pub fn get(&self, x: u32, y: u32) -> Rgb {
        let i = (y as usize * self.width as usize + x as usize) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Blends `colour` over pixel (x, y) with opacity `alpha` in [0, 1]; outside pixels are ignored.
    #[inline]
    pub fn blend(&mut self, x: i64, y: i64, colour: Rgb, alpha: f32) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        if alpha >= 1.0 {
            self.data[i..i + 3].copy_from_slice(&colour);
            return;
        }
        for (value, target) in self.data[i..i + 3].iter_mut().zip(colour) {
            let old = *value as f32;
            *value = (old + (target as f32 - old) * alpha).round().clamp(0.0, 255.0) as u8;
        }
    }

    /// Fills a simple polygon (even-odd rule, pixel centres) with `colour` at `alpha`, where
    /// `accept(x, y)` also holds. Vertices are continuous pixel coordinates; non-finite ones
    /// make the call a no-op.
    pub fn fill_polygon(
        &mut self,
        points: &[[f64; 2]],
        colour: Rgb,
        alpha: f32,
        mut accept: impl FnMut(u32, u32) -> bool,
    ) {
        if points.len() < 3 || points.iter().any(|p| !p[0].is_finite() || !p[1].is_finite()) {
            return;
        }
        let y_min = points.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min);
        let y_max = points.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max);
        let row_from = (y_min - 0.5).ceil().max(0.0) as i64;
        let row_to = ((y_max - 0.5).floor()).min(self.height as f64 - 1.0) as i64;
        let mut xs: Vec<f64> = Vec::with_capacity(8);
        for row in row_from..=row_to {
            let yc = row as f64 + 0.5;
            xs.clear();
            for i in 0..points.len() {
                let (a, b) = (points[i], points[(i + 1) % points.len()]);
                if (a[1] <= yc) != (b[1] <= yc) {
                    xs.push(a[0] + (yc - a[1]) / (b[1] - a[1]) * (b[0] - a[0]));
                }
            }
            xs.sort_by(|a, b| a.total_cmp(b));
            for pair in xs.chunks_exact(2) {
                let from = (pair[0] - 0.5).ceil().max(0.0) as i64;
                let to = ((pair[1] - 0.5).ceil() - 1.0).min(self.width as f64 - 1.0) as i64;
                for col in from..=to {
                    if accept(col as u32, row as u32) {
                        self.blend(col, row, colour, alpha);
                    }
                }
            }
        }
    }

    /// Fills a disc of radius `r` centred at continuous coordinates (cx, cy).
    pub fn fill_disc(&mut self, cx: f64, cy: f64, r: f64, colour: Rgb, alpha: f32) {
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            return;
        }
        let (x0, x1) = ((cx - r - 0.5).floor() as i64, (cx + r + 0.5).ceil() as i64);
        let (y0, y1) = ((cy - r - 0.5).floor() as i64, (cy + r + 0.5).ceil() as i64);
        let (x0, x1) = (x0.max(0), x1.min(self.width as i64 - 1));
        let (y0, y1) = (y0.max(0), y1.min(self.height as i64 - 1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.blend(x, y, colour, alpha);
                }
            }
        }
    }

    /// A segment of width `width` (a filled rectangle; round caps when `round_caps`).
    pub fn thick_line(&mut self, a: [f64; 2], b: [f64; 2], width: f64, colour: Rgb, round_caps: bool) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if round_caps {
            self.fill_disc(a[0], a[1], width / 2.0, colour, 1.0);
            self.fill_disc(b[0], b[1], width / 2.0, colour, 1.0);
        }
        // Also catches a NaN length.
        if len.is_nan() || len <= 1e-9 {
            return;
        }
        let (nx, ny) = (-dy / len * width / 2.0, dx / len * width / 2.0);
        let quad = [[a[0] + nx, a[1] + ny], [b[0] + nx, b[1] + ny], [b[0] - nx, b[1] - ny], [a[0] - nx, a[1] - ny]];
        self.fill_polygon(&quad, colour, 1.0, |_, _| true);
    }

    /// Draws `text` at `scale` centred on (cx, cy), in `colour` with a 1-font-pixel `outline`.
    pub fn text_centered(
        &mut self,
        text: &str,
        cx: f64,
        cy: f64,
        scale: u32,
        colour: Rgb,
        outline: Option<Rgb>,
    ) -> Result<(), ProjectionError> {
        if !font::can_render(text) {
            return Err(ProjectionError::NoGlyph(text.to_string()));
        }
        let (w, h) = font::text_size(text, scale);
        let x0 = (cx - w as f64 / 2.0).round() as i64;
        let y0 = (cy - h as f64 / 2.0).round() as i64;
        if let Some(o) = outline {
            let s = scale.div_ceil(2).max(1) as i64;
            let mut lit = Vec::new();
            font::for_each_pixel(text, x0, y0, scale, |x, y| lit.push((x, y)));
            for &(x, y) in &lit {
                for dy in -s..=s {
                    for dx in -s..=s {
                        self.blend(x + dx, y + dy, o, 1.0);
                    }
                }
            }
        }
        font::for_each_pixel(text, x0, y0, scale, |x, y| self.blend(x, y, colour, 1.0));
        Ok(())
    }

    /// A label: a disc in `fill` with a black rim, and `text` in black or white (whichever
    /// contrasts more with `fill`, [`ink_for`]), centred on (cx, cy). Returns the disc radius.
    pub fn label(&mut self, text: &str, cx: f64, cy: f64, scale: u32, fill: Rgb) -> Result<f64, ProjectionError> {
        let (w, h) = font::text_size(text, scale);
        let r = (w.max(h) as f64) / 2.0 + 2.0 * scale as f64;
        self.fill_disc(cx, cy, r + scale as f64, BLACK, 1.0);
        self.fill_disc(cx, cy, r, fill, 1.0);
        self.text_centered(text, cx, cy, scale, ink_for(fill), None)?;
        Ok(r + scale as f64)
    }

    /// PNG bytes of the canvas.
    pub fn encode_png(&self) -> Result<Vec<u8>, ProjectionError> {
        let mut out = Vec::new();
        let encoder = image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Adaptive,
        );
        image::ImageEncoder::write_image(encoder, &self.data, self.width, self.height, image::ExtendedColorType::Rgb8)
            .map_err(|e| ProjectionError::Png(e.to_string()))?;
        Ok(out)
    }

    /// Decodes PNG bytes (RGB8 or RGBA8) into a canvas: for tests and fixtures.
    pub fn decode_png(bytes: &[u8]) -> Result<Canvas, ProjectionError> {
        let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
            .map_err(|e| ProjectionError::Png(e.to_string()))?
            .to_rgb8();
        Ok(Canvas { width: img.width(), height: img.height(), data: img.into_raw() })
    }
}

/// A label to place: text in a disc of `fill` (with an optional coloured `rim`), wanted at `at`.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelSpec {
    pub text: String,
    pub at: [f64; 2],
    pub scale: u32,
    pub fill: Rgb,
    pub rim: Option<Rgb>,
}

impl LabelSpec {
    /// Radius of the label's disc, rim included.
    pub fn radius(&self) -> f64 {
        let (w, h) = font::text_size(&self.text, self.scale);
        (w.max(h) as f64) / 2.0 + 3.0 * self.scale as f64 + if self.rim.is_some() { self.scale as f64 } else { 0.0 }
    }
}

/// Where to draw each label so that none overlaps another or leaves the canvas: starting from
/// the wanted points (clamped inside), overlapping pairs are pushed apart along the line between
/// them (to the right for coincident ones), for a bounded number of rounds. Deterministic.
pub fn place_labels(width: u32, height: u32, labels: &[LabelSpec]) -> Vec<[f64; 2]> {
    let clamp =
        |p: [f64; 2], r: f64| [p[0].clamp(r, (width as f64 - r).max(r)), p[1].clamp(r, (height as f64 - r).max(r))];
    let radii: Vec<f64> = labels.iter().map(LabelSpec::radius).collect();
    let mut at: Vec<[f64; 2]> = labels.iter().zip(&radii).map(|(l, &r)| clamp(l.at, r)).collect();
    for _ in 0..100 {
        let mut moved = false;
        for i in 0..at.len() {
            for j in i + 1..at.len() {
                let (dx, dy) = (at[j][0] - at[i][0], at[j][1] - at[i][1]);
                let d = dx.hypot(dy);
                let min = radii[i] + radii[j] + 1.0;
                if d < min {
                    let (ux, uy) = if d > 1e-6 { (dx / d, dy / d) } else { (1.0, 0.0) };
                    let push = (min - d) / 2.0 + 0.01;
                    at[i] = clamp([at[i][0] - ux * push, at[i][1] - uy * push], radii[i]);
                    at[j] = clamp([at[j][0] + ux * push, at[j][1] + uy * push], radii[j]);
                    moved = true;
                }
            }
        }
        if !moved {
            break;
        }
    }
    at
}

impl Canvas {
    /// Draws labels at positions from [`place_labels`].
    pub fn draw_labels(&mut self, labels: &[LabelSpec]) -> Result<Vec<[f64; 2]>, ProjectionError> {
        let at = place_labels(self.width, self.height, labels);
        for (l, p) in labels.iter().zip(&at) {
            if let Some(rim) = l.rim {
                self.fill_disc(p[0], p[1], l.radius(), rim, 1.0);
            }
            self.label(&l.text, p[0], p[1], l.scale, l.fill)?;
        }
        Ok(at)
    }
}

/// Perceived brightness of a colour (ITU-R BT.601 weights), 0-255.
pub fn luminance(c: Rgb) -> f64 {
    0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64
}

/// Relative luminance of an sRGB colour (WCAG 2), 0-1.
pub fn relative_luminance(c: Rgb) -> f64 {
    let linear = |v: u8| {
        let v = v as f64 / 255.0;
        if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) }
    };
    0.2126 * linear(c[0]) + 0.7152 * linear(c[1]) + 0.0722 * linear(c[2])
}

/// WCAG 2 contrast ratio of two colours, 1-21.
pub fn contrast_ratio(a: Rgb, b: Rgb) -> f64 {
    let (la, lb) = (relative_luminance(a), relative_luminance(b));
    (la.max(lb) + 0.05) / (la.min(lb) + 0.05)
}

/// The ink, black or white, with the higher contrast on `fill` (at least 4.58 for any fill).
pub fn ink_for(fill: Rgb) -> Rgb {
    if contrast_ratio(BLACK, fill) >= contrast_ratio(WHITE, fill) { BLACK } else { WHITE }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_fill_covers_pixel_centres_exactly() {
        let mut c = Canvas::new(10, 10, BLACK);
        c.fill_polygon(&[[2.0, 2.0], [6.0, 2.0], [6.0, 5.0], [2.0, 5.0]], WHITE, 1.0, |_, _| true);
        let lit: usize =
            (0..10).flat_map(|y| (0..10).map(move |x| (x, y))).filter(|&(x, y)| c.get(x, y) == WHITE).count();
        assert_eq!(lit, 12, "a 4x3 rectangle on pixel edges covers 12 pixels");
        assert_eq!(c.get(2, 2), WHITE);
        assert_eq!(c.get(6, 2), BLACK);
        // The acceptance test masks pixels; NaN vertices draw nothing.
        let mut d = Canvas::new(10, 10, BLACK);
        d.fill_polygon(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]], WHITE, 1.0, |x, _| x < 3);
        assert_eq!(d.get(2, 5), WHITE);
        assert_eq!(d.get(3, 5), BLACK);
        d.fill_polygon(&[[f64::NAN, 0.0], [10.0, 0.0], [10.0, 10.0]], [9, 9, 9], 1.0, |_, _| true);
        assert_eq!(d.get(9, 1), BLACK);
        // Off-canvas shapes are clipped, not a panic.
        d.fill_polygon(&[[-50.0, -50.0], [500.0, -50.0], [500.0, 500.0]], WHITE, 0.5, |_, _| true);
        d.fill_disc(-3.0, 4.0, 100.0, WHITE, 1.0);
    }

    #[test]
    fn png_round_trips_and_labels_reject_unknown_glyphs() {
        let mut c = Canvas::new(40, 30, [10, 20, 30]);
        c.label("12", 20.0, 15.0, 1, [230, 25, 75]).unwrap();
        assert_eq!(Canvas::decode_png(&c.encode_png().unwrap()).unwrap(), c);
        assert!(matches!(c.label("x", 5.0, 5.0, 1, WHITE), Err(ProjectionError::NoGlyph(_))));
    }
}
