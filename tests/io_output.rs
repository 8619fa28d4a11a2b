//! Atomic writes, the input guard, the colour-mapped disparity PNG and PLY point clouds.

use std::path::{Path, PathBuf};

use ccvnorm::io::{
    colorize_disparity, colorized_size, decode_ply, disparity_to_points, encode_ply,
    parse_ply_header, read_kitti_png, read_object_calib, read_ply, read_rgb, write_atomic,
    write_atomic_with, write_disparity_color_png, write_ply, ColorMap, ColorizeOptions, DispMap,
    IoError, OutputGuard, PinholeStereo, PlyFormat, PlyPoint, RgbImage, SCALE_BAR_MIN_HEIGHT,
    SCALE_BAR_WIDTH,
};

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data").join(p)
}

fn entries(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn atomic_write_creates_replaces_and_leaves_no_temp_files() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("out.bin");
    write_atomic(&p, b"first").unwrap();
    write_atomic(&p, b"second, longer").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second, longer");
    assert_eq!(entries(dir.path()), vec!["out.bin"]);
}

#[test]
fn failed_atomic_write_keeps_the_old_file_and_removes_the_temp() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("keep.txt");
    std::fs::write(&p, b"old").unwrap();
    let err = write_atomic_with(&p, |w| {
        w.write_all(b"half of the new")?;
        Err(std::io::Error::other("simulated failure"))
    })
    .unwrap_err();
    assert!(matches!(err, IoError::Write { .. }), "{err}");
    assert!(err.to_string().contains("keep.txt"));
    assert_eq!(std::fs::read(&p).unwrap(), b"old");
    assert_eq!(entries(dir.path()), vec!["keep.txt"]);
    // A destination directory that does not exist.
    let err = write_atomic(dir.path().join("no/such/dir/x.png"), b"x").unwrap_err();
    assert!(matches!(err, IoError::Write { .. }), "{err}");
    // A directory as destination.
    assert!(matches!(
        write_atomic(dir.path(), b"x"),
        Err(IoError::Invalid { .. })
    ));
}

#[test]
fn guard_refuses_to_overwrite_inputs_however_spelled() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("left.png");
    std::fs::write(&input, b"precious").unwrap();
    std::fs::create_dir(dir.path().join("sub")).unwrap();
    let guard = OutputGuard::new([&input]);
    let spelled = dir.path().join("sub/../left.png");
    for p in [input.clone(), spelled] {
        let err = guard.write(&p, b"x").unwrap_err();
        assert!(matches!(err, IoError::WouldOverwriteInput { .. }), "{err}");
    }
    #[cfg(unix)]
    {
        let link = dir.path().join("link.png");
        std::os::unix::fs::symlink(&input, &link).unwrap();
        assert!(matches!(
            guard.check(&link),
            Err(IoError::WouldOverwriteInput { .. })
        ));
        let hard = dir.path().join("hard.png");
        std::fs::hard_link(&input, &hard).unwrap();
        assert!(matches!(
            guard.check(&hard),
            Err(IoError::WouldOverwriteInput { .. })
        ));
    }
    assert_eq!(std::fs::read(&input).unwrap(), b"precious");
    // Other paths are fine.
    guard.write(dir.path().join("disp.png"), b"ok").unwrap();
    assert_eq!(std::fs::read(dir.path().join("disp.png")).unwrap(), b"ok");
    // A protected input that does not exist yet is still protected.
    let mut g2 = OutputGuard::default();
    g2.protect(dir.path().join("future.pfm"));
    assert!(g2.check(dir.path().join("future.pfm")).is_err());
}

#[test]
fn colour_png_dims_invalid_black_and_scale_bar() {
    let map = read_kitti_png(data("kitti/lidar_disp.png")).unwrap();
    let opts = ColorizeOptions::default();
    let img = colorize_disparity(&map, &opts);
    assert_eq!((img.width(), img.height()), (1242 + SCALE_BAR_WIDTH, 375));
    assert_eq!(
        colorized_size(1242, 375, &opts),
        (img.width(), img.height())
    );
    // Invalid pixels are black; valid ones are not.
    for (i, &v) in map.data.iter().enumerate().step_by(97) {
        let (x, y) = ((i % 1242) as u32, (i / 1242) as u32);
        let px = img.get_pixel(x, y).0;
        if v > 0.0 {
            assert_ne!(px, [0, 0, 0]);
        } else {
            assert_eq!(px, [0, 0, 0]);
        }
    }
    // The strip runs from the max colour at the top to the min colour at the bottom.
    let strip_x = 1242 + 10;
    let top = img.get_pixel(strip_x, 10).0;
    let bottom = img.get_pixel(strip_x, 375 - 11).0;
    assert!(top != bottom && top != [0, 0, 0] && bottom != [0, 0, 0]);
    // Tick marks and labels are white pixels right of the strip.
    let white = (1242 + 20..1242 + SCALE_BAR_WIDTH)
        .flat_map(|x| (0..375).map(move |y| (x, y)))
        .filter(|&(x, y)| img.get_pixel(x, y).0 == [255, 255, 255])
        .count();
    assert!(white > 100, "{white}");

    // Written PNG: same dims, readable as RGB.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("disp_color.png");
    write_disparity_color_png(
        &p,
        &map,
        &ColorizeOptions {
            colormap: ColorMap::Viridis,
            ..opts
        },
    )
    .unwrap();
    let back = read_rgb(&p).unwrap();
    assert_eq!((back.width, back.height), (1242 + SCALE_BAR_WIDTH, 375));
}

