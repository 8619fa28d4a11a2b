//! Sparse or dense disparity / depth maps: KITTI 16-bit PNG (value / 256, 0 = invalid) and Middlebury PFM.
//!
//! One type, [`DispMap`], holds either disparities (pixels) or depths (metres); [`DepthMap`] is an alias that
//! documents which one a function means. In both, **0 = invalid**.

use std::path::Path;

use super::decode::decode_any;
use super::error::{IoError, IoResult};
use super::fs::{read_bytes, write_atomic};
use super::image::{crop_plane, CropRect};
use super::png::encode_png_gray16;

/// A row-major float32 map, `data[y * width + x]`; 0 = invalid (no value).
#[derive(Debug, Clone, PartialEq)]
pub struct DispMap {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// A depth map in metres; same layout and 0 = invalid convention as [`DispMap`].
pub type DepthMap = DispMap;

impl DispMap {
    /// An all-invalid (all-zero) map.
    pub fn zeros(width: u32, height: u32) -> DispMap {
        DispMap {
            width,
            height,
            data: vec![0.0; width as usize * height as usize],
        }
    }

    /// Wraps row-major data; the length must be `width · height`. `path` only names the map in the error.
    pub fn new(width: u32, height: u32, data: Vec<f32>, path: &Path) -> IoResult<DispMap> {
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                reason: format!(
                    "map data has {} values, {width}x{height} needs {expected}",
                    data.len()
                ),
            });
        }
        Ok(DispMap {
            width,
            height,
            data,
        })
    }

    /// Value at (x, y). Panics if out of bounds (a programming error, not bad input).
    #[track_caller]
    pub fn get(&self, x: u32, y: u32) -> f32 {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) out of bounds"
        );
        self.data[y as usize * self.width as usize + x as usize]
    }

    /// Sets the value at (x, y). Panics if out of bounds.
    #[track_caller]
    pub fn set(&mut self, x: u32, y: u32, v: f32) {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) out of bounds"
        );
        self.data[y as usize * self.width as usize + x as usize] = v;
    }

    /// Number of valid pixels (finite and > 0).
    pub fn valid_count(&self) -> usize {
        self.data.iter().filter(|&&v| is_valid(v)).count()
    }

    /// Fraction of valid pixels, 0 for an empty map.
    pub fn density(&self) -> f64 {
        if self.data.is_empty() {
            0.0
        } else {
            self.valid_count() as f64 / self.data.len() as f64
        }
    }

    /// (min, max) over valid pixels, `None` when none is valid.
    pub fn valid_range(&self) -> Option<(f32, f32)> {
        let mut it = self.data.iter().copied().filter(|&v| is_valid(v));
        let first = it.next()?;
        Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
    }

    /// Crops to `rect`. `path` only names the map in the error.
    pub fn crop(&self, rect: &CropRect, path: &Path) -> IoResult<DispMap> {
        self.check_data_len(path)?;
        rect.check(self.width, self.height, path)?;
        Ok(DispMap {
            width: rect.width,
            height: rect.height,
            data: crop_plane(&self.data, self.width, rect),
        })
    }

    /// Checks that `data` holds exactly `width · height` values (the fields are public, so a value built by
    /// hand may be inconsistent).
    pub fn check_data_len(&self, path: &Path) -> IoResult<()> {
        let expected = self.width as usize * self.height as usize;
        if self.data.len() == expected {
            Ok(())
        } else {
            Err(IoError::Invalid {
                path: path.to_path_buf(),
                reason: format!(
                    "map data has {} values, {}x{} needs {expected}",
                    self.data.len(),
                    self.width,
                    self.height
                ),
            })
        }
    }

    /// Checks that every value is finite and non-negative; the error names the first bad pixel.
    pub fn validate(&self, path: &Path) -> IoResult<()> {
        validate_values(&self.data, self.width, path)
    }

    /// Checks that the map is `width × height`.
    pub fn expect_size(
        &self,
        width: u32,
        height: u32,
        what: &'static str,
        path: &Path,
    ) -> IoResult<()> {
        if self.width == width && self.height == height {
            Ok(())
        } else {
            Err(IoError::SizeMismatch {
                path: path.to_path_buf(),
                what,
                expected_width: width,
                expected_height: height,
                found_width: self.width,
                found_height: self.height,
            })
        }
    }
}

