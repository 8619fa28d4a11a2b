//! PNG encoding of the outputs: 8-bit RGB (colour maps, images) and 16-bit grayscale (KITTI maps).

use std::path::Path;

use ::image::ImageEncoder;

use super::error::{IoError, IoResult};

fn encode_error(path: &Path, e: impl std::fmt::Display) -> IoError {
    IoError::Invalid {
        path: path.to_path_buf(),
        reason: format!("PNG encoding failed: {e}"),
    }
}

/// PNG-encodes interleaved RGB8 data.
pub(crate) fn encode_png_rgb8(
    width: u32,
    height: u32,
    rgb: &[u8],
    path: &Path,
) -> IoResult<Vec<u8>> {
    let mut out = Vec::new();
    ::image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgb, width, height, ::image::ExtendedColorType::Rgb8)
        .map_err(|e| encode_error(path, e))?;
    Ok(out)
}

/// PNG-encodes 16-bit grayscale data (row-major, `width · height` values).
pub(crate) fn encode_png_gray16(
    width: u32,
    height: u32,
    raw: Vec<u16>,
    path: &Path,
) -> IoResult<Vec<u8>> {
    let buf = ::image::ImageBuffer::<::image::Luma<u16>, Vec<u16>>::from_raw(width, height, raw)
        .ok_or_else(|| IoError::Invalid {
            path: path.to_path_buf(),
            reason: "map size does not match its data".into(),
        })?;
    let mut out = Vec::new();
    buf.write_with_encoder(::image::codecs::png::PngEncoder::new(&mut out))
        .map_err(|e| encode_error(path, e))?;
    Ok(out)
}
