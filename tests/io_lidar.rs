//! LiDAR projection (spec §10) against the project sample, and depth ↔ disparity (spec §9).

use std::path::{Path, PathBuf};

use ccvnorm::io::{
    authors_focal_for_width, encode_kitti_png, encode_kitti_u16, project_depth, project_disparity,
    project_stereo_disparity, read_kitti_png_u16, read_object_calib, read_velodyne, Camera,
    DepthToDisparity, DispMap, LidarFormat, ProjectionOptions, StereoCalib, VeloPoint,
};

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data").join(p)
}

fn sample() -> (Vec<VeloPoint>, StereoCalib) {
    (
        read_velodyne(data("kitti/velodyne.bin")).unwrap(),
        read_object_calib(data("kitti/calib.txt")).unwrap(),
    )
}

fn assert_same_u16(ours: &DispMap, reference: &Path) {
    let (w, h, gt) = read_kitti_png_u16(reference).unwrap();
    assert_eq!((ours.width, ours.height), (w, h));
    let enc: Vec<u16> = ours.data.iter().map(|&v| encode_kitti_u16(v)).collect();
    let set_diff = enc
        .iter()
        .zip(&gt)
        .filter(|(a, b)| (**a > 0) != (**b > 0))
        .count();
    let val_diff: Vec<(usize, u16, u16)> = enc
        .iter()
        .zip(&gt)
        .enumerate()
        .filter(|(_, (a, b))| a != b)
        .map(|(i, (a, b))| (i, *a, *b))
        .take(5)
        .collect();
    assert_eq!(set_diff, 0, "pixel sets differ");
    assert!(
        val_diff.is_empty(),
        "values differ (index, ours, reference): {val_diff:?}"
    );
    assert_eq!(gt.iter().filter(|&&v| v > 0).count(), 17_781);
}

#[test]
fn projection_reproduces_lidar_depth_png_exactly() {
    let (pts, calib) = sample();
    let depth = project_depth(
        &pts,
        &calib,
        Camera::Left,
        1242,
        375,
        &ProjectionOptions::default(),
    );
    assert_eq!(depth.valid_count(), 17_781);
    assert_same_u16(&depth, &data("kitti/lidar_depth.png"));
    // And the encoded file is the same PNG content.
    let bytes = encode_kitti_png(&depth, Path::new("depth.png")).unwrap();
    let back = ccvnorm::io::decode_kitti_png(&bytes, Path::new("depth.png")).unwrap();
    assert_same_u16(&back, &data("kitti/lidar_depth.png"));
}

#[test]
fn projection_reproduces_lidar_disp_png_exactly_with_calibrated_fb() {
    let (pts, calib) = sample();
    let conv = DepthToDisparity::from_calib(&calib);
    let disp = project_disparity(
        &pts,
        &calib,
        Camera::Left,
        1242,
        375,
        &ProjectionOptions::default(),
        conv,
    );
    assert_same_u16(&disp, &data("kitti/lidar_disp.png"));
    let (lo, hi) = disp.valid_range().unwrap();
    assert!(
        (4.8..4.9).contains(&lo) && (163.0..163.2).contains(&hi),
        "{lo} {hi}"
    );
}

#[test]
fn the_authors_convention_gives_disparities_1_37_percent_higher() {
    let (pts, calib) = sample();
    let opts = ProjectionOptions::default();
    let fb = project_disparity(
        &pts,
        &calib,
        Camera::Left,
        1242,
        375,
        &opts,
        DepthToDisparity::from_calib(&calib),
    );
    let conv = DepthToDisparity::authors_for_width(1242).unwrap();
    assert!((conv.fb() - 389.63).abs() < 0.01);
    let au = project_disparity(&pts, &calib, Camera::Left, 1242, 375, &opts, conv);
    for (a, b) in au.data.iter().zip(&fb.data) {
        assert_eq!(*a > 0.0, *b > 0.0);
        if *b > 0.0 {
            assert!((a / b - 1.0137).abs() < 1e-3, "{a} {b}");
        }
    }
}

#[test]
fn right_projection_is_shifted_left_by_the_disparity() {
    let (pts, calib) = sample();
    let opts = ProjectionOptions::default();
    let (left, right) = project_stereo_disparity(
        &pts,
        &calib,
        1242,
        375,
        &opts,
        DepthToDisparity::from_calib(&calib),
    );
    assert!(right.valid_count() > 15_000, "{}", right.valid_count());
    // For a point with disparity d at (u, v) in the left image, the right image has a point at about
    // (u − d, v) with nearly the same disparity (P3's t_y, t_z shift things by well under a pixel).
    let mut checked = 0;
    let mut agree = 0;
    for v in 0..375u32 {
        for u in 0..1242u32 {
            let d = left.get(u, v);
            if d <= 0.0 || d > 60.0 {
                continue;
            }
            let ur = (u as f32 - d).round();
            if !(1.0..=1240.0).contains(&ur) {
                continue;
            }
            checked += 1;
            let near = (-1i32..=1).any(|o| {
                let r = right.get((ur as i32 + o) as u32, v);
                r > 0.0 && (r - d).abs() < 0.02 * d
            });
            if near {
                agree += 1;
            }
        }
    }
    assert!(checked > 10_000);
    assert!(agree as f64 > 0.8 * checked as f64, "{agree} of {checked}");
}

