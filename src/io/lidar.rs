//! LiDAR projection into the rectified stereo images (spec §10) and depth ↔ disparity conversion (spec §9).

use glam::{DMat4, DVec4};

use super::calib::StereoCalib;
use super::disparity::{is_valid, DepthMap, DispMap};
use super::velodyne::VeloPoint;

/// Which rectified colour camera to project into.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Camera {
    /// image_2, projection P2.
    Left,
    /// image_3, projection P3.
    Right,
}

/// Options of [`project_depth`]. The defaults reproduce the project sample's `lidar_depth.png` exactly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProjectionOptions {
    /// Keep points whose projective depth w (the third row of P · X_rect, i.e. the depth that is stored)
    /// is greater than this, in metres. Default 0.1. (On the project sample, cutting on the rectified z
    /// instead of w selects the same in-image points: the nearest one is 2.36 m away.)
    pub min_depth: f64,
    /// Also drop points behind the LiDAR (Velodyne x < 0), as monodepth does. Default false, which is how the
    /// project sample was made.
    pub drop_behind_lidar: bool,
}

impl Default for ProjectionOptions {
    fn default() -> Self {
        ProjectionOptions {
            min_depth: 0.1,
            drop_behind_lidar: false,
        }
    }
}

fn mat34_to_dmat4(m: &[[f64; 4]; 3]) -> DMat4 {
    // glam is column-major: each DVec4 is a column.
    DMat4::from_cols(
        DVec4::new(m[0][0], m[1][0], m[2][0], 0.0),
        DVec4::new(m[0][1], m[1][1], m[2][1], 0.0),
        DVec4::new(m[0][2], m[1][2], m[2][2], 0.0),
        DVec4::new(m[0][3], m[1][3], m[2][3], 1.0),
    )
}

fn mat33_to_dmat4(m: &[[f64; 3]; 3]) -> DMat4 {
    DMat4::from_cols(
        DVec4::new(m[0][0], m[1][0], m[2][0], 0.0),
        DVec4::new(m[0][1], m[1][1], m[2][1], 0.0),
        DVec4::new(m[0][2], m[1][2], m[2][2], 0.0),
        DVec4::new(0.0, 0.0, 0.0, 1.0),
    )
}

impl StereoCalib {
    /// R0_rect (padded to 4×4) · Tr_velo_to_cam (extended to 4×4): Velodyne → rectified camera-0 coordinates.
    pub fn velo_to_rect(&self) -> DMat4 {
        mat33_to_dmat4(&self.r0_rect) * mat34_to_dmat4(&self.tr_velo_to_cam)
    }

    /// P2 or P3 as a 4×4 (last row 0 0 0 1).
    pub fn projection(&self, camera: Camera) -> DMat4 {
        match camera {
            Camera::Left => mat34_to_dmat4(&self.p2),
            Camera::Right => mat34_to_dmat4(&self.p3),
        }
    }

    /// P · R0_rect · Tr_velo_to_cam: Velodyne → homogeneous pixel coordinates (u', v', w, 1).
    pub fn velo_to_image(&self, camera: Camera) -> DMat4 {
        self.projection(camera) * self.velo_to_rect()
    }
}

/// Projects a sweep into one rectified image of `width × height` and z-buffers it (spec §10), in f64:
/// `[u', v', w] = P · R0_rect · Tr_velo_to_cam · [x, y, z, 1]`, keep `w > min_depth`, pixel
/// `(round(u'/w), round(v'/w))` (ties to even like numpy, no −1 shift as in monodepth), in-bounds only, the
/// smallest w wins.
///
/// Returns the row-major f64 depth per pixel (metres, 0 = no point).
pub fn project_depth_f64(
    points: &[VeloPoint],
    calib: &StereoCalib,
    camera: Camera,
    width: u32,
    height: u32,
    opts: &ProjectionOptions,
) -> Vec<f64> {
    let m = calib.velo_to_image(camera);
    let mut depth = vec![0f64; width as usize * height as usize];
    for p in points {
        if opts.drop_behind_lidar && p.x < 0.0 {
            continue;
        }
        let q = m * DVec4::new(p.x as f64, p.y as f64, p.z as f64, 1.0);
        let w = q.z;
        if w.is_nan() || w <= opts.min_depth {
            continue;
        }
        let u = (q.x / w).round_ties_even();
        let v = (q.y / w).round_ties_even();
        if !(u >= 0.0 && v >= 0.0 && u < width as f64 && v < height as f64) {
            continue;
        }
        let i = v as usize * width as usize + u as usize;
        if depth[i] == 0.0 || w < depth[i] {
            depth[i] = w;
        }
    }
    depth
}

/// [`project_depth_f64`] as a float32 [`DepthMap`] (metres, 0 = none). Written with
/// [`crate::io::write_kitti_png`] this reproduces the project sample's `lidar_depth.png` bit for bit.
pub fn project_depth(
    points: &[VeloPoint],
    calib: &StereoCalib,
    camera: Camera,
    width: u32,
    height: u32,
    opts: &ProjectionOptions,
) -> DepthMap {
    let d = project_depth_f64(points, calib, camera, width, height, opts);
    DispMap {
        width,
        height,
        data: d.into_iter().map(|v| v as f32).collect(),
    }
}

/// Projects a sweep ([`project_depth`]) and converts the float32 depth map to disparity with `conv`
/// ([`DepthToDisparity::depth_map_to_disp`]). With `FocalBaseline(calib.fb())` this reproduces the
/// project sample's `lidar_disp.png` exactly: `disp = float32(fb / float64(depth_f32))`.
pub fn project_disparity(
    points: &[VeloPoint],
    calib: &StereoCalib,
    camera: Camera,
    width: u32,
    height: u32,
    opts: &ProjectionOptions,
    conv: DepthToDisparity,
) -> DispMap {
    conv.depth_map_to_disp(&project_depth(points, calib, camera, width, height, opts))
}

