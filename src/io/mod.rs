//! Readers and writers for stereo, LiDAR and calibration files.
//!
//! - [`image`]: RGB PNG/JPEG → planar float [0, 1] ([`RgbImage`]), crops (spec §9, §11.2).
//! - [`disparity`]: KITTI 16-bit PNG and PFM disparity/depth maps ([`DispMap`], 0 = invalid).
//! - [`velodyne`]: KITTI `.bin` sweeps.
//! - [`calib`]: KITTI object and raw calibration → [`StereoCalib`].
//! - [`lidar`]: projection of a sweep into the rectified images, depth ↔ disparity (spec §9, §10).
//! - [`fs`]: reading files, the one atomic (fsynced) write, the guard against overwriting an input.
//! - [`colormap`]: colour-mapped disparity PNG with scale bar; [`ply`]: PLY point clouds.
//!
//! Imports point down this list's order: `error` < `fs` < `png`, `decode` < `image` < `disparity` <
//! `velodyne`, `calib` < `lidar`, `colormap`, `ply`.
//!
//! Every fallible function returns [`IoError`], which names the file and the fault.

pub mod calib;
pub mod colormap;
mod decode;
pub mod disparity;
pub mod error;
pub mod fs;
pub mod image;
pub mod lidar;
pub mod ply;
mod png;
pub mod velodyne;

pub use self::calib::{
    load_calib, parse_object_calib, parse_raw_calib, read_object_calib, read_raw_calib, StereoCalib,
};
pub use self::colormap::{
    colorize_disparity, colorized_size, write_disparity_color_png, ColorMap, ColorizeOptions,
    SCALE_BAR_MIN_HEIGHT, SCALE_BAR_WIDTH,
};
pub use self::disparity::{
    decode_kitti_png, decode_kitti_u16, decode_pfm, decode_pfm_raw, encode_kitti_png,
    encode_kitti_u16, encode_pfm, is_valid, pfm_to_disp, read_disparity, read_kitti_depth_png,
    read_kitti_png, read_kitti_png_u16, read_pfm, read_pfm_raw, validate_values, write_disparity,
    write_kitti_depth_png, write_kitti_png, write_pfm, DepthMap, DispMap, PfmImage,
};
pub use self::error::{IoError, IoResult};
pub use self::fs::{write_atomic, write_atomic_with, OutputGuard};
pub use self::image::{
    decode_rgb, encode_rgb_png, read_rgb, write_rgb_png, CropRect, RgbImage, KITTI_2015_CROP,
    KITTI_DEPTH_COMPLETION_CROP,
};
pub use self::lidar::{
    authors_focal_for_width, project_depth, project_depth_f64, project_disparity,
    project_stereo_disparity, Camera, DepthToDisparity, LidarFormat, ProjectionOptions,
    AUTHORS_BASELINE_M,
};
pub use self::ply::{
    decode_ply, disparity_to_points, encode_ply, parse_ply_header, read_ply, write_ply,
    PinholeStereo, PlyFormat, PlyHeader, PlyPoint,
};
pub use self::velodyne::{decode_velodyne, encode_velodyne, read_velodyne, VeloPoint};