/// A value counts as valid when it is finite and > 0.
#[inline]
pub fn is_valid(v: f32) -> bool {
    v.is_finite() && v > 0.0
}

/// Rejects NaN, ±inf and negative values; the error names the first bad pixel of the row-major `data`.
pub fn validate_values(data: &[f32], width: u32, path: &Path) -> IoResult<()> {
    for (i, &v) in data.iter().enumerate() {
        let reason = if v.is_nan() {
            "NaN"
        } else if v.is_infinite() {
            "infinite"
        } else if v < 0.0 {
            "negative"
        } else {
            continue;
        };
        let w = width.max(1) as usize;
        return Err(IoError::BadValue {
            path: path.to_path_buf(),
            x: (i % w) as u32,
            y: (i / w) as u32,
            value: v,
            reason,
        });
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------------------------
// KITTI 16-bit PNG
// ---------------------------------------------------------------------------------------------------------------

/// The KITTI devkit's scale: stored u16 = value · 256.
pub const KITTI_PNG_SCALE: f32 = 256.0;

/// Encodes one value as the KITTI u16: `v · 256` rounded to nearest with **ties to even** (numpy's `np.round`;
/// `v · 256` is exact in f32, so there is no second rounding), clamped to 0..=65535; invalid values (≤ 0, NaN,
/// ±inf) → 0.
///
/// Ties to even is what reproduces the project's sample maps bit for bit: their float32 depths hit exact
/// `.5` ties three times in 17,781 pixels, and half-away-from-zero gets those three wrong.
/// A tiny positive value that rounds to 0 becomes invalid, as with the devkit's writer.
#[inline]
pub fn encode_kitti_u16(v: f32) -> u16 {
    if !is_valid(v) {
        return 0;
    }
    let s = (v as f64 * KITTI_PNG_SCALE as f64).round_ties_even();
    s.clamp(0.0, u16::MAX as f64) as u16
}

/// Decodes one KITTI u16: `value / 256`, 0 → 0 (invalid).
#[inline]
pub fn decode_kitti_u16(v: u16) -> f32 {
    v as f32 / KITTI_PNG_SCALE
}

/// Reads a KITTI 16-bit single-channel PNG (disparity in px or depth in m = value / 256; 0 = invalid).
///
/// Anything but a 16-bit grayscale PNG is an error: an 8-bit PNG ([`IoError::BitDepth`]) is almost always a
/// visualisation written by mistake, and a colour PNG ([`IoError::ChannelCount`]) is not a map at all.
pub fn read_kitti_png(path: impl AsRef<Path>) -> IoResult<DispMap> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_kitti_png(&bytes, path)
}

/// [`read_kitti_png`] for a depth map (metres); identical decoding, named for clarity.
pub fn read_kitti_depth_png(path: impl AsRef<Path>) -> IoResult<DepthMap> {
    read_kitti_png(path)
}

/// [`read_kitti_png`] on bytes in memory; `path` only names them in errors.
pub fn decode_kitti_png(bytes: &[u8], path: &Path) -> IoResult<DispMap> {
    let raw = decode_kitti_png_u16(bytes, path)?;
    Ok(DispMap {
        width: raw.0,
        height: raw.1,
        data: raw.2.iter().map(|&v| decode_kitti_u16(v)).collect(),
    })
}

/// Reads the raw u16 values of a KITTI 16-bit PNG: (width, height, row-major values).
pub fn read_kitti_png_u16(path: impl AsRef<Path>) -> IoResult<(u32, u32, Vec<u16>)> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_kitti_png_u16(&bytes, path)
}

