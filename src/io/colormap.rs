//! The colour-mapped disparity PNG: a perceptual colour map over the valid range, with a scale bar.

use std::path::Path;

use super::disparity::{is_valid, DispMap};
use super::error::IoResult;
use super::fs::write_atomic;
use super::png::encode_png_rgb8;

/// Perceptual colour maps for disparity visualisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ColorMap {
    #[default]
    Turbo,
    Viridis,
}

impl ColorMap {
    fn gradient(self) -> colorous::Gradient {
        match self {
            ColorMap::Turbo => colorous::TURBO,
            ColorMap::Viridis => colorous::VIRIDIS,
        }
    }

    /// Colour at t ∈ [0, 1] (clamped).
    pub fn eval(self, t: f64) -> [u8; 3] {
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        let c = self.gradient().eval_continuous(t);
        [c.r, c.g, c.b]
    }
}

/// Options of [`colorize_disparity`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorizeOptions {
    pub colormap: ColorMap,
    /// Value range mapped to the ends of the colour map; `None` = min/max of the valid pixels.
    pub range: Option<(f32, f32)>,
    /// Append a scale bar (colour strip, ticks, value labels) on the right.
    pub scale_bar: bool,
}

impl Default for ColorizeOptions {
    fn default() -> Self {
        ColorizeOptions {
            colormap: ColorMap::Turbo,
            range: None,
            scale_bar: true,
        }
    }
}

/// Width in pixels of the scale-bar panel appended to the right of the map.
pub const SCALE_BAR_WIDTH: u32 = 80;
/// With a scale bar, the picture is at least this tall (the map is top-aligned, the rest black).
pub const SCALE_BAR_MIN_HEIGHT: u32 = 48;

/// Size (width, height) of the picture [`colorize_disparity`] makes for a `width × height` map.
pub fn colorized_size(width: u32, height: u32, opts: &ColorizeOptions) -> (u32, u32) {
    if opts.scale_bar {
        (width + SCALE_BAR_WIDTH, height.max(SCALE_BAR_MIN_HEIGHT))
    } else {
        (width, height)
    }
}

/// The value range used for a map: `opts.range`, else the valid min/max, else (0, 1). Widened to a non-empty
/// interval when min = max.
pub fn color_range(map: &DispMap, opts: &ColorizeOptions) -> (f32, f32) {
    let (lo, hi) = opts
        .range
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .or_else(|| map.valid_range())
        .unwrap_or((0.0, 1.0));
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
    if hi > lo {
        (lo, hi)
    } else {
        (lo, lo + 1.0)
    }
}

/// Colour-maps a disparity map (invalid = black), optionally with a scale bar of [`SCALE_BAR_WIDTH`] pixels
/// on the right: a vertical strip (max at the top, min at the bottom), tick marks, and value labels at the
/// ticks (min and max included) in a built-in 3×5 pixel font.
pub fn colorize_disparity(map: &DispMap, opts: &ColorizeOptions) -> ::image::RgbImage {
    let (cw, ch) = colorized_size(map.width, map.height, opts);
    let mut canvas = Canvas {
        width: cw,
        height: ch,
        data: vec![0u8; 3 * cw as usize * ch as usize],
    };
    let (lo, hi) = color_range(map, opts);
    let span = (hi - lo) as f64;
    for y in 0..map.height {
        for x in 0..map.width {
            let i = y as usize * map.width as usize + x as usize;
            let v = map.data.get(i).copied().unwrap_or(0.0);
            if is_valid(v) {
                canvas.put(x, y, opts.colormap.eval((v - lo) as f64 / span));
            }
        }
    }
    if opts.scale_bar {
        draw_scale_bar(&mut canvas, map.width, lo, hi, opts.colormap);
    }
    ::image::RgbImage::from_raw(cw, ch, canvas.data).expect("canvas size matches its buffer")
}

/// PNG bytes of [`colorize_disparity`].
pub fn encode_disparity_color_png(
    map: &DispMap,
    opts: &ColorizeOptions,
    path: &Path,
) -> IoResult<Vec<u8>> {
    let img = colorize_disparity(map, opts);
    encode_png_rgb8(img.width(), img.height(), img.as_raw(), path)
}

/// Writes [`colorize_disparity`] as an RGB PNG, atomically.
pub fn write_disparity_color_png(
    path: impl AsRef<Path>,
    map: &DispMap,
    opts: &ColorizeOptions,
) -> IoResult<()> {
    let path = path.as_ref();
    let bytes = encode_disparity_color_png(map, opts, path)?;
    write_atomic(path, &bytes)
}

struct Canvas {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl Canvas {
    fn put(&mut self, x: u32, y: u32, c: [u8; 3]) {
        if x < self.width && y < self.height {
            let i = 3 * (y as usize * self.width as usize + x as usize);
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    fn fill(&mut self, x0: u32, y0: u32, w: u32, h: u32, c: [u8; 3]) {
        for y in y0..y0.saturating_add(h) {
            for x in x0..x0.saturating_add(w) {
                self.put(x, y, c);
            }
        }
    }

    /// Draws `text` with its top-left corner at (x, y), glyphs 3×5 scaled by `scale`, 1 glyph column apart.
    fn text(&mut self, x: u32, y: u32, text: &str, scale: u32, c: [u8; 3]) {
        let mut cx = x;
        for ch in text.chars() {
            let rows = glyph(ch);
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..3u32 {
                    if bits & (0b100 >> col) != 0 {
                        self.fill(cx + col * scale, y + r as u32 * scale, scale, scale, c);
                    }
                }
            }
            cx += 4 * scale;
        }
    }
}

/// 3×5 bitmap glyphs (each row: 3 bits, MSB = left column).
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '+' => [0b000, 0b010, 0b111, 0b010, 0b000],
        'e' => [0b000, 0b111, 0b111, 0b100, 0b111],
        _ => [0b111, 0b101, 0b101, 0b101, 0b111],
    }
}

/// A label of at most 6 characters for a scale-bar value.
pub fn format_scale_label(v: f32) -> String {
    for prec in [2usize, 1, 0] {
        let s = format!("{v:.prec$}");
        if s.len() <= 6 {
            return s;
        }
    }
    format!("{v:.0e}")
}

fn draw_scale_bar(canvas: &mut Canvas, map_width: u32, lo: f32, hi: f32, cmap: ColorMap) {
    const WHITE: [u8; 3] = [255, 255, 255];
    let scale = if canvas.height >= 120 { 2 } else { 1 };
    let margin = 3 * scale + 2; // half a glyph plus a little, so the end labels fit
    let strip_x = map_width + 6;
    let strip_w = 14;
    let top = margin;
    let bottom = canvas.height - 1 - margin; // inclusive
    let len = (bottom - top).max(1);
    for y in top..=bottom {
        let t = 1.0 - (y - top) as f64 / len as f64;
        let c = cmap.eval(t);
        canvas.fill(strip_x, y, strip_w, 1, c);
    }
    let ticks: u32 = if len >= 40 { 5 } else { 2 };
    for k in 0..ticks {
        let f = k as f64 / (ticks - 1) as f64; // 0 = min (bottom), 1 = max (top)
        let y = bottom - (f * len as f64).round() as u32;
        // The tick cuts into the strip so that it cannot be read as a minus sign of the label.
        canvas.fill(strip_x + strip_w - 4, y, 7, 1, WHITE);
        let value = lo as f64 + f * (hi - lo) as f64;
        let label = format_scale_label(value as f32);
        let ty = y.saturating_sub(2 * scale);
        canvas.text(strip_x + strip_w + 8, ty, &label, scale, WHITE);
    }
}
