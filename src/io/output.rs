//! Outputs: atomic file writes that never clobber an input, a colour-mapped disparity PNG with a scale bar, and
//! a PLY point cloud from a disparity map.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::calib::StereoCalib;
use super::disparity::{is_valid, DispMap};
use super::error::{read_bytes, IoError, IoResult};
use super::image::{encode_png_rgb8, unit_to_u8, RgbImage};

// ---------------------------------------------------------------------------------------------------------------
// Atomic writes
// ---------------------------------------------------------------------------------------------------------------

/// Writes `bytes` to `path` atomically: the data goes to a temporary file in the destination directory, is
/// flushed to disk, and is then renamed over `path`. A reader sees either the old file or the complete new
/// one; on any error the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> IoResult<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] with the content produced by a closure writing into a buffered writer.
pub fn write_atomic_with(
    path: impl AsRef<Path>,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> IoResult<()> {
    let path = path.as_ref();
    let werr = |source: std::io::Error| IoError::Write {
        path: path.to_path_buf(),
        source,
    };
    if path.file_name().is_none() {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: "output path has no file name".into(),
        });
    }
    if path.is_dir() {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: "output path is a directory".into(),
        });
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".ccvnorm-tmp-")
        .tempfile_in(&dir)
        .map_err(werr)?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w).map_err(werr)?;
        w.flush().map_err(werr)?;
    }
    tmp.as_file().sync_all().map_err(werr)?;
    tmp.persist(path).map_err(|e| werr(e.error))?;
    Ok(())
}

/// Refuses to write over any of a set of input files, however the output path spells them (relative paths,
/// `..`, symbolic links, and on Unix hard links are all resolved).
#[derive(Debug, Clone, Default)]
pub struct OutputGuard {
    inputs: Vec<(PathBuf, PathBuf)>, // (as given, resolved)
}

impl OutputGuard {
    /// A guard protecting `inputs`.
    pub fn new<I, P>(inputs: I) -> OutputGuard
    where
        I: IntoIterator<Item = P>,
        P: AsRef<Path>,
    {
        OutputGuard {
            inputs: inputs
                .into_iter()
                .map(|p| (p.as_ref().to_path_buf(), resolve(p.as_ref())))
                .collect(),
        }
    }

    /// Adds one more protected input.
    pub fn protect(&mut self, input: impl AsRef<Path>) {
        let p = input.as_ref();
        self.inputs.push((p.to_path_buf(), resolve(p)));
    }

    /// `Err(WouldOverwriteInput)` when `path` is one of the protected inputs.
    pub fn check(&self, path: impl AsRef<Path>) -> IoResult<()> {
        let path = path.as_ref();
        let resolved = resolve(path);
        for (given, input) in &self.inputs {
            if *input == resolved || same_file(path, given) {
                return Err(IoError::WouldOverwriteInput {
                    path: path.to_path_buf(),
                    input: given.clone(),
                });
            }
        }
        Ok(())
    }

    /// [`check`](Self::check), then [`write_atomic`].
    pub fn write(&self, path: impl AsRef<Path>, bytes: &[u8]) -> IoResult<()> {
        self.check(&path)?;
        write_atomic(path, bytes)
    }
}

/// Absolute, symlink-free form of a path that may not exist yet (its parent is resolved instead).
fn resolve(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    match (abs.parent(), abs.file_name()) {
        (Some(parent), Some(name)) => std::fs::canonicalize(parent)
            .map(|c| c.join(name))
            .unwrap_or(abs.clone()),
        _ => abs,
    }
}

#[cfg(unix)]
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_a: &Path, _b: &Path) -> bool {
    false
}

// ---------------------------------------------------------------------------------------------------------------
// Colour map with scale bar
// ---------------------------------------------------------------------------------------------------------------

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

// ---------------------------------------------------------------------------------------------------------------
// PLY point cloud
// ---------------------------------------------------------------------------------------------------------------

/// Pinhole stereo intrinsics for back-projection: Z = fb / (d + doffs), X = (u − cx)·Z/fx, Y = (v − cy)·Z/fy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeStereo {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// fx · baseline in px·m (or px·mm for Middlebury, which gives depths in mm).
    pub fb: f64,
    /// Middlebury's x-difference of the principal points; 0 for KITTI.
    pub doffs: f64,
}

impl PinholeStereo {
    /// Intrinsics of the left rectified camera (P2) and the true P2/P3 baseline.
    pub fn from_calib(calib: &StereoCalib) -> PinholeStereo {
        let (cx, cy) = calib.principal_point();
        PinholeStereo {
            fx: calib.focal(),
            fy: calib.focal_y(),
            cx,
            cy,
            fb: calib.fb(),
            doffs: 0.0,
        }
    }
}

