//! KITTI 16-bit PNG and PFM disparity / depth maps.

use std::path::{Path, PathBuf};

use ccvnorm::io::{
    decode_kitti_png, decode_pfm, decode_pfm_raw, encode_kitti_png, encode_kitti_u16, encode_pfm,
    read_disparity, read_kitti_depth_png, read_kitti_png, read_kitti_png_u16, read_pfm,
    read_pfm_raw, write_disparity, write_kitti_depth_png, write_kitti_png, write_pfm, CropRect,
    DispMap, IoError,
};
use proptest::prelude::*;

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data").join(p)
}

const MEM: &str = "mem.pfm";

/// A little PFM writer independent of the crate's, for either byte order and channel count.
fn pfm_bytes(w: u32, h: u32, channels: u32, little: bool, rows_top_down: &[f32]) -> Vec<u8> {
    let magic = if channels == 3 { "PF" } else { "Pf" };
    let scale = if little { "-1.0" } else { "1.0" };
    let mut out = format!("{magic}\n{w} {h}\n{scale}\n").into_bytes();
    let row = (w * channels) as usize;
    for r in rows_top_down.chunks(row).rev() {
        for v in r {
            out.extend_from_slice(&if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
    }
    out
}

fn sample_map() -> DispMap {
    // Multiples of 1/256 so the PNG round trip is exact; 0 = invalid; a large value near the u16 top.
    let data = vec![
        0.0,
        1.0 / 256.0,
        12.5,
        41751.0 / 256.0,
        0.0,
        65535.0 / 256.0,
        7.0,
        100.25,
    ];
    DispMap::new(4, 2, data, Path::new("mem")).unwrap()
}

#[test]
fn kitti_png_disparity_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("disp.png");
    let m = sample_map();
    write_kitti_png(&path, &m).unwrap();
    let back = read_kitti_png(&path).unwrap();
    assert_eq!(back, m);
    let (w, h, raw) = read_kitti_png_u16(&path).unwrap();
    assert_eq!((w, h), (4, 2));
    assert_eq!(raw, vec![0, 1, 3200, 41751, 0, 65535, 1792, 25664]);
    // By extension, too.
    let p2 = dir.path().join("again.png");
    write_disparity(&p2, &m).unwrap();
    assert_eq!(read_disparity(&p2).unwrap(), m);
}

#[test]
fn kitti_png_depth_round_trips_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("depth.png");
    let depth = DispMap::new(
        3,
        1,
        vec![603.0 / 256.0, 0.0, 20316.0 / 256.0],
        Path::new("mem"),
    )
    .unwrap();
    write_kitti_depth_png(&path, &depth).unwrap();
    assert_eq!(read_kitti_depth_png(&path).unwrap(), depth);
}

#[test]
fn kitti_png_sample_maps_decode_as_value_over_256() {
    let m = read_kitti_png(data("kitti/lidar_disp.png")).unwrap();
    let (_, _, raw) = read_kitti_png_u16(data("kitti/lidar_disp.png")).unwrap();
    assert_eq!((m.width, m.height), (1242, 375));
    assert_eq!(m.valid_count(), 17_781);
    for (v, r) in m.data.iter().zip(&raw) {
        assert_eq!(*v, *r as f32 / 256.0);
    }
    let (lo, hi) = m.valid_range().unwrap();
    assert!(
        (4.8..4.9).contains(&lo) && (163.0..163.2).contains(&hi),
        "{lo} {hi}"
    );
    let d = read_kitti_depth_png(data("kitti/lidar_depth.png")).unwrap();
    let (lo, hi) = d.valid_range().unwrap();
    assert!(
        (2.35..2.37).contains(&lo) && (79.3..79.4).contains(&hi),
        "{lo} {hi}"
    );
}

#[test]
fn kitti_encoding_rounds_to_nearest_even_clamps_and_zeroes_invalid() {
    assert_eq!(encode_kitti_u16(1.0), 256);
    assert_eq!(encode_kitti_u16(1.0 + 0.4 / 256.0), 256);
    assert_eq!(encode_kitti_u16(1.0 + 0.6 / 256.0), 257);
    // Exact ties go to even (numpy's np.round), which is what reproduces the project's sample.
    assert_eq!(encode_kitti_u16(0.5 / 256.0 + 1.0), 256);
    assert_eq!(encode_kitti_u16(1.5 / 256.0 + 1.0), 258);
    assert_eq!(encode_kitti_u16(1000.0), 65535);
    assert_eq!(encode_kitti_u16(f32::INFINITY), 0);
    assert_eq!(encode_kitti_u16(f32::NAN), 0);
    assert_eq!(encode_kitti_u16(-3.0), 0);
    assert_eq!(encode_kitti_u16(0.0), 0);
    assert_eq!(encode_kitti_u16(0.001), 0); // rounds to 0 = invalid
}

