//! PLY point clouds: back-projection of a disparity map through a pinhole stereo camera, binary and ASCII
//! encoding, and a reader for the files this module writes.

use std::path::Path;

use super::calib::StereoCalib;
use super::disparity::{is_valid, DispMap};
use super::error::{IoError, IoResult};
use super::fs::{read_bytes, write_atomic};
use super::image::{unit_to_u8, RgbImage};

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