fn decode_kitti_png_u16(bytes: &[u8], path: &Path) -> IoResult<(u32, u32, Vec<u16>)> {
    if !bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Err(IoError::CorruptImage {
            path: path.to_path_buf(),
            reason: "not a PNG file (KITTI maps are 16-bit PNG)".into(),
        });
    }
    let img = decode_any(bytes, path)?;
    use ::image::DynamicImage as D;
    match img {
        D::ImageLuma16(b) => Ok((b.width(), b.height(), b.into_raw())),
        D::ImageLuma8(_) => Err(IoError::BitDepth {
            path: path.to_path_buf(),
            found: "8-bit grayscale".into(),
            expected: "16-bit single-channel PNG (KITTI value·256)",
        }),
        other => Err(IoError::ChannelCount {
            path: path.to_path_buf(),
            found: format!("{:?}", other.color()),
            expected: "16-bit single-channel PNG (KITTI value·256)",
        }),
    }
}

/// Encodes a map as a KITTI 16-bit PNG with [`encode_kitti_u16`].
pub fn encode_kitti_png(map: &DispMap, path: &Path) -> IoResult<Vec<u8>> {
    check_len(map, path)?;
    let raw: Vec<u16> = map.data.iter().map(|&v| encode_kitti_u16(v)).collect();
    encode_png_gray16(map.width, map.height, raw, path)
}

/// Writes a map as a KITTI 16-bit PNG, atomically (see [`crate::io::write_atomic`]).
pub fn write_kitti_png(path: impl AsRef<Path>, map: &DispMap) -> IoResult<()> {
    let path = path.as_ref();
    let bytes = encode_kitti_png(map, path)?;
    write_atomic(path, &bytes)
}

/// [`write_kitti_png`] for a depth map (metres).
pub fn write_kitti_depth_png(path: impl AsRef<Path>, map: &DepthMap) -> IoResult<()> {
    write_kitti_png(path, map)
}

/// Writers need a non-empty, consistent map.
fn check_len(map: &DispMap, path: &Path) -> IoResult<()> {
    if map.width == 0 || map.height == 0 {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: format!("cannot write an empty {}x{} map", map.width, map.height),
        });
    }
    map.check_data_len(path)
}

// ---------------------------------------------------------------------------------------------------------------
// PFM
// ---------------------------------------------------------------------------------------------------------------

/// A raw PFM image as stored: values unchanged (inf and NaN kept), rows reordered **top-to-bottom**,
/// channels interleaved (`data[(y * width + x) * channels + c]`).
#[derive(Debug, Clone, PartialEq)]
pub struct PfmImage {
    pub width: u32,
    pub height: u32,
    /// 1 (`Pf`) or 3 (`PF`).
    pub channels: u32,
    /// True when the file was little-endian (negative scale).
    pub little_endian: bool,
    /// |scale| from the header (Middlebury writes 1).
    pub scale: f32,
    pub data: Vec<f32>,
}

impl PfmImage {
    /// Channel `c` as a row-major plane (values unchanged).
    pub fn channel(&self, c: u32) -> Vec<f32> {
        let ch = self.channels as usize;
        self.data
            .iter()
            .skip(c as usize)
            .step_by(ch)
            .copied()
            .collect()
    }
}

/// Reads a PFM file of 1 (`Pf`) or 3 (`PF`) channels, either byte order (scale < 0: little-endian,
/// scale > 0: big-endian), rows stored bottom-to-top. Values are returned unchanged.
pub fn read_pfm_raw(path: impl AsRef<Path>) -> IoResult<PfmImage> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_pfm_raw(&bytes, path)
}