#[test]
fn colour_png_of_tiny_and_degenerate_maps() {
    let tiny = DispMap::new(2, 2, vec![0.0, 1.0, 2.0, 3.0], Path::new("t")).unwrap();
    let img = colorize_disparity(&tiny, &ColorizeOptions::default());
    assert_eq!(
        (img.width(), img.height()),
        (2 + SCALE_BAR_WIDTH, SCALE_BAR_MIN_HEIGHT)
    );
    let no_bar = ColorizeOptions {
        scale_bar: false,
        ..Default::default()
    };
    let img = colorize_disparity(&tiny, &no_bar);
    assert_eq!((img.width(), img.height()), (2, 2));
    assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
    assert_eq!(img.get_pixel(1, 0).0, ColorMap::Turbo.eval(0.0));
    assert_eq!(img.get_pixel(1, 1).0, ColorMap::Turbo.eval(1.0));
    // Fixed range; all-invalid and constant maps do not panic.
    let fixed = ColorizeOptions {
        range: Some((0.0, 6.0)),
        scale_bar: false,
        ..Default::default()
    };
    assert_eq!(
        colorize_disparity(&tiny, &fixed).get_pixel(1, 1).0,
        ColorMap::Turbo.eval(0.5)
    );
    colorize_disparity(&DispMap::zeros(5, 3), &ColorizeOptions::default());
    colorize_disparity(
        &DispMap::new(1, 1, vec![4.0], Path::new("c")).unwrap(),
        &ColorizeOptions::default(),
    );
    colorize_disparity(&DispMap::zeros(0, 0), &ColorizeOptions::default());
}

fn points() -> Vec<PlyPoint> {
    vec![
        PlyPoint {
            x: 1.5,
            y: -0.25,
            z: 10.0,
            rgb: [255, 0, 7],
        },
        PlyPoint {
            x: -3.125,
            y: 1e-3,
            z: 79.36,
            rgb: [1, 2, 3],
        },
    ]
}

#[test]
fn ply_round_trips_in_both_formats_with_parsable_header() {
    let dir = tempfile::tempdir().unwrap();
    for (fmt, name) in [
        (PlyFormat::Ascii, "ascii"),
        (PlyFormat::BinaryLittleEndian, "binary_little_endian"),
    ] {
        let p = dir.path().join(format!("{name}.ply"));
        write_ply(&p, &points(), fmt).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let h = parse_ply_header(&bytes, &p).unwrap();
        assert_eq!(h.format, fmt);
        assert_eq!(h.vertex_count, 2);
        let props: Vec<(&str, &str)> = h
            .properties
            .iter()
            .map(|(t, n)| (t.as_str(), n.as_str()))
            .collect();
        assert_eq!(
            props,
            vec![
                ("float", "x"),
                ("float", "y"),
                ("float", "z"),
                ("uchar", "red"),
                ("uchar", "green"),
                ("uchar", "blue")
            ]
        );
        let text = String::from_utf8_lossy(&bytes[..h.header_len]).into_owned();
        assert!(
            text.starts_with(&format!("ply\nformat {name} 1.0\n")),
            "{text}"
        );
        assert!(text.ends_with("end_header\n"));
        assert_eq!(read_ply(&p).unwrap(), points());
    }
    // Bad files are PLY errors.
    let p = Path::new("bad.ply");
    assert!(matches!(
        decode_ply(b"not a ply", p),
        Err(IoError::Ply { .. })
    ));
    let mut cut = encode_ply(&points(), PlyFormat::BinaryLittleEndian);
    cut.pop();
    assert!(matches!(decode_ply(&cut, p), Err(IoError::Ply { .. })));
}

