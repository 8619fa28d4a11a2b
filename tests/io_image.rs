//! RGB image reading (spec §9) and crops (spec §11.2).

use std::path::{Path, PathBuf};

use ccvnorm::io::{
    decode_rgb, read_rgb, write_rgb_png, CropRect, IoError, RgbImage, KITTI_2015_CROP,
    KITTI_DEPTH_COMPLETION_CROP,
};

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data").join(p)
}

fn png_bytes<P: image::PixelWithColorType>(img: &image::ImageBuffer<P, Vec<P::Subpixel>>) -> Vec<u8>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut out = Vec::new();
    img.write_with_encoder(image::codecs::png::PngEncoder::new(&mut out))
        .unwrap();
    out
}

#[test]
fn kitti_left_reads_as_planar_unit_floats() {
    let path = data("kitti/left.png");
    let img = read_rgb(&path).unwrap();
    assert_eq!((img.width, img.height), (1242, 375));
    assert_eq!(img.data.len(), 3 * 1242 * 375);
    // Exactly u8 / 255, channel-planar.
    let raw = image::open(&path).unwrap().to_rgb8();
    for &(x, y) in &[(0u32, 0u32), (100, 200), (1241, 374), (617, 3)] {
        let p = raw.get_pixel(x, y).0;
        let q = img.pixel(x, y);
        for c in 0..3 {
            assert_eq!(q[c], p[c] as f32 / 255.0, "pixel ({x}, {y}) channel {c}");
        }
    }
    assert!(img.data.iter().all(|&v| (0.0..=1.0).contains(&v)));
}

#[test]
fn middlebury_left_and_right_read() {
    let l = read_rgb(data("middlebury-motorcycle/left.png")).unwrap();
    let r = read_rgb(data("middlebury-motorcycle/right.png")).unwrap();
    assert_eq!((l.width, l.height), (741, 500));
    assert_eq!((r.width, r.height), (741, 500));
}

#[test]
fn rgba_drops_alpha_and_rgb16_divides_by_65535() {
    let p = Path::new("mem.png");
    let rgba = image::RgbaImage::from_fn(3, 2, |x, y| {
        image::Rgba([x as u8 * 100, y as u8 * 50, 7, 3])
    });
    let img = decode_rgb(&png_bytes(&rgba), p).unwrap();
    assert_eq!(img.pixel(2, 1), [200.0 / 255.0, 50.0 / 255.0, 7.0 / 255.0]);

    let rgb16 = image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_fn(2, 2, |x, y| {
        image::Rgb([65535, (x * 1000 + y) as u16, 0])
    });
    let img = decode_rgb(&png_bytes(&rgb16), p).unwrap();
    assert_eq!(img.pixel(1, 1), [1.0, 1001.0 / 65535.0, 0.0]);
}

#[test]
fn jpeg_is_accepted() {
    let rgb = image::RgbImage::from_pixel(16, 8, image::Rgb([200, 100, 50]));
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95)
        .encode_image(&rgb)
        .unwrap();
    let img = decode_rgb(&bytes, Path::new("x.jpg")).unwrap();
    assert_eq!((img.width, img.height), (16, 8));
    let p = img.pixel(5, 5);
    assert!((p[0] - 200.0 / 255.0).abs() < 0.03 && (p[2] - 50.0 / 255.0).abs() < 0.03);
}

#[test]
fn grayscale_is_rejected_naming_the_file() {
    let gray = image::GrayImage::from_pixel(4, 4, image::Luma([9]));
    let err = decode_rgb(&png_bytes(&gray), Path::new("gray.png")).unwrap_err();
    assert!(matches!(err, IoError::ChannelCount { .. }), "{err}");
    assert!(err.to_string().contains("gray.png"), "{err}");
    assert_eq!(err.path(), Path::new("gray.png"));
}

#[test]
fn truncated_and_garbage_files_are_corrupt_image_errors() {
    let bytes = std::fs::read(data("kitti/left.png")).unwrap();
    let err = decode_rgb(&bytes[..bytes.len() / 2], Path::new("half.png")).unwrap_err();
    assert!(matches!(err, IoError::CorruptImage { .. }), "{err}");
    let err = decode_rgb(b"definitely not an image", Path::new("junk.png")).unwrap_err();
    assert!(matches!(err, IoError::CorruptImage { .. }), "{err}");
    let err = decode_rgb(&[], Path::new("empty.png")).unwrap_err();
    assert!(matches!(err, IoError::CorruptImage { .. }), "{err}");
}

#[test]
fn missing_file_is_a_read_error() {
    let err = read_rgb("/nonexistent/dir/left.png").unwrap_err();
    assert!(matches!(err, IoError::Read { .. }), "{err}");
    assert!(err.to_string().contains("/nonexistent/dir/left.png"));
}

#[test]
fn spec_crops_keep_bottom_rows_and_left_columns() {
    let img = read_rgb(data("kitti/left.png")).unwrap();
    let p = Path::new("left.png");
    let (w, h) = KITTI_2015_CROP;
    let rect = CropRect::bottom_left(img.width, img.height, w, h, p).unwrap();
    assert_eq!(
        rect,
        CropRect {
            x: 0,
            y: 23,
            width: 1216,
            height: 352
        }
    );
    let c = img.crop(&rect, p).unwrap();
    assert_eq!((c.width, c.height), (1216, 352));
    assert_eq!(c.pixel(0, 0), img.pixel(0, 23));
    assert_eq!(c.pixel(1215, 351), img.pixel(1215, 374));
    let (w, h) = KITTI_DEPTH_COMPLETION_CROP;
    let rect = CropRect::bottom_left(img.width, img.height, w, h, p).unwrap();
    assert_eq!(rect.y, 375 - 256);
    // Too large a crop is an error, not a panic.
    let err = CropRect::bottom_left(1000, 300, 1216, 256, p).unwrap_err();
    assert!(matches!(err, IoError::CropOutOfBounds { .. }), "{err}");
    let bad = CropRect {
        x: 100,
        y: 0,
        width: 1200,
        height: 10,
    };
    assert!(matches!(
        img.crop(&bad, p),
        Err(IoError::CropOutOfBounds { .. })
    ));
}

#[test]
fn rgb_png_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.png");
    let data: Vec<f32> = (0..3 * 5 * 4).map(|i| (i % 256) as f32 / 255.0).collect();
    let img = RgbImage::new(5, 4, data, Path::new("mem")).unwrap();
    write_rgb_png(&path, &img).unwrap();
    assert_eq!(read_rgb(&path).unwrap(), img);
    assert!(RgbImage::new(5, 4, vec![0.0; 7], Path::new("mem")).is_err());
}