/// One coloured point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlyPoint {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub rgb: [u8; 3],
}

/// PLY encodings written and read back by this module.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
}

/// The colour of points when no image is given.
pub const PLY_DEFAULT_GRAY: [u8; 3] = [200, 200, 200];

/// Back-projects every valid disparity (finite, > 0, and d + doffs > 0) to a point in the left camera frame
/// (x right, y down, z forward), coloured from `rgb` when given (it must be the same size as `disp`).
/// `path` names the map in the size-mismatch error.
pub fn disparity_to_points(
    disp: &DispMap,
    rgb: Option<&RgbImage>,
    cam: &PinholeStereo,
    path: &Path,
) -> IoResult<Vec<PlyPoint>> {
    disp.check_data_len(path)?;
    if let Some(img) = rgb {
        img.check_len(path)?;
        if img.width != disp.width || img.height != disp.height {
            return Err(IoError::SizeMismatch {
                path: path.to_path_buf(),
                what: "RGB image vs disparity map",
                expected_width: disp.width,
                expected_height: disp.height,
                found_width: img.width,
                found_height: img.height,
            });
        }
    }
    let mut out = Vec::new();
    let n = disp.width as usize * disp.height as usize;
    for v in 0..disp.height {
        for u in 0..disp.width {
            let i = v as usize * disp.width as usize + u as usize;
            let d = disp.data[i];
            if !is_valid(d) || d as f64 + cam.doffs <= 0.0 {
                continue;
            }
            let z = cam.fb / (d as f64 + cam.doffs);
            let x = (u as f64 - cam.cx) * z / cam.fx;
            let y = (v as f64 - cam.cy) * z / cam.fy;
            let color = match rgb {
                Some(img) => [
                    unit_to_u8(img.data[i]),
                    unit_to_u8(img.data[n + i]),
                    unit_to_u8(img.data[2 * n + i]),
                ],
                None => PLY_DEFAULT_GRAY,
            };
            out.push(PlyPoint {
                x: x as f32,
                y: y as f32,
                z: z as f32,
                rgb: color,
            });
        }
    }
    Ok(out)
}

const PLY_PROPERTIES: [(&str, &str); 6] = [
    ("float", "x"),
    ("float", "y"),
    ("float", "z"),
    ("uchar", "red"),
    ("uchar", "green"),
    ("uchar", "blue"),
];

/// Encodes points as PLY 1.0 (`x y z` float, `red green blue` uchar).
pub fn encode_ply(points: &[PlyPoint], format: PlyFormat) -> Vec<u8> {
    let fmt = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
    };
    let mut out = Vec::new();
    let mut header = format!(
        "ply\nformat {fmt} 1.0\ncomment written by ccvnorm\nelement vertex {}\n",
        points.len()
    );
    for (t, n) in PLY_PROPERTIES {
        header.push_str(&format!("property {t} {n}\n"));
    }
    header.push_str("end_header\n");
    out.extend_from_slice(header.as_bytes());
    match format {
        PlyFormat::Ascii => {
            for p in points {
                let line = format!(
                    "{} {} {} {} {} {}\n",
                    p.x, p.y, p.z, p.rgb[0], p.rgb[1], p.rgb[2]
                );
                out.extend_from_slice(line.as_bytes());
            }
        }
        PlyFormat::BinaryLittleEndian => {
            out.reserve(points.len() * 15);
            for p in points {
                out.extend_from_slice(&p.x.to_le_bytes());
                out.extend_from_slice(&p.y.to_le_bytes());
                out.extend_from_slice(&p.z.to_le_bytes());
                out.extend_from_slice(&p.rgb);
            }
        }
    }
    out
}

/// Writes points as PLY ([`encode_ply`]), atomically.
pub fn write_ply(path: impl AsRef<Path>, points: &[PlyPoint], format: PlyFormat) -> IoResult<()> {
    write_atomic(path, &encode_ply(points, format))
}

/// A parsed PLY header.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyHeader {
    pub format: PlyFormat,
    pub vertex_count: usize,
    /// (type, name) of each vertex property, in order.
    pub properties: Vec<(String, String)>,
    /// Byte length of the header including the `end_header` line.
    pub header_len: usize,
}

