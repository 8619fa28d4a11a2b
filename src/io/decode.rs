//! Decoding PNG and JPEG files into `image::DynamicImage`, refusing what the decoders would accept
//! silently: a file cut short (the JPEG decoder fills missing scan data with grey; a PNG cut after
//! its pixel data decodes whole) is an error naming the file. No decoder path depends on unwinding:
//! JPEG goes through `jpeg-decoder`, which uses wrapping arithmetic where a corrupt file could
//! overflow (zune-jpeg 0.5.15, `image`'s JPEG decoder, panics there when overflow checks are on).

use std::io::Cursor;
use std::path::Path;

use ::image::DynamicImage;

use super::error::{IoError, IoResult};

/// The largest image (width · height) the readers decode: 64 Mi pixels, far above any stereo frame the engine
/// can run (KITTI is 0.47 Mpx, Middlebury full size about 6 Mpx), and small enough that a tiny file claiming a
/// huge size cannot make the reader allocate gigabytes.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;

const PNG_SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";

fn corrupt(path: &Path, reason: impl Into<String>) -> IoError {
    IoError::CorruptImage {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

/// Decodes PNG or JPEG bytes (format from the magic bytes), with the error naming `path`.
pub(crate) fn decode_any(bytes: &[u8], path: &Path) -> IoResult<DynamicImage> {
    if bytes.starts_with(PNG_SIGNATURE) {
        decode_png(bytes, path)
    } else if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        decode_jpeg(bytes, path)
    } else {
        Err(corrupt(
            path,
            match ::image::guess_format(bytes) {
                Ok(f) => format!("{f:?} images are not supported (only PNG and JPEG)"),
                Err(_) => "not a PNG or JPEG file (unrecognised signature)".into(),
            },
        ))
    }
}

/// The error of a decoder that failed: the truncation where `complete` finds one (the clearer
/// cause), else the decoder's own message.
fn decoder_error(
    bytes: &[u8],
    path: &Path,
    complete: fn(&[u8]) -> Result<(), String>,
    e: impl std::fmt::Display,
) -> IoError {
    corrupt(path, complete(bytes).err().unwrap_or_else(|| e.to_string()))
}

fn check_size(w: u64, h: u64, path: &Path) -> IoResult<()> {
    if w * h > MAX_IMAGE_PIXELS {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: format!(
                "image is {w}x{h} pixels, more than the {} megapixels this reader accepts",
                MAX_IMAGE_PIXELS >> 20
            ),
        });
    }
    Ok(())
}

fn decode_png(bytes: &[u8], path: &Path) -> IoResult<DynamicImage> {
    let reader =
        || ::image::ImageReader::with_format(Cursor::new(bytes), ::image::ImageFormat::Png);
    // the header's size is checked before decoding (a tiny file may claim 2^16 x 2^16 pixels)
    let err = |e| decoder_error(bytes, path, png_complete, e);
    let (w, h) = reader().into_dimensions().map_err(err)?;
    check_size(w as u64, h as u64, path)?;
    png_complete(bytes).map_err(|r| corrupt(path, r))?;
    reader().decode().map_err(err)
}

fn decode_jpeg(bytes: &[u8], path: &Path) -> IoResult<DynamicImage> {
    use jpeg_decoder::PixelFormat as P;
    let mut d = jpeg_decoder::Decoder::new(Cursor::new(bytes));
    let err = |e| decoder_error(bytes, path, jpeg_complete, e);
    d.read_info().map_err(err)?;
    let info = d
        .info()
        .ok_or_else(|| corrupt(path, "no JPEG frame header"))?;
    let (w, h) = (info.width as u32, info.height as u32);
    // a JPEG of a few hundred bytes can claim 2563x63000 pixels, which the decoder would fill
    check_size(w as u64, h as u64, path)?;
    // the decoder fills a cut scan with grey and reports success
    jpeg_complete(bytes).map_err(|r| corrupt(path, r))?;
    let px = d.decode().map_err(err)?;
    let bad_len = || {
        corrupt(
            path,
            "the decoder returned fewer pixels than the header claims",
        )
    };
    match info.pixel_format {
        P::RGB24 => ::image::RgbImage::from_raw(w, h, px)
            .map(DynamicImage::ImageRgb8)
            .ok_or_else(bad_len),
        P::L8 => ::image::GrayImage::from_raw(w, h, px)
            .map(DynamicImage::ImageLuma8)
            .ok_or_else(bad_len),
        P::L16 => {
            let v: Vec<u16> = px
                .chunks_exact(2)
                .map(|c| u16::from_be_bytes([c[0], c[1]]))
                .collect();
            ::image::ImageBuffer::from_raw(w, h, v)
                .map(DynamicImage::ImageLuma16)
                .ok_or_else(bad_len)
        }
        P::CMYK32 => Err(IoError::ChannelCount {
            path: path.to_path_buf(),
            found: "CMYK JPEG".into(),
            expected: "RGB or RGBA colour image",
        }),
    }
}