#[test]
fn projection_keeps_the_nearest_point_and_drops_out_of_image_points() {
    // Identity-like calibration: camera frame = velodyne frame, f = 100, c = (5, 5), no baseline offset
    // in P2 and a 0.5 m baseline in P3.
    let p = |tx: f64| {
        [
            [100.0, 0.0, 5.0, tx],
            [0.0, 100.0, 5.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ]
    };
    let calib = StereoCalib {
        p2: p(0.0),
        p3: p(-50.0),
        r0_rect: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        tr_velo_to_cam: [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ],
    };
    assert_eq!(calib.baseline(), 0.5);
    assert_eq!(calib.fb(), 50.0);
    let pt = |x, y, z| VeloPoint {
        x,
        y,
        z,
        reflectance: 0.0,
    };
    let pts = [
        pt(0.0, 0.0, 10.0),    // (5, 5), 10 m
        pt(0.0, 0.0, 5.0),     // (5, 5), 5 m: nearer, wins
        pt(0.0, 0.0, 20.0),    // (5, 5), 20 m: farther, loses
        pt(0.02, 0.0, 2.0),    // u = 5 + 1 = 6
        pt(0.0, 0.0, 0.05),    // too near (w <= 0.1)
        pt(0.0, 0.0, -3.0),    // behind
        pt(10.0, 0.0, 1.0),    // far out of the image
        pt(-0.0551, 0.0, 1.0), // u = -0.51 → rounds to -1: out
    ];
    let d = project_depth(
        &pts,
        &calib,
        Camera::Left,
        10,
        10,
        &ProjectionOptions::default(),
    );
    assert_eq!(d.valid_count(), 2);
    assert_eq!(d.get(5, 5), 5.0);
    assert_eq!(d.get(6, 5), 2.0);
    let r = project_depth(
        &pts,
        &calib,
        Camera::Right,
        10,
        10,
        &ProjectionOptions::default(),
    );
    // In the right camera, u = 5 + (100·x − 50)/z: the 5 m point lands at 5 − 10 = −5 (out), the 10 m at 0.
    assert_eq!(r.get(0, 5), 10.0);
    let disp = project_disparity(
        &pts,
        &calib,
        Camera::Left,
        10,
        10,
        &ProjectionOptions::default(),
        DepthToDisparity::from_calib(&calib),
    );
    assert_eq!(disp.get(5, 5), 10.0);
    assert_eq!(disp.get(6, 5), 25.0);
}

#[test]
fn authors_focal_table() {
    assert_eq!(authors_focal_for_width(1242), Some(721.5377));
    assert_eq!(authors_focal_for_width(1241), Some(718.856));
    assert_eq!(authors_focal_for_width(1238), Some(718.3351));
    assert_eq!(authors_focal_for_width(1226), Some(708.2046));
    assert_eq!(authors_focal_for_width(1224), Some(707.0493));
    assert_eq!(authors_focal_for_width(1216), None);
    assert!(DepthToDisparity::authors_for_width(741).is_none());
}

#[test]
fn depth_disparity_conversions() {
    let a = DepthToDisparity::Authors { focal: 721.5377 };
    // float32(0.54 · f) / (depth + 1e-8), all in float32.
    let expected = (0.54f64 * 721.5377) as f32 / (10.0f32 + 1e-8);
    assert_eq!(a.depth_to_disp(10.0), expected);
    assert_eq!(a.depth_to_disp(0.0), 0.0);
    assert_eq!(a.depth_to_disp(f32::NAN), 0.0);
    assert_eq!(a.disp_to_depth(0.0), 0.0);
    assert_eq!(a.disp_to_depth(1.0), 100.0); // 389.6 m clamped to 100
    assert!((a.disp_to_depth(a.depth_to_disp(25.0)) - 25.0).abs() < 1e-5);
    let c = DepthToDisparity::FocalBaseline(384.0);
    assert_eq!(c.depth_to_disp(4.0), 96.0);
    assert_eq!(c.disp_to_depth(1.0), 384.0); // no clamp with the calibrated convention
    let depth = DispMap::new(3, 1, vec![0.0, 4.0, 8.0], Path::new("d")).unwrap();
    let disp = LidarFormat::Depth.to_disparity(&depth, &c);
    assert_eq!(disp.data, vec![0.0, 96.0, 48.0]);
    assert_eq!(LidarFormat::Disparity.to_disparity(&disp, &c), disp);
    assert_eq!(LidarFormat::Disparity.to_depth(&disp, &c), depth);
    assert_eq!(LidarFormat::Depth.to_depth(&depth, &c), depth);
    assert_eq!("depth".parse::<LidarFormat>(), Ok(LidarFormat::Depth));
    assert_eq!(
        "Disparity".parse::<LidarFormat>(),
        Ok(LidarFormat::Disparity)
    );
    assert!("metres".parse::<LidarFormat>().is_err());
}