#[test]
fn eight_bit_png_is_rejected_where_16_bit_is_expected() {
    let gray8 = image::GrayImage::from_pixel(4, 4, image::Luma([9]));
    let mut bytes = Vec::new();
    gray8
        .write_with_encoder(image::codecs::png::PngEncoder::new(&mut bytes))
        .unwrap();
    let err = decode_kitti_png(&bytes, Path::new("disp8.png")).unwrap_err();
    assert!(matches!(err, IoError::BitDepth { .. }), "{err}");
    assert!(err.to_string().contains("disp8.png"));
    // A colour PNG (the RGB left image) is a channel error.
    let err = read_kitti_png(data("kitti/left.png")).unwrap_err();
    assert!(matches!(err, IoError::ChannelCount { .. }), "{err}");
}

#[test]
fn truncated_or_non_png_disparity_is_corrupt() {
    let bytes = std::fs::read(data("kitti/lidar_disp.png")).unwrap();
    let err = decode_kitti_png(&bytes[..bytes.len() - 200], Path::new("cut.png")).unwrap_err();
    assert!(matches!(err, IoError::CorruptImage { .. }), "{err}");
    let err = decode_kitti_png(&bytes[..20], Path::new("cut.png")).unwrap_err();
    assert!(matches!(err, IoError::CorruptImage { .. }), "{err}");
    let err = decode_kitti_png(b"Pf\n1 1\n-1\n\0\0\0\0", Path::new("a.png")).unwrap_err();
    assert!(matches!(err, IoError::CorruptImage { .. }), "{err}");
}

#[test]
fn empty_or_inconsistent_maps_are_not_written() {
    let p = Path::new("x.png");
    assert!(matches!(
        encode_kitti_png(&DispMap::zeros(0, 3), p),
        Err(IoError::Invalid { .. })
    ));
    let bad = DispMap {
        width: 3,
        height: 3,
        data: vec![1.0; 4],
    };
    assert!(matches!(
        encode_kitti_png(&bad, p),
        Err(IoError::Invalid { .. })
    ));
    assert!(matches!(encode_pfm(&bad, p), Err(IoError::Invalid { .. })));
}

#[test]
fn pfm_little_and_big_endian_read_with_rows_bottom_to_top() {
    let vals = [1.0f32, 2.0, 3.0, 4.0, 5.5, 6.25];
    for little in [true, false] {
        let bytes = pfm_bytes(3, 2, 1, little, &vals);
        let raw = decode_pfm_raw(&bytes, Path::new(MEM)).unwrap();
        assert_eq!(raw.little_endian, little);
        assert_eq!((raw.width, raw.height, raw.channels), (3, 2, 1));
        assert_eq!(raw.data, vals);
        let m = decode_pfm(&bytes, Path::new(MEM)).unwrap();
        assert_eq!(m.get(0, 0), 1.0);
        assert_eq!(m.get(2, 1), 6.25);
    }
    // The very first stored row is the bottom one.
    let bytes = pfm_bytes(1, 2, 1, true, &[10.0, 20.0]);
    let body = &bytes[bytes.len() - 8..];
    assert_eq!(f32::from_le_bytes(body[0..4].try_into().unwrap()), 20.0);
}

#[test]
fn pfm_three_channel_read() {
    let rgb = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
    let bytes = pfm_bytes(2, 1, 3, false, &rgb);
    let raw = decode_pfm_raw(&bytes, Path::new(MEM)).unwrap();
    assert_eq!(raw.channels, 3);
    assert_eq!(raw.channel(0), vec![1.0, 4.0]);
    assert_eq!(raw.channel(2), vec![3.0, 6.0]);
    // Differing channels cannot be a disparity map ...
    let err = decode_pfm(&bytes, Path::new(MEM)).unwrap_err();
    assert!(matches!(err, IoError::ChannelCount { .. }), "{err}");
    // ... identical ones (gray stored as PF) can.
    let gray = [
        7.0f32,
        7.0,
        7.0,
        f32::INFINITY,
        f32::INFINITY,
        f32::INFINITY,
    ];
    let m = decode_pfm(&pfm_bytes(2, 1, 3, true, &gray), Path::new(MEM)).unwrap();
    assert_eq!(m.data, vec![7.0, 0.0]);
}

