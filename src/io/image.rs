//! RGB input images (spec §9): 8-bit (or 16-bit) RGB PNG/JPEG → planar CHW float32 in [0, 1], and the crops of
//! spec §11.2.

use std::path::Path;

use super::decode::decode_any;
pub use super::decode::MAX_IMAGE_PIXELS;
use super::error::{IoError, IoResult};
use super::fs::{read_bytes, write_atomic};
use super::png::encode_png_rgb8;

/// A planar (CHW) RGB image, float32, values in [0, 1].
///
/// `data[c * height * width + y * width + x]` is channel `c` (0 = R, 1 = G, 2 = B) of pixel (x, y).
#[derive(Debug, Clone, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

/// A crop window: columns `x .. x + width`, rows `y .. y + height`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CropRect {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

/// The KITTI Depth Completion crop of spec §11.2: bottom 256 rows, columns 0..1215 (256×1216).
pub const KITTI_DEPTH_COMPLETION_CROP: (u32, u32) = (1216, 256);
/// The KITTI 2015 crop of spec §11.2: bottom 352 rows, columns 0..1215 (352×1216).
pub const KITTI_2015_CROP: (u32, u32) = (1216, 352);

impl CropRect {
    /// The spec §11.2 crop shape: keep the **bottom** `height` rows and the **leftmost** `width` columns of an
    /// image of `image_width × image_height`. `path` only names the file in the error.
    pub fn bottom_left(
        image_width: u32,
        image_height: u32,
        width: u32,
        height: u32,
        path: &Path,
    ) -> IoResult<CropRect> {
        if width > image_width || height > image_height {
            return Err(IoError::CropOutOfBounds {
                path: path.to_path_buf(),
                x: 0,
                y: image_height.saturating_sub(height),
                crop_width: width,
                crop_height: height,
                width: image_width,
                height: image_height,
            });
        }
        Ok(CropRect {
            x: 0,
            y: image_height - height,
            width,
            height,
        })
    }

    /// Checks that the window fits in an image of `width × height`.
    pub fn check(&self, width: u32, height: u32, path: &Path) -> IoResult<()> {
        let fits = (self.x as u64 + self.width as u64) <= width as u64
            && (self.y as u64 + self.height as u64) <= height as u64;
        if fits {
            Ok(())
        } else {
            Err(IoError::CropOutOfBounds {
                path: path.to_path_buf(),
                x: self.x,
                y: self.y,
                crop_width: self.width,
                crop_height: self.height,
                width,
                height,
            })
        }
    }
}

/// Crops one row-major plane of `width` columns.
pub(crate) fn crop_plane<T: Copy>(plane: &[T], width: u32, rect: &CropRect) -> Vec<T> {
    let mut out = Vec::with_capacity(rect.width as usize * rect.height as usize);
    for y in rect.y..rect.y + rect.height {
        let start = y as usize * width as usize + rect.x as usize;
        out.extend_from_slice(&plane[start..start + rect.width as usize]);
    }
    out
}