/// Parses a PLY header (ascii or binary_little_endian 1.0, one `vertex` element).
pub fn parse_ply_header(bytes: &[u8], path: &Path) -> IoResult<PlyHeader> {
    let bad = |reason: String| IoError::Ply {
        path: path.to_path_buf(),
        reason,
    };
    let end_tag = b"end_header\n";
    let end = bytes
        .windows(end_tag.len())
        .position(|w| w == end_tag)
        .ok_or_else(|| bad("no end_header line".into()))?;
    let header_len = end + end_tag.len();
    let text = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not text".into()))?;
    let mut lines = text.lines();
    if lines.next() != Some("ply") {
        return Err(bad("first line is not \"ply\"".into()));
    }
    let mut format = None;
    let mut vertex_count = None;
    let mut properties = Vec::new();
    let mut in_vertex = false;
    for line in lines {
        let f: Vec<&str> = line.split_whitespace().collect();
        match f.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", fmt, "1.0"] => {
                format = Some(match *fmt {
                    "ascii" => PlyFormat::Ascii,
                    "binary_little_endian" => PlyFormat::BinaryLittleEndian,
                    other => return Err(bad(format!("unsupported format {other:?}"))),
                })
            }
            ["element", "vertex", n] => {
                vertex_count = Some(
                    n.parse::<usize>()
                        .map_err(|_| bad(format!("vertex count {n:?} is not a number")))?,
                );
                in_vertex = true;
            }
            ["element", other, _] => {
                return Err(bad(format!("unsupported element {other:?} (only vertex)")))
            }
            ["property", t, n] if in_vertex => properties.push((t.to_string(), n.to_string())),
            _ => return Err(bad(format!("unexpected header line {line:?}"))),
        }
    }
    Ok(PlyHeader {
        format: format.ok_or_else(|| bad("no format line".into()))?,
        vertex_count: vertex_count.ok_or_else(|| bad("no vertex element".into()))?,
        properties,
        header_len,
    })
}

/// Reads back a PLY file in the layout [`encode_ply`] writes (either format).
pub fn read_ply(path: impl AsRef<Path>) -> IoResult<Vec<PlyPoint>> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_ply(&bytes, path)
}

/// [`read_ply`] on bytes in memory.
pub fn decode_ply(bytes: &[u8], path: &Path) -> IoResult<Vec<PlyPoint>> {
    let bad = |reason: String| IoError::Ply {
        path: path.to_path_buf(),
        reason,
    };
    let h = parse_ply_header(bytes, path)?;
    let expected: Vec<(String, String)> = PLY_PROPERTIES
        .iter()
        .map(|(t, n)| (t.to_string(), n.to_string()))
        .collect();
    if h.properties != expected {
        return Err(bad(format!(
            "vertex properties {:?}, only x y z float + red green blue uchar are supported",
            h.properties
        )));
    }
    let body = &bytes[h.header_len..];
    let mut out = Vec::with_capacity(h.vertex_count.min(body.len()));
    match h.format {
        PlyFormat::BinaryLittleEndian => {
            let need = h
                .vertex_count
                .checked_mul(15)
                .ok_or_else(|| bad("vertex count overflows".into()))?;
            if body.len() != need {
                return Err(bad(format!(
                    "body is {} bytes, {} vertices need {need}",
                    body.len(),
                    h.vertex_count
                )));
            }
            for r in body.chunks_exact(15) {
                let f = |o: usize| f32::from_le_bytes([r[o], r[o + 1], r[o + 2], r[o + 3]]);
                out.push(PlyPoint {
                    x: f(0),
                    y: f(4),
                    z: f(8),
                    rgb: [r[12], r[13], r[14]],
                });
            }
        }
        PlyFormat::Ascii => {
            let text =
                std::str::from_utf8(body).map_err(|_| bad("ascii body is not text".into()))?;
            let mut lines = text.lines().filter(|l| !l.trim().is_empty());
            for i in 0..h.vertex_count {
                let line = lines
                    .next()
                    .ok_or_else(|| bad(format!("only {i} of {} vertices", h.vertex_count)))?;
                let f: Vec<&str> = line.split_whitespace().collect();
                if f.len() != 6 {
                    return Err(bad(format!(
                        "vertex {i} has {} fields, expected 6",
                        f.len()
                    )));
                }
                let num = |s: &str| {
                    s.parse::<f32>()
                        .map_err(|_| bad(format!("vertex {i}: {s:?} is not a number")))
                };
                let byte = |s: &str| {
                    s.parse::<u8>()
                        .map_err(|_| bad(format!("vertex {i}: {s:?} is not a uchar")))
                };
                out.push(PlyPoint {
                    x: num(f[0])?,
                    y: num(f[1])?,
                    z: num(f[2])?,
                    rgb: [byte(f[3])?, byte(f[4])?, byte(f[5])?],
                });
            }
            if lines.next().is_some() {
                return Err(bad(format!("more than {} vertices", h.vertex_count)));
            }
        }
    }
    Ok(out)
}