/// Left and right sparse disparity maps of one sweep (the network's two LiDAR inputs, spec §9).
pub fn project_stereo_disparity(
    points: &[VeloPoint],
    calib: &StereoCalib,
    width: u32,
    height: u32,
    opts: &ProjectionOptions,
    conv: DepthToDisparity,
) -> (DispMap, DispMap) {
    (
        project_disparity(points, calib, Camera::Left, width, height, opts, conv),
        project_disparity(points, calib, Camera::Right, width, height, opts, conv),
    )
}

/// The authors' fixed baseline in metres (spec §9).
pub const AUTHORS_BASELINE_M: f64 = 0.54;

/// The authors' image-width → focal-length table (spec §9, `depth2disp` in the CCVNorm repo).
/// Returns `None` for widths not in the table (the repo skips such frames in training).
///
/// Note that 1226 → 708.2046 is the repo's own guess; the real 2011_09_30 calibration is ≈ 707.0912.
pub fn authors_focal_for_width(width: u32) -> Option<f64> {
    match width {
        1242 => Some(721.5377),
        1241 => Some(718.856),
        1238 => Some(718.3351),
        1226 => Some(708.2046),
        1224 => Some(707.0493),
        _ => None,
    }
}

/// How to turn depth (m) into disparity (px) and back.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DepthToDisparity {
    /// disp = fb / depth with the calibration's true fx · baseline ([`StereoCalib::fb`]); depth = fb / disp.
    FocalBaseline(f64),
    /// The CCVNorm repo's convention: `disp = float32(0.54 · focal) / (depth + 1e-8)` in float32, and
    /// `depth = float32(0.54 · focal) / (disp + 1e-8)` clamped to at most 100 m.
    Authors { focal: f64 },
}

impl DepthToDisparity {
    /// The authors' convention for an image width, if the width is in their table.
    pub fn authors_for_width(width: u32) -> Option<DepthToDisparity> {
        authors_focal_for_width(width).map(|focal| DepthToDisparity::Authors { focal })
    }

    /// The calibrated convention of a [`StereoCalib`].
    pub fn from_calib(calib: &StereoCalib) -> DepthToDisparity {
        DepthToDisparity::FocalBaseline(calib.fb())
    }

    /// focal · baseline in px·m.
    pub fn fb(&self) -> f64 {
        match *self {
            DepthToDisparity::FocalBaseline(fb) => fb,
            DepthToDisparity::Authors { focal } => AUTHORS_BASELINE_M * focal,
        }
    }

    /// Depth (m) → disparity (px); invalid depth (≤ 0 or non-finite) → 0.
    pub fn depth_to_disp(&self, depth: f32) -> f32 {
        if !is_valid(depth) {
            return 0.0;
        }
        match *self {
            DepthToDisparity::FocalBaseline(fb) => (fb / depth as f64) as f32,
            DepthToDisparity::Authors { focal } => {
                ((AUTHORS_BASELINE_M * focal) as f32) / (depth + 1e-8f32)
            }
        }
    }

    /// Disparity (px) → depth (m); invalid disparity (≤ 0 or non-finite) → 0. The authors' convention clamps
    /// to 100 m (spec §9 `disp2depth`).
    pub fn disp_to_depth(&self, disp: f32) -> f32 {
        if !is_valid(disp) {
            return 0.0;
        }
        match *self {
            DepthToDisparity::FocalBaseline(fb) => (fb / disp as f64) as f32,
            DepthToDisparity::Authors { focal } => {
                (((AUTHORS_BASELINE_M * focal) as f32) / (disp + 1e-8f32)).min(100.0)
            }
        }
    }

    /// Converts a whole depth map to disparity.
    pub fn depth_map_to_disp(&self, depth: &DepthMap) -> DispMap {
        DispMap {
            width: depth.width,
            height: depth.height,
            data: depth.data.iter().map(|&z| self.depth_to_disp(z)).collect(),
        }
    }

    /// Converts a whole disparity map to depth.
    pub fn disp_map_to_depth(&self, disp: &DispMap) -> DepthMap {
        DispMap {
            width: disp.width,
            height: disp.height,
            data: disp.data.iter().map(|&d| self.disp_to_depth(d)).collect(),
        }
    }
}

/// What a LiDAR input map on disk holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LidarFormat {
    /// Disparity in px (KITTI stereo convention), used as is.
    Disparity,
    /// Depth in m (KITTI depth-completion `velodyne_raw`), converted with a [`DepthToDisparity`].
    Depth,
}

impl LidarFormat {
    /// The map as disparity (px).
    pub fn to_disparity(self, map: &DispMap, conv: &DepthToDisparity) -> DispMap {
        match self {
            LidarFormat::Disparity => map.clone(),
            LidarFormat::Depth => conv.depth_map_to_disp(map),
        }
    }

    /// The map as depth (m).
    pub fn to_depth(self, map: &DispMap, conv: &DepthToDisparity) -> DepthMap {
        match self {
            LidarFormat::Disparity => conv.disp_map_to_depth(map),
            LidarFormat::Depth => map.clone(),
        }
    }
}

impl std::str::FromStr for LidarFormat {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "disparity" | "disp" => Ok(LidarFormat::Disparity),
            "depth" => Ok(LidarFormat::Depth),
            _ => Err(format!(
                "unknown LiDAR format {s:?} (expected \"disparity\" or \"depth\")"
            )),
        }
    }
}
