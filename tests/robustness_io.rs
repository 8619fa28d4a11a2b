//! Bad inputs that the I/O and weights layers own: each one is refused with the exact error variant, and the
//! message names the file. (End-to-end versions of the left/right size mismatch, a LiDAR map of another size,
//! a Velodyne length that is not a multiple of 16, a calibration without P2, a non-safetensors weights file
//! and images under 32x32 are in tests/cli.rs; the engine's 32x32 check also in tests/model.rs.)

#[path = "../fuzz/src/seeds.rs"]
mod seeds;

use std::path::{Path, PathBuf};

use ccvnorm::error::ModelError;
use ccvnorm::io::{
    decode_pfm, parse_object_calib, parse_raw_calib, read_kitti_png, read_object_calib, read_pfm,
    read_raw_calib, read_rgb, DispMap, IoError,
};
use ccvnorm::model::weights::{self, MemorySource, SafetensorsFile, WeightSource};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn data(p: &str) -> PathBuf {
    root().join("data").join(p)
}

#[track_caller]
fn assert_names(e: &IoError, path: &Path) {
    assert_eq!(e.path(), path, "{e}");
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
}

#[track_caller]
fn assert_model_names(e: &ModelError, path: &Path) {
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
}

fn png<P: image::PixelWithColorType>(img: &image::ImageBuffer<P, Vec<P::Subpixel>>) -> Vec<u8>
where
    [P::Subpixel]: image::EncodableLayout,
{
    let mut out = Vec::new();
    img.write_with_encoder(image::codecs::png::PngEncoder::new(&mut out))
        .unwrap();
    out
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn corrupt_image_is_a_corrupt_image_error() {
    let tmp = tempfile::tempdir().unwrap();
    // not an image at all
    let p = write(tmp.path(), "left.png", b"definitely not a PNG or a JPEG");
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::CorruptImage { .. }), "{e}");
    assert_names(&e, &p);
    // a real PNG whose pixel data is damaged (a byte in the middle of IDAT flipped: CRC mismatch)
    let mut bytes = std::fs::read(data("kitti/left.png")).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x55;
    let p = write(tmp.path(), "damaged.png", &bytes);
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::CorruptImage { .. }), "{e}");
    assert_names(&e, &p);
    // a format the engine does not read (BMP signature)
    let p = write(tmp.path(), "left.bmp", b"BM\x3a\0\0\0\0\0\0\0\x36\0\0\0");
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::CorruptImage { .. }), "{e}");
    assert_names(&e, &p);
}

#[test]
fn truncated_image_is_a_corrupt_image_error() {
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(data("kitti/left.png")).unwrap();
    for cut in [8, 33, 1000, bytes.len() / 2, bytes.len() - 13] {
        let p = write(tmp.path(), &format!("left_cut{cut}.png"), &bytes[..cut]);
        let e = read_rgb(&p).unwrap_err();
        assert!(matches!(e, IoError::CorruptImage { .. }), "cut {cut}: {e}");
        assert_names(&e, &p);
    }
    // a truncated 16-bit KITTI map too
    let bytes = std::fs::read(data("kitti/lidar_disp.png")).unwrap();
    let p = write(tmp.path(), "lidar_cut.png", &bytes[..bytes.len() / 3]);
    let e = read_kitti_png(&p).unwrap_err();
    assert!(matches!(e, IoError::CorruptImage { .. }), "{e}");
    assert_names(&e, &p);
}

#[test]
fn image_claiming_a_huge_size_is_refused_before_decoding() {
    // found by fuzzing: 963 bytes of JPEG whose header claims 2563x63000 pixels; decoding it allocated
    // 0.5 GB and the float conversion 2 GB more
    let p = root().join("fuzz/regressions/rgb_image/jpeg_claims_2563x63000.jpg");
    let t = std::time::Instant::now();
    let e = read_rgb(&p).unwrap_err();
    assert!(t.elapsed().as_secs_f64() < 1.0, "took {:?}", t.elapsed());
    assert!(matches!(e, IoError::Invalid { .. }), "{e}");
    assert_names(&e, &p);
    assert!(e.to_string().contains("2563x63000"), "{e}");
    // a PNG header claiming 2^16 x 2^16 (CRCs correct, no pixel data)
    let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
    png.extend_from_slice(&65536u32.to_be_bytes());
    png.extend_from_slice(&65536u32.to_be_bytes());
    png.extend_from_slice(&[8, 2, 0, 0, 0]);
    let crc = crc32(&png[12..]);
    png.extend_from_slice(&crc.to_be_bytes());
    // an empty IDAT chunk: the header is complete, the pixels are missing
    png.extend_from_slice(b"\0\0\0\0IDAT");
    png.extend_from_slice(&crc32(b"IDAT").to_be_bytes());
    let p = Path::new("huge.png");
    let e = ccvnorm::io::decode_rgb(&png, p).unwrap_err();
    assert!(matches!(e, IoError::Invalid { .. }), "{e}");
    assert_names(&e, p);
}