/// [`read_pfm_raw`] on bytes in memory; `path` only names them in errors.
pub fn decode_pfm_raw(bytes: &[u8], path: &Path) -> IoResult<PfmImage> {
    let header_err = |reason: String| IoError::PfmHeader {
        path: path.to_path_buf(),
        reason,
    };
    // Header: magic, width, height, scale, each separated by whitespace; exactly one whitespace byte follows
    // the scale, then the binary data.
    let mut pos = 0usize;
    let mut tokens: Vec<&str> = Vec::with_capacity(4);
    while tokens.len() < 4 {
        while pos < bytes.len() && bytes[pos].is_ascii_whitespace() {
            pos += 1;
        }
        // A '#' comment line is not part of the PFM spec, but some writers emit one; skip it.
        if pos < bytes.len() && bytes[pos] == b'#' && !tokens.is_empty() {
            while pos < bytes.len() && bytes[pos] != b'\n' {
                pos += 1;
            }
            continue;
        }
        let start = pos;
        while pos < bytes.len() && !bytes[pos].is_ascii_whitespace() && pos - start < 64 {
            pos += 1;
        }
        if start == pos {
            return Err(header_err(format!(
                "header ends after {} of 4 fields (magic, width, height, scale)",
                tokens.len()
            )));
        }
        let tok = std::str::from_utf8(&bytes[start..pos])
            .map_err(|_| header_err("header field is not ASCII text".into()))?;
        tokens.push(tok);
        if tokens.len() == 1 && tok != "Pf" && tok != "PF" {
            return Err(header_err(format!(
                "magic is {:?}, expected \"Pf\" (1 channel) or \"PF\" (3 channels)",
                truncate(tok)
            )));
        }
    }
    if pos >= bytes.len() || !bytes[pos].is_ascii_whitespace() {
        return Err(header_err(
            "no whitespace byte after the scale field".into(),
        ));
    }
    pos += 1;
    let channels = if tokens[0] == "PF" { 3u32 } else { 1u32 };
    let dim = |s: &str, name: &str| -> IoResult<u32> {
        let v: u32 = s.parse().map_err(|_| {
            header_err(format!(
                "{name} {:?} is not a positive integer",
                truncate(s)
            ))
        })?;
        if v == 0 {
            return Err(header_err(format!("{name} is 0")));
        }
        Ok(v)
    };
    let width = dim(tokens[1], "width")?;
    let height = dim(tokens[2], "height")?;
    let scale: f32 = tokens[3]
        .parse()
        .map_err(|_| header_err(format!("scale {:?} is not a number", truncate(tokens[3]))))?;
    if !scale.is_finite() || scale == 0.0 {
        return Err(header_err(format!(
            "scale {scale} must be finite and non-zero (its sign gives the byte order)"
        )));
    }
    let little_endian = scale < 0.0;
    // u32 · u32 · 3 · 4 can exceed u64; such a header cannot match any real file.
    let expected = (width as u64)
        .checked_mul(height as u64)
        .and_then(|n| n.checked_mul(channels as u64 * 4))
        .unwrap_or(u64::MAX);
    let count = expected / 4;
    let found = (bytes.len() - pos) as u64;
    if found != expected {
        return Err(IoError::PfmDataLength {
            path: path.to_path_buf(),
            width,
            height,
            channels,
            expected,
            found,
        });
    }
    let body = &bytes[pos..];
    let row_len = width as usize * channels as usize;
    let mut data = vec![0f32; count as usize];
    for (file_row, chunk) in body.chunks_exact(row_len * 4).enumerate() {
        let y = height as usize - 1 - file_row; // stored bottom-to-top
        let dst = &mut data[y * row_len..(y + 1) * row_len];
        for (d, b) in dst.iter_mut().zip(chunk.chunks_exact(4)) {
            let b = [b[0], b[1], b[2], b[3]];
            *d = if little_endian {
                f32::from_le_bytes(b)
            } else {
                f32::from_be_bytes(b)
            };
        }
    }
    Ok(PfmImage {
        width,
        height,
        channels,
        little_endian,
        scale: scale.abs(),
        data,
    })
}

fn truncate(s: &str) -> String {
    s.chars().take(16).collect()
}