/// Walks a PNG's chunks (length, type, data, CRC) up to `IEND`: `Err` says where the file ends early.
/// The decoder checks the contents; this only makes sure nothing was cut off.
pub(crate) fn png_complete(b: &[u8]) -> Result<(), String> {
    let mut i = PNG_SIGNATURE.len();
    loop {
        if i + 8 > b.len() {
            return Err(format!(
                "the file ends after {} bytes, inside a chunk header, without an IEND chunk (truncated)",
                b.len()
            ));
        }
        let len = u32::from_be_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]) as usize;
        let ty = &b[i + 4..i + 8];
        let end = i + 12 + len;
        if end > b.len() {
            return Err(format!(
                "the file ends after {} bytes, inside the {} chunk at byte {i} that needs {} (truncated)",
                b.len(),
                String::from_utf8_lossy(ty),
                end
            ));
        }
        if ty == b"IEND" {
            return Ok(());
        }
        i = end;
    }
}

/// Walks a JPEG's markers and segments, and each scan's entropy-coded data, up to the end-of-image
/// marker: `Err` says where the file ends early (data after `EOI` is allowed, as cameras append some).
pub(crate) fn jpeg_complete(b: &[u8]) -> Result<(), String> {
    let cut = |at: &str| {
        Err(format!(
            "the file ends after {} bytes, {at}, without an end-of-image marker (truncated)",
            b.len()
        ))
    };
    let mut i = 2; // after SOI
    loop {
        if i >= b.len() {
            return cut("between segments");
        }
        if b[i] != 0xFF {
            return Err(format!(
                "expected a JPEG marker at byte {i}, found 0x{:02X}",
                b[i]
            ));
        }
        while i < b.len() && b[i] == 0xFF {
            i += 1; // fill bytes
        }
        let Some(&m) = b.get(i) else {
            return cut("in a marker");
        };
        i += 1;
        match m {
            0xD9 => return Ok(()),
            0x01 | 0xD0..=0xD7 => continue, // TEM, RSTn: no length
            _ => {}
        }
        if i + 2 > b.len() {
            return cut("in a segment length");
        }
        let len = u16::from_be_bytes([b[i], b[i + 1]]) as usize;
        if len < 2 {
            return Err(format!("JPEG segment at byte {i} has length {len}"));
        }
        if i + len > b.len() {
            return cut(&format!("inside the segment 0xFF{m:02X} at byte {}", i - 2));
        }
        i += len;
        if m == 0xDA {
            // entropy-coded data up to the next marker that is not a stuffed 0xFF00 or a restart
            loop {
                let Some(off) = b[i..].iter().position(|&x| x == 0xFF) else {
                    return cut("inside a scan's compressed data");
                };
                i += off;
                match b.get(i + 1) {
                    None => return cut("inside a scan's compressed data"),
                    Some(0x00 | 0xD0..=0xD7) => i += 2,
                    Some(0xFF) => i += 1,
                    Some(_) => break,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png() -> Vec<u8> {
        let img = ::image::RgbImage::from_pixel(7, 5, ::image::Rgb([1, 2, 3]));
        let mut out = Vec::new();
        img.write_with_encoder(::image::codecs::png::PngEncoder::new(&mut out))
            .unwrap();
        out
    }

    #[test]
    fn png_structure_whole_and_cut() {
        let b = png();
        assert_eq!(png_complete(&b), Ok(()));
        for cut in 8..b.len() {
            assert!(png_complete(&b[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn jpeg_structure_whole_cut_and_trailing_data() {
        // SOI, a COM segment, SOS with a stuffed byte, a restart marker, data, EOI
        let mut b = vec![0xFF, 0xD8, 0xFF, 0xFE, 0, 4, b'h', b'i'];
        b.extend([
            0xFF, 0xDA, 0, 2, 1, 2, 0xFF, 0x00, 3, 0xFF, 0xD0, 4, 0xFF, 0xD9,
        ]);
        assert_eq!(jpeg_complete(&b), Ok(()));
        for cut in 2..b.len() {
            assert!(jpeg_complete(&b[..cut]).is_err(), "cut at {cut}");
        }
        let mut t = b.clone();
        t.extend(b"trailer");
        assert_eq!(jpeg_complete(&t), Ok(()));
        // a segment length pointing past the end
        let bad = [0xFF, 0xD8, 0xFF, 0xE0, 0x40, 0, 1, 2];
        assert!(jpeg_complete(&bad).unwrap_err().contains("truncated"));
    }
}