#[test]
fn corrupt_jpeg_found_by_fuzzing_is_a_corrupt_image_error() {
    // found by fuzzing: a corrupt JPEG on which zune-jpeg 0.5.15 overflows an i32 (a panic when overflow
    // checks are on, as in debug builds). The reader's JPEG decoder wraps instead and reports the fault,
    // in every build, without catching a panic.
    let p = root().join("fuzz/regressions/rgb_image/zune_jpeg_i32_mul_overflow.jpg");
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::CorruptImage { .. }), "{e}");
    assert_names(&e, &p);
}

/// The shipped KITTI left image re-encoded as a JPEG (quality 90).
fn kitti_jpeg() -> Vec<u8> {
    let img = image::open(data("kitti/left.png")).unwrap().to_rgb8();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&img)
        .unwrap();
    out
}

#[test]
fn truncated_jpeg_is_a_corrupt_image_error() {
    // the decoder itself fills a cut scan with grey and reports success: the reader must not
    let tmp = tempfile::tempdir().unwrap();
    let bytes = kitti_jpeg();
    let whole = write(tmp.path(), "left.jpg", &bytes);
    let img = read_rgb(&whole).unwrap();
    assert_eq!((img.width, img.height), (1242, 375));
    let n = bytes.len();
    for cut in [3, 20, 200, 30_000, n / 2, n - 100, n - 2, n - 1] {
        let p = write(tmp.path(), &format!("left_cut{cut}.jpg"), &bytes[..cut]);
        let e = read_rgb(&p).unwrap_err();
        assert!(matches!(e, IoError::CorruptImage { .. }), "cut {cut}: {e}");
        assert_names(&e, &p);
        assert!(e.to_string().contains("truncated"), "cut {cut}: {e}");
    }
    // data after the end-of-image marker (some cameras append it) is fine
    let mut t = bytes.clone();
    t.extend_from_slice(b"trailing metadata");
    let p = write(tmp.path(), "trailer.jpg", &t);
    assert_eq!(read_rgb(&p).unwrap(), img);
    // a corrupt frame header (zero height)
    let sof = bytes.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    let mut c = bytes.clone();
    c[sof + 5] = 0;
    c[sof + 6] = 0;
    let p = write(tmp.path(), "zero_height.jpg", &c);
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::CorruptImage { .. }), "{e}");
    assert_names(&e, &p);
}

#[test]
fn png_cut_after_its_pixel_data_is_a_corrupt_image_error() {
    // without IEND (the last 12 bytes) the pixels are all there, but the file is not whole
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(data("kitti/left.png")).unwrap();
    for cut in [bytes.len() - 12, bytes.len() - 1] {
        let p = write(tmp.path(), &format!("left_cut{cut}.png"), &bytes[..cut]);
        let e = read_rgb(&p).unwrap_err();
        assert!(matches!(e, IoError::CorruptImage { .. }), "cut {cut}: {e}");
        assert!(e.to_string().contains("truncated"), "cut {cut}: {e}");
        assert_names(&e, &p);
    }
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[test]
fn grayscale_image_is_a_channel_count_error() {
    let tmp = tempfile::tempdir().unwrap();
    let gray = image::GrayImage::from_fn(40, 36, |x, y| image::Luma([(x * 5 + y) as u8]));
    let p = write(tmp.path(), "gray.png", &png(&gray));
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::ChannelCount { .. }), "{e}");
    assert_names(&e, &p);
    let ga = image::GrayAlphaImage::from_fn(40, 36, |x, _| image::LumaA([x as u8, 255]));
    let p = write(tmp.path(), "gray_alpha.png", &png(&ga));
    let e = read_rgb(&p).unwrap_err();
    assert!(matches!(e, IoError::ChannelCount { .. }), "{e}");
    assert_names(&e, &p);
    // a colour PNG where a one-channel KITTI map is expected
    let rgb =
        image::ImageBuffer::<image::Rgb<u16>, Vec<u16>>::from_pixel(8, 8, image::Rgb([256, 0, 0]));
    let p = write(tmp.path(), "colour_lidar.png", &png(&rgb));
    let e = read_kitti_png(&p).unwrap_err();
    assert!(matches!(e, IoError::ChannelCount { .. }), "{e}");
    assert_names(&e, &p);
}