#[test]
fn point_cloud_from_disparity_follows_the_pinhole_model() {
    let cam = PinholeStereo {
        fx: 100.0,
        fy: 200.0,
        cx: 1.0,
        cy: 0.0,
        fb: 50.0,
        doffs: 0.0,
    };
    let disp = DispMap::new(
        3,
        2,
        vec![0.0, 10.0, -1.0, f32::NAN, 5.0, 25.0],
        Path::new("d"),
    )
    .unwrap();
    let rgb = RgbImage::new(
        3,
        2,
        (0..18).map(|i| i as f32 / 17.0).collect(),
        Path::new("rgb"),
    )
    .unwrap();
    let pts = disparity_to_points(&disp, Some(&rgb), &cam, Path::new("d")).unwrap();
    assert_eq!(pts.len(), 3);
    // (u=1, v=0, d=10): Z = 5, X = 0, Y = 0.
    assert_eq!((pts[0].x, pts[0].y, pts[0].z), (0.0, 0.0, 5.0));
    assert_eq!(
        pts[0].rgb,
        [
            (1.0f32 / 17.0 * 255.0).round() as u8,
            (7.0f32 / 17.0 * 255.0).round() as u8,
            (13.0f32 / 17.0 * 255.0).round() as u8
        ]
    );
    // (u=1, v=1, d=5): Z = 10, Y = 1·10/200.
    assert_eq!((pts[1].x, pts[1].y, pts[1].z), (0.0, 0.05, 10.0));
    // (u=2, v=1, d=25): Z = 2, X = 1·2/100.
    assert_eq!((pts[2].x, pts[2].z), (0.02, 2.0));
    // Size mismatch between image and map.
    let small = RgbImage::new(1, 1, vec![0.0; 3], Path::new("rgb")).unwrap();
    let err = disparity_to_points(&disp, Some(&small), &cam, Path::new("d.png")).unwrap_err();
    assert!(matches!(err, IoError::SizeMismatch { .. }), "{err}");
    // Without an image: gray.
    let pts = disparity_to_points(&disp, None, &cam, Path::new("d")).unwrap();
    assert_eq!(pts[0].rgb, ccvnorm::io::ply::PLY_DEFAULT_GRAY);
}

#[test]
fn kitti_sample_point_cloud() {
    let calib = read_object_calib(data("kitti/calib.txt")).unwrap();
    let disp = read_kitti_png(data("kitti/lidar_disp.png")).unwrap();
    let left = read_rgb(data("kitti/left.png")).unwrap();
    let cam = PinholeStereo::from_calib(&calib);
    let pts = disparity_to_points(&disp, Some(&left), &cam, Path::new("lidar_disp.png")).unwrap();
    assert_eq!(pts.len(), 17_781);
    assert!(pts.iter().all(|p| p.z > 2.3 && p.z < 80.0));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cloud.ply");
    write_ply(&p, &pts, PlyFormat::BinaryLittleEndian).unwrap();
    assert_eq!(read_ply(&p).unwrap(), pts);
}

#[test]
fn scale_labels_fit_in_six_characters() {
    use ccvnorm::io::colormap::format_scale_label;
    assert_eq!(format_scale_label(4.84), "4.84");
    assert_eq!(format_scale_label(163.09), "163.09");
    assert_eq!(format_scale_label(1234.5), "1234.5");
    assert_eq!(format_scale_label(65535.0), "65535");
    for v in [0.0f32, -12.25, 99999.9, 1e9, -1e12, 3.0e-7] {
        assert!(
            format_scale_label(v).len() <= 6,
            "{v}: {}",
            format_scale_label(v)
        );
    }
}

#[test]
fn inconsistent_hand_built_values_are_errors_not_panics() {
    let p = Path::new("hand-built");
    let disp = DispMap {
        width: 4,
        height: 4,
        data: vec![1.0; 3],
    };
    assert!(matches!(
        disparity_to_points(
            &disp,
            None,
            &PinholeStereo::from_calib(&read_object_calib(data("kitti/calib.txt")).unwrap()),
            p
        ),
        Err(IoError::Invalid { .. })
    ));
    let rect = ccvnorm::io::CropRect {
        x: 0,
        y: 0,
        width: 1,
        height: 1,
    };
    assert!(matches!(disp.crop(&rect, p), Err(IoError::Invalid { .. })));
    let rgb = RgbImage {
        width: 2,
        height: 2,
        data: vec![0.5; 5],
    };
    assert!(matches!(rgb.crop(&rect, p), Err(IoError::Invalid { .. })));
    assert!(matches!(
        ccvnorm::io::encode_rgb_png(&rgb, p),
        Err(IoError::Invalid { .. })
    ));
    colorize_disparity(&disp, &ColorizeOptions::default());
}