/// Reads a PFM disparity map (Middlebury convention) as a [`DispMap`]: ±inf = invalid → 0.
///
/// NaN and negative values are rejected ([`IoError::BadValue`]). A 3-channel file is accepted only when its
/// three channels are identical at every pixel (some tools write gray as `PF`); otherwise it is an
/// [`IoError::ChannelCount`] error — use [`read_pfm_raw`] for colour PFMs.
pub fn read_pfm(path: impl AsRef<Path>) -> IoResult<DispMap> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_pfm(&bytes, path)
}

/// [`read_pfm`] on bytes in memory; `path` only names them in errors.
pub fn decode_pfm(bytes: &[u8], path: &Path) -> IoResult<DispMap> {
    let raw = decode_pfm_raw(bytes, path)?;
    pfm_to_disp(&raw, path)
}

/// Converts a raw PFM to a [`DispMap`] with the rules of [`read_pfm`].
pub fn pfm_to_disp(raw: &PfmImage, path: &Path) -> IoResult<DispMap> {
    let plane = if raw.channels == 1 {
        raw.data.clone()
    } else {
        let ch = raw.channels as usize;
        for (i, px) in raw.data.chunks_exact(ch).enumerate() {
            let same = px.iter().all(|v| v.to_bits() == px[0].to_bits());
            if !same {
                return Err(IoError::ChannelCount {
                    path: path.to_path_buf(),
                    found: format!(
                        "3-channel PFM with differing channels at pixel (x={}, y={})",
                        i % raw.width as usize,
                        i / raw.width as usize
                    ),
                    expected: "1-channel (Pf) PFM, or PF with identical channels",
                });
            }
        }
        raw.channel(0)
    };
    let mut data = plane;
    for v in data.iter_mut() {
        if v.is_infinite() {
            *v = 0.0;
        }
    }
    validate_values(&data, raw.width, path)?;
    Ok(DispMap {
        width: raw.width,
        height: raw.height,
        data,
    })
}

/// Encodes a map as a 1-channel little-endian PFM (`Pf`, scale -1, rows bottom-to-top); invalid values
/// (≤ 0, NaN, ±inf) are written as +inf, the Middlebury no-data marker.
pub fn encode_pfm(map: &DispMap, path: &Path) -> IoResult<Vec<u8>> {
    check_len(map, path)?;
    let header = format!("Pf\n{} {}\n-1\n", map.width, map.height);
    let mut out = Vec::with_capacity(header.len() + map.data.len() * 4);
    out.extend_from_slice(header.as_bytes());
    let w = map.width as usize;
    for row in map.data.chunks_exact(w).rev() {
        for &v in row {
            let v = if is_valid(v) { v } else { f32::INFINITY };
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    Ok(out)
}

/// Writes a map as PFM ([`encode_pfm`]), atomically.
pub fn write_pfm(path: impl AsRef<Path>, map: &DispMap) -> IoResult<()> {
    let path = path.as_ref();
    let bytes = encode_pfm(map, path)?;
    write_atomic(path, &bytes)
}

/// Reads a disparity map by extension: `.pfm` → [`read_pfm`], anything else → [`read_kitti_png`].
pub fn read_disparity(path: impl AsRef<Path>) -> IoResult<DispMap> {
    let path = path.as_ref();
    let is_pfm = path
        .extension()
        .map(|e| e.eq_ignore_ascii_case("pfm"))
        .unwrap_or(false);
    if is_pfm {
        read_pfm(path)
    } else {
        read_kitti_png(path)
    }
}

/// Writes a disparity map by extension: `.pfm` → [`write_pfm`], anything else → [`write_kitti_png`].
pub fn write_disparity(path: impl AsRef<Path>, map: &DispMap) -> IoResult<()> {
    let path = path.as_ref();
    let is_pfm = path
        .extension()
        .map(|e| e.eq_ignore_ascii_case("pfm"))
        .unwrap_or(false);
    if is_pfm {
        write_pfm(path, map)
    } else {
        write_kitti_png(path, map)
    }
}