#[test]
fn eight_bit_png_where_16_bit_is_expected_is_a_bit_depth_error() {
    let tmp = tempfile::tempdir().unwrap();
    // the usual mistake: an 8-bit visualisation of the LiDAR map given as the map
    let map = image::load_from_memory(&std::fs::read(data("kitti/lidar_disp.png")).unwrap())
        .unwrap()
        .to_luma8();
    let p = write(tmp.path(), "lidar_disp_8bit.png", &png(&map));
    let e = read_kitti_png(&p).unwrap_err();
    assert!(matches!(e, IoError::BitDepth { .. }), "{e}");
    assert_names(&e, &p);
    assert!(e.to_string().contains("16-bit"), "{e}");
}

#[test]
fn map_of_another_size_is_a_size_mismatch() {
    // the check the CLI applies to LiDAR maps and ground truth against the left image
    let left = read_rgb(data("kitti/left.png")).unwrap();
    let p = data("middlebury-motorcycle/disp_gt.png");
    let map = read_kitti_png(&p).unwrap();
    let e = map
        .expect_size(left.width, left.height, "LiDAR map vs left image", &p)
        .unwrap_err();
    match &e {
        IoError::SizeMismatch {
            expected_width,
            expected_height,
            found_width,
            found_height,
            ..
        } => assert_eq!(
            (
                *expected_width,
                *expected_height,
                *found_width,
                *found_height
            ),
            (1242, 375, 741, 500)
        ),
        other => panic!("{other}"),
    }
    assert_names(&e, &p);
    assert!(
        e.to_string().contains("1242x375") && e.to_string().contains("741x500"),
        "{e}"
    );
    // the same size passes
    let same = read_kitti_png(data("kitti/lidar_disp.png")).unwrap();
    same.expect_size(left.width, left.height, "LiDAR map vs left image", &p)
        .unwrap();
}