#[test]
fn pfm_writer_round_trips_and_writes_inf_for_invalid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("d.pfm");
    let m = DispMap::new(3, 2, vec![0.0, 1.5, 59.91, 7.19, 0.0, 1e-3], Path::new("m")).unwrap();
    write_pfm(&path, &m).unwrap();
    assert_eq!(read_pfm(&path).unwrap(), m);
    let raw = read_pfm_raw(&path).unwrap();
    assert!(raw.little_endian);
    assert_eq!(raw.scale, 1.0);
    assert!(raw.data[0].is_infinite() && raw.data[4].is_infinite());
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.starts_with(b"Pf\n3 2\n-1\n"));
    // NaN or negative in memory is written as inf (invalid), not as a bad value.
    let m2 = DispMap::new(2, 1, vec![f32::NAN, -2.0], Path::new("m")).unwrap();
    write_disparity(dir.path().join("e.pfm"), &m2).unwrap();
    assert_eq!(
        read_disparity(dir.path().join("e.pfm")).unwrap().data,
        vec![0.0, 0.0]
    );
}

#[test]
fn middlebury_pfm_and_png_agree() {
    let pfm = read_pfm(data("middlebury-motorcycle/disp_gt.pfm")).unwrap();
    let png = read_kitti_png(data("middlebury-motorcycle/disp_gt.png")).unwrap();
    assert_eq!((pfm.width, pfm.height), (741, 500));
    assert_eq!((png.width, png.height), (741, 500));
    let invalid = pfm.data.iter().filter(|&&v| v == 0.0).count();
    assert_eq!(invalid, 27_226);
    let (lo, hi) = pfm.valid_range().unwrap();
    assert!(
        (7.18..7.2).contains(&lo) && (59.9..59.92).contains(&hi),
        "{lo} {hi}"
    );
    for (a, b) in pfm.data.iter().zip(&png.data) {
        assert_eq!(encode_kitti_u16(*a) as f32 / 256.0, *b);
    }
    let raw = read_pfm_raw(data("middlebury-motorcycle/disp_gt.pfm")).unwrap();
    assert!(raw.little_endian);
    // Crop helper on maps.
    let c = pfm
        .crop(
            &CropRect {
                x: 10,
                y: 20,
                width: 5,
                height: 4,
            },
            Path::new("gt"),
        )
        .unwrap();
    assert_eq!(c.get(4, 3), pfm.get(14, 23));
}

#[test]
fn pfm_nan_and_negative_values_are_rejected() {
    let bytes = pfm_bytes(2, 2, 1, true, &[1.0, f32::NAN, 2.0, 3.0]);
    let err = decode_pfm(&bytes, Path::new("nan.pfm")).unwrap_err();
    match &err {
        IoError::BadValue { x, y, reason, .. } => {
            assert_eq!((*x, *y, *reason), (1, 0, "NaN"));
        }
        other => panic!("wrong variant: {other}"),
    }
    assert!(err.to_string().contains("nan.pfm"));
    let bytes = pfm_bytes(2, 1, 1, false, &[1.0, -0.5]);
    let err = decode_pfm(&bytes, Path::new("neg.pfm")).unwrap_err();
    assert!(
        matches!(
            err,
            IoError::BadValue {
                reason: "negative",
                ..
            }
        ),
        "{err}"
    );
    // -inf, like +inf, is "no value".
    let bytes = pfm_bytes(2, 1, 1, true, &[f32::NEG_INFINITY, 1.0]);
    assert_eq!(
        decode_pfm(&bytes, Path::new(MEM)).unwrap().data,
        vec![0.0, 1.0]
    );
}