impl RgbImage {
    /// Wraps planar CHW data; the length must be `3 · width · height`. `path` only names the image in the error.
    pub fn new(width: u32, height: u32, data: Vec<f32>, path: &Path) -> IoResult<RgbImage> {
        let expected = 3 * width as usize * height as usize;
        if data.len() != expected {
            return Err(IoError::Invalid {
                path: path.to_path_buf(),
                reason: format!(
                    "RGB data has {} values, {width}x{height}x3 needs {expected}",
                    data.len()
                ),
            });
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }

    /// Checks that `data` holds exactly `3 · width · height` values (the fields are public, so a value built
    /// by hand may be inconsistent).
    pub fn check_len(&self, path: &Path) -> IoResult<()> {
        let expected = 3 * self.width as usize * self.height as usize;
        if self.data.len() == expected {
            Ok(())
        } else {
            Err(IoError::Invalid {
                path: path.to_path_buf(),
                reason: format!(
                    "RGB data has {} values, {}x{}x3 needs {expected}",
                    self.data.len(),
                    self.width,
                    self.height
                ),
            })
        }
    }

    /// Number of pixels per channel plane.
    pub fn plane_len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Channel plane `c` (0 = R, 1 = G, 2 = B), row-major.
    pub fn plane(&self, c: usize) -> &[f32] {
        let n = self.plane_len();
        &self.data[c * n..(c + 1) * n]
    }

    /// The (R, G, B) values of pixel (x, y). Panics if out of bounds (a programming error, not bad input).
    #[track_caller]
    pub fn pixel(&self, x: u32, y: u32) -> [f32; 3] {
        assert!(
            x < self.width && y < self.height,
            "pixel ({x}, {y}) out of bounds"
        );
        let n = self.plane_len();
        let i = y as usize * self.width as usize + x as usize;
        [self.data[i], self.data[n + i], self.data[2 * n + i]]
    }

    /// Crops to `rect`. `path` only names the image in the error.
    pub fn crop(&self, rect: &CropRect, path: &Path) -> IoResult<RgbImage> {
        self.check_len(path)?;
        rect.check(self.width, self.height, path)?;
        let mut data = Vec::with_capacity(3 * rect.width as usize * rect.height as usize);
        for c in 0..3 {
            data.extend(crop_plane(self.plane(c), self.width, rect));
        }
        Ok(RgbImage {
            width: rect.width,
            height: rect.height,
            data,
        })
    }

    /// Interleaved 8-bit RGB (`round(v · 255)`, clamped), e.g. for writing a PNG or colouring a point cloud.
    pub fn to_rgb8(&self) -> Vec<u8> {
        let n = self.plane_len();
        let mut out = Vec::with_capacity(3 * n);
        for i in 0..n {
            for c in 0..3 {
                out.push(unit_to_u8(self.data.get(c * n + i).copied().unwrap_or(0.0)));
            }
        }
        out
    }
}

/// `round(v · 255)` clamped to 0..=255; NaN → 0.
pub(crate) fn unit_to_u8(v: f32) -> u8 {
    let s = (v * 255.0).round();
    if s.is_nan() {
        0
    } else {
        s.clamp(0.0, 255.0) as u8
    }
}

/// Reads an RGB PNG or JPEG as planar float32 in [0, 1] (spec §9).
///
/// - 8-bit RGB/RGBA: value / 255 (exactly the repo's `float / 255`); alpha is dropped.
/// - 16-bit RGB/RGBA PNG: value / 65535.
/// - Grayscale (with or without alpha) and float images are rejected with [`IoError::ChannelCount`] /
///   [`IoError::BitDepth`]: the network was trained on colour, and silently replicating gray would hide a wrong
///   file.
pub fn read_rgb(path: impl AsRef<Path>) -> IoResult<RgbImage> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_rgb(&bytes, path)
}

/// [`read_rgb`] on bytes already in memory; `path` only names them in errors.
pub fn decode_rgb(bytes: &[u8], path: &Path) -> IoResult<RgbImage> {
    let img = decode_any(bytes, path)?;
    use ::image::DynamicImage as D;
    let (w, h) = (img.width(), img.height());
    let n = w as usize * h as usize;
    let mut data = vec![0f32; 3 * n];
    match &img {
        D::ImageRgb8(b) => fill_planar(&mut data, b.as_raw(), 3, n, 255.0),
        D::ImageRgba8(b) => fill_planar(&mut data, b.as_raw(), 4, n, 255.0),
        D::ImageRgb16(b) => fill_planar(&mut data, b.as_raw(), 3, n, 65535.0),
        D::ImageRgba16(b) => fill_planar(&mut data, b.as_raw(), 4, n, 65535.0),
        D::ImageLuma8(_) | D::ImageLumaA8(_) | D::ImageLuma16(_) | D::ImageLumaA16(_) => {
            return Err(IoError::ChannelCount {
                path: path.to_path_buf(),
                found: format!("{:?} (grayscale)", img.color()),
                expected: "RGB or RGBA colour image",
            })
        }
        other => {
            return Err(IoError::BitDepth {
                path: path.to_path_buf(),
                found: format!("{:?}", other.color()),
                expected: "8- or 16-bit RGB/RGBA",
            })
        }
    }
    Ok(RgbImage {
        width: w,
        height: h,
        data,
    })
}

fn fill_planar<T: Copy + Into<f32>>(out: &mut [f32], src: &[T], stride: usize, n: usize, div: f32) {
    for i in 0..n {
        for c in 0..3 {
            out[c * n + i] = src[i * stride + c].into() / div;
        }
    }
}

/// Encodes an [`RgbImage`] as an 8-bit RGB PNG (`round(v · 255)`).
pub fn encode_rgb_png(img: &RgbImage, path: &Path) -> IoResult<Vec<u8>> {
    img.check_len(path)?;
    encode_png_rgb8(img.width, img.height, &img.to_rgb8(), path)
}

/// Writes an [`RgbImage`] as an 8-bit RGB PNG, atomically.
pub fn write_rgb_png(path: impl AsRef<Path>, img: &RgbImage) -> IoResult<()> {
    let path = path.as_ref();
    let bytes = encode_rgb_png(img, path)?;
    write_atomic(path, &bytes)
}