/// A one-channel little-endian PFM of `w x h` (rows given top-down).
fn pfm(w: u32, h: u32, rows_top_down: &[f32]) -> Vec<u8> {
    let mut out = format!("Pf\n{w} {h}\n-1\n").into_bytes();
    for row in rows_top_down.chunks(w as usize).rev() {
        for v in row {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

#[test]
fn nan_or_negative_pfm_value_is_a_bad_value_and_inf_is_invalid() {
    let tmp = tempfile::tempdir().unwrap();
    for (name, v, reason) in [("nan.pfm", f32::NAN, "NaN"), ("neg.pfm", -2.5, "negative")] {
        // bad value at (x=2, y=1) of a 3x2 map
        let p = write(tmp.path(), name, &pfm(3, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, v]));
        let e = read_pfm(&p).unwrap_err();
        match &e {
            IoError::BadValue {
                x, y, reason: r, ..
            } => {
                assert_eq!((*x, *y, *r), (2, 1, reason), "{e}")
            }
            other => panic!("{name}: {other}"),
        }
        assert_names(&e, &p);
    }
    // ±inf is the Middlebury no-data marker: read as 0 (invalid), not an error
    let p = Path::new("inf.pfm");
    let m = decode_pfm(&pfm(2, 1, &[f32::INFINITY, 7.0]), p).unwrap();
    assert_eq!(m.data, vec![0.0, 7.0]);
    let m = decode_pfm(&pfm(2, 1, &[f32::NEG_INFINITY, 7.0]), p).unwrap();
    assert_eq!(m.data, vec![0.0, 7.0]);
}

#[test]
fn non_finite_or_negative_depth_map_is_a_bad_value() {
    // depth maps built in memory (e.g. converted from another format) are validated before use
    let p = Path::new("frames/depth_0001.png");
    for (v, reason) in [
        (f32::NAN, "NaN"),
        (f32::INFINITY, "infinite"),
        (f32::NEG_INFINITY, "infinite"),
        (-0.5, "negative"),
    ] {
        let m = DispMap::new(4, 2, vec![0.0, 1.0, 2.0, 3.0, 4.0, v, 6.0, 7.0], p).unwrap();
        let e = m.validate(p).unwrap_err();
        match &e {
            IoError::BadValue {
                x, y, reason: r, ..
            } => assert_eq!((*x, *y, *r), (1, 1, reason)),
            other => panic!("{other}"),
        }
        assert_names(&e, p);
    }
    DispMap::new(2, 1, vec![0.0, 80.0], p)
        .unwrap()
        .validate(p)
        .unwrap();
}

fn calib_text() -> String {
    std::fs::read_to_string(data("kitti/calib.txt")).unwrap()
}

fn replace_line(text: &str, key: &str, new: &str) -> String {
    text.lines()
        .map(|l| {
            if l.starts_with(&format!("{key}:")) {
                format!("{new}\n")
            } else {
                format!("{l}\n")
            }
        })
        .collect()
}

#[test]
fn calib_missing_matrix_is_calib_missing_naming_the_file_that_lacks_it() {
    let tmp = tempfile::tempdir().unwrap();
    // object format: every required matrix, one at a time
    for (key, named) in [
        ("P3", "P3"),
        ("R0_rect", "R0_rect / R_rect"),
        ("Tr_velo_to_cam", "Tr_velo_to_cam / Tr_velo_cam"),
    ] {
        let p = write(
            tmp.path(),
            &format!("no_{key}.txt"),
            replace_line(&calib_text(), key, "").as_bytes(),
        );
        let e = read_object_calib(&p).unwrap_err();
        match &e {
            IoError::CalibMissing { name, .. } => assert_eq!(name, named),
            other => panic!("{key}: {other}"),
        }
        assert_names(&e, &p);
    }
    // raw pair: a matrix missing from calib_velo_to_cam.txt names that file, not calib_cam_to_cam.txt
    let (cam, velo) = seeds::raw_calib_pair(&calib_text());
    let cp = write(tmp.path(), "calib_cam_to_cam.txt", cam.as_bytes());
    let vp = write(
        tmp.path(),
        "calib_velo_to_cam.txt",
        replace_line(&velo, "T", "").as_bytes(),
    );
    let e = read_raw_calib(&cp, &vp).unwrap_err();
    assert!(
        matches!(&e, IoError::CalibMissing { name, .. } if name == "T"),
        "{e}"
    );
    assert_names(&e, &vp);
    let cp2 = write(
        tmp.path(),
        "cam_no_p3.txt",
        replace_line(&cam, "P_rect_03", "").as_bytes(),
    );
    let vp2 = write(tmp.path(), "velo_ok.txt", velo.as_bytes());
    let e = read_raw_calib(&cp2, &vp2).unwrap_err();
    assert!(
        matches!(&e, IoError::CalibMissing { name, .. } if name == "P_rect_03"),
        "{e}"
    );
    assert_names(&e, &cp2);
}

#[test]
fn calib_malformed_matrix_is_calib_malformed() {
    let p = Path::new("calib/000042.txt");
    let p2 = "P2: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.72854e+02 2.163791e-01 0 0 1 2.745884e-03";
    for (line, needle) in [
        // 11 numbers for a 3x4 matrix
        (p2.replace(" 2.745884e-03", ""), "11 numbers"),
        // 13 numbers
        (format!("{p2} 7"), "13 numbers"),
        // not a number
        (p2.replace("6.095593e+02", "six"), "not a number"),
        // not finite
        (p2.replace("6.095593e+02", "inf"), "not finite"),
        (p2.replace("6.095593e+02", "NaN"), "not finite"),
        // a zero focal length
        (p2.replace("7.215377e+02 0 6", "0 0 6"), "not positive"),
    ] {
        let text = replace_line(&calib_text(), "P2", &line);
        let e = parse_object_calib(&text, p).unwrap_err();
        assert!(
            matches!(&e, IoError::CalibMalformed { name, .. } if name == "P2"),
            "{line}: {e}"
        );
        assert!(e.to_string().contains(needle), "{line}: {e}");
        assert_names(&e, p);
    }
    // P2 and P3 swapped: a negative baseline is a P3 fault
    let t = calib_text();
    let get = |k: &str| {
        t.lines()
            .find(|l| l.starts_with(&format!("{k}:")))
            .unwrap()
            .split_once(':')
            .unwrap()
            .1
            .to_string()
    };
    let swapped = replace_line(
        &replace_line(&t, "P2", &format!("P2:{}", get("P3"))),
        "P3",
        &format!("P3:{}", get("P2")),
    );
    let e = parse_object_calib(&swapped, p).unwrap_err();
    assert!(
        matches!(&e, IoError::CalibMalformed { name, .. } if name == "P3"),
        "{e}"
    );
    assert!(e.to_string().contains("swapped"), "{e}");
    // a malformed raw-pair matrix names its own file
    let (cam, velo) = seeds::raw_calib_pair(&calib_text());
    let vp = Path::new("2011_09_26/calib_velo_to_cam.txt");
    let e = parse_raw_calib(
        &cam,
        Path::new("2011_09_26/calib_cam_to_cam.txt"),
        &replace_line(&velo, "T", "T: 1 2"),
        vp,
    )
    .unwrap_err();
    assert!(
        matches!(&e, IoError::CalibMalformed { name, .. } if name == "T"),
        "{e}"
    );
    assert_names(&e, vp);
}

fn gcnet_weights() -> PathBuf {
    root().join("tests/fixtures/gcnet/weights.safetensors")
}

#[test]
fn truncated_safetensors_is_a_format_error_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(gcnet_weights()).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    // inside the length prefix, inside the JSON header, just after it, half-way through the data, last byte
    for cut in [0, 5, 8 + n / 2, 8 + n + 1, bytes.len() / 2, bytes.len() - 1] {
        let p = write(
            tmp.path(),
            &format!("weights_cut{cut}.safetensors"),
            &bytes[..cut],
        );
        let e = SafetensorsFile::open(&p)
            .err()
            .unwrap_or_else(|| panic!("cut {cut} opened"));
        assert!(matches!(e, ModelError::Format { .. }), "cut {cut}: {e}");
        assert_model_names(&e, &p);
    }
    // the untouched file still opens and validates
    let f = SafetensorsFile::open(&gcnet_weights()).unwrap();
    weights::load(&f, 192).unwrap();
}

/// The GC-Net fixture state_dict in memory, named like a file, to corrupt one tensor at a time.
fn gcnet_in_memory() -> MemorySource {
    let f = SafetensorsFile::open(&gcnet_weights()).unwrap();
    let mut m = MemorySource::new("weights/gcnet_broken.safetensors");
    for n in f.names() {
        let (d, s, b) = f.get(&n).unwrap();
        m.tensors.insert(n, (d, s, b.to_vec()));
    }
    m
}

#[test]
fn wrong_dtype_tensor_is_a_dtype_error() {
    // an f16 tensor of the right shape where f32 is expected
    let mut m = gcnet_in_memory();
    let t = m.tensors.get_mut("layer3d.l25.0.bias").unwrap();
    t.0 = safetensors::Dtype::F16;
    t.2.truncate(t.2.len() / 2);
    let e = weights::load(&m, 192).err().unwrap();
    match &e {
        ModelError::Dtype {
            name,
            actual,
            expected,
            ..
        } => assert_eq!(
            (name.as_str(), actual.as_str(), expected.as_str()),
            ("layer3d.l25.0.bias", "F16", "F32")
        ),
        other => panic!("{other}"),
    }
    assert_model_names(&e, m.origin());
    // an int64 batch counter stored as f32
    let mut m = gcnet_in_memory();
    let t = m
        .tensors
        .get_mut("layer2d.conv1.1.num_batches_tracked")
        .unwrap();
    t.0 = safetensors::Dtype::F32;
    let e = weights::load(&m, 192).err().unwrap();
    assert!(
        matches!(&e, ModelError::Dtype { expected, .. } if expected == "I64"),
        "{e}"
    );
    assert_model_names(&e, m.origin());
}

#[test]
fn missing_tensor_is_a_missing_error() {
    let mut m = gcnet_in_memory();
    m.tensors.remove("layer2d.block1.3.bn2.running_mean");
    let e = weights::load(&m, 192).err().unwrap();
    match &e {
        ModelError::Missing { name, expected, .. } => {
            assert_eq!(name, "layer2d.block1.3.bn2.running_mean");
            assert_eq!(expected.len(), 1);
        }
        other => panic!("{other}"),
    }
    assert_model_names(&e, m.origin());
}

#[test]
fn extra_tensor_is_an_unexpected_error() {
    let mut m = gcnet_in_memory();
    m.insert_f32("layer3d.l21.bn_layer.gamma", &[2], &[1.0, 2.0]);
    m.insert_f32("optimizer.state", &[1], &[0.0]);
    let e = weights::load(&m, 192).err().unwrap();
    match &e {
        // reported in sorted order
        ModelError::Unexpected { name, variant, .. } => {
            assert_eq!(
                (name.as_str(), variant.as_str()),
                ("layer3d.l21.bn_layer.gamma", "gcnet")
            )
        }
        other => panic!("{other}"),
    }
    assert_model_names(&e, m.origin());
}

#[test]
fn misshapen_tensor_is_a_shape_error() {
    let mut m = gcnet_in_memory();
    let (_, s, _) = m.get("layer3d.l23.0.weight").unwrap();
    let mut wrong = s.clone();
    wrong.swap(0, 2); // same element count, transposed
    m.tensors.get_mut("layer3d.l23.0.weight").unwrap().1 = wrong.clone();
    let e = weights::load(&m, 192).err().unwrap();
    match &e {
        ModelError::Shape {
            name,
            actual,
            expected,
            ..
        } => {
            assert_eq!(name, "layer3d.l23.0.weight");
            assert_eq!((actual, expected), (&wrong, &s));
        }
        other => panic!("{other}"),
    }
    assert_model_names(&e, m.origin());
}

#[test]
fn non_finite_weight_is_a_non_finite_error() {
    let mut m = gcnet_in_memory();
    let t = m.tensors.get_mut("layer3d.l37.weight").unwrap();
    t.2[12..16].copy_from_slice(&f32::INFINITY.to_le_bytes());
    let e = weights::load(&m, 192).err().unwrap();
    assert!(
        matches!(&e, ModelError::NonFinite { name, index, .. } if name == "layer3d.l37.weight" && *index == 3),
        "{e}"
    );
    assert_model_names(&e, m.origin());
}

#[test]
fn absurd_or_zero_widths_in_weights_are_a_variant_error() {
    // found by fuzzing from an all-empty state_dict: a shape with a 0 dimension holds no data, so any size
    // in its other dimensions passes the safetensors checks; detection overflowed (`4 * dc`, `c * dc`)
    for (file, needle) in [
        ("detect_maxdisp_overflow.safetensors", "maximum disparity"),
        (
            "expected_width_overflow.safetensors",
            "layer3d.l21.conv3d.weight",
        ),
        ("zero_widths.safetensors", "channel width of 0"),
    ] {
        let p = root().join("fuzz/regressions/safetensors").join(file);
        let f = SafetensorsFile::open(&p).unwrap();
        let e = weights::load(&f, 192)
            .err()
            .unwrap_or_else(|| panic!("{file} loaded"));
        assert!(matches!(e, ModelError::Variant { .. }), "{file}: {e}");
        assert!(e.to_string().contains(needle), "{file}: {e}");
        assert_model_names(&e, &p);
    }
    // GC-Net's maximum disparity comes from the caller; it is bounded too
    let f = SafetensorsFile::open(&gcnet_weights()).unwrap();
    let e = weights::load(&f, usize::MAX - 31).err().unwrap();
    assert!(matches!(e, ModelError::Variant { .. }), "{e}");
}

/// The weights are read into memory when opened: a file truncated (or rewritten) afterwards, while an
/// engine may still be loading from it, changes nothing for the reader (a memory map of it ended the
/// process with SIGBUS on the first touch of a page past the new end).
#[test]
fn weights_file_truncated_after_open_does_not_crash_the_reader() {
    let tmp = tempfile::tempdir().unwrap();
    let src = root().join("tests/fixtures/categorical/weights.safetensors");
    let p = tmp.path().join("w.safetensors");
    std::fs::copy(&src, &p).unwrap();
    let f = SafetensorsFile::open(&p).unwrap();
    let want = std::fs::read(&src).unwrap();
    std::fs::File::options()
        .write(true)
        .open(&p)
        .unwrap()
        .set_len(0)
        .unwrap();
    let mut names = f.names();
    names.sort();
    assert!(names.len() > 50, "{} tensors", names.len());
    for n in &names {
        let (_, _, b) = f.get(n).unwrap();
        // the bytes are the ones the file held when opened
        let at = want
            .windows(b.len().min(64))
            .position(|w| w == &b[..b.len().min(64)]);
        assert!(at.is_some() || b.is_empty(), "{n}: bytes changed");
    }
    // and the whole model still loads from the opened source
    weights::load(&f, 192).unwrap();
}