#[test]
fn pfm_bad_headers_are_header_errors() {
    let p = Path::new("bad.pfm");
    let cases: [&[u8]; 9] = [
        b"",
        b"P6\n2 2\n-1\n",
        b"Pf\n",
        b"Pf\n2\n",
        b"Pf\n2 x\n-1\n",
        b"Pf\n0 2\n-1\n",
        b"Pf\n-2 2\n-1\n",
        b"Pf\n2 2\n0\n",
        b"Pf\n2 2\nabc\n",
    ];
    for bytes in cases {
        let err = decode_pfm_raw(bytes, p).unwrap_err();
        assert!(
            matches!(err, IoError::PfmHeader { .. }),
            "{:?}: {err}",
            String::from_utf8_lossy(bytes)
        );
        assert!(err.to_string().contains("bad.pfm"));
    }
    // Scale followed directly by end of file.
    assert!(matches!(
        decode_pfm_raw(b"Pf\n2 2\n-1", p),
        Err(IoError::PfmHeader { .. })
    ));
}

#[test]
fn pfm_truncated_or_overlong_data_is_a_length_error() {
    let full = pfm_bytes(4, 3, 1, true, &[1.0; 12]);
    let err = decode_pfm(&full[..full.len() - 3], Path::new("t.pfm")).unwrap_err();
    match err {
        IoError::PfmDataLength {
            expected, found, ..
        } => assert_eq!((expected, found), (48, 45)),
        other => panic!("wrong variant: {other}"),
    }
    let mut long = full.clone();
    long.extend_from_slice(&[0, 0, 0, 0]);
    assert!(matches!(
        decode_pfm(&long, Path::new("t.pfm")),
        Err(IoError::PfmDataLength { .. })
    ));
    let huge = b"Pf\n100000 100000\n-1\n\0\0\0\0";
    assert!(matches!(
        decode_pfm(huge, Path::new("t.pfm")),
        Err(IoError::PfmDataLength { .. })
    ));
}

proptest! {
    #[test]
    fn pfm_round_trips_any_valid_map(
        w in 1u32..9, h in 1u32..9,
        vals in proptest::collection::vec(prop_oneof![Just(0.0f32), 1e-6f32..1e6], 64)
    ) {
        let n = (w * h) as usize;
        let m = DispMap::new(w, h, vals[..n].to_vec(), Path::new("p")).unwrap();
        let bytes = encode_pfm(&m, Path::new("p")).unwrap();
        prop_assert_eq!(decode_pfm(&bytes, Path::new("p")).unwrap(), m);
    }

    #[test]
    fn kitti_png_round_trips_multiples_of_1_over_256(
        w in 1u32..9, h in 1u32..9,
        raw in proptest::collection::vec(0u16..=65535, 64)
    ) {
        let n = (w * h) as usize;
        let m = DispMap::new(w, h, raw[..n].iter().map(|&v| v as f32 / 256.0).collect(), Path::new("p")).unwrap();
        let bytes = encode_kitti_png(&m, Path::new("p")).unwrap();
        prop_assert_eq!(decode_kitti_png(&bytes, Path::new("p")).unwrap(), m);
    }
}

/// `data/middlebury-aloe` as `tools/make_aloe.py` wrote it and its README states: 641×555, left-referenced
/// ground truth on 94.76 % of pixels, 21.5 … 105.5 px in multiples of 1/8 px (means of four integer
/// full-size disparities, halved), images of the same size.
#[test]
fn aloe_ground_truth_is_what_its_readme_says() {
    let gt = read_kitti_png(data("middlebury-aloe/disp_gt.png")).unwrap();
    assert_eq!((gt.width, gt.height), (641, 555));
    let valid: Vec<f32> = gt.data.iter().copied().filter(|&d| d > 0.0).collect();
    let share = valid.len() as f64 / gt.data.len() as f64;
    assert!((share - 0.9476).abs() < 5e-5, "GT on {share}");
    let (lo, hi) = valid
        .iter()
        .fold((f32::MAX, 0.0f32), |(a, b), &d| (a.min(d), b.max(d)));
    assert_eq!((lo, hi), (21.5, 105.5));
    assert!(valid.iter().all(|d| (d * 8.0).fract() == 0.0));
    for f in ["left.png", "right.png"] {
        let im = ccvnorm::io::read_rgb(data(&format!("middlebury-aloe/{f}"))).unwrap();
        assert_eq!((im.width, im.height), (641, 555), "{f}");
    }
}
