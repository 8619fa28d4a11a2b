//! What `infer`, `eval` and `demo` share: crop arguments (the device arguments are in `device.rs`), finding the weights and the sample data,
//! the depth ↔ disparity convention, one loaded stereo frame ([`StereoInput`]) and the outputs of a frame.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use anyhow::{bail, Context, Result};
use ccvnorm::io::{
    self, authors_focal_for_width, disparity_to_points, encode_kitti_png, encode_pfm, encode_ply,
    is_valid, read_rgb, ColorizeOptions, CropRect, DepthMap, DepthToDisparity, DispMap, IoError,
    LidarFormat, OutputGuard, PinholeStereo, PlyFormat, RgbImage, StereoCalib,
};
use ccvnorm::metrics::MAX_EVAL_DEPTH_M;
use ccvnorm::model::weights::{self, SafetensorsFile};
use ccvnorm::model::{Engine, Frame, ModelSpec};
use ccvnorm::resample;

pub use super::device::{print_tune_report, DeviceArgs};

// ---------------------------------------------------------------------------------------------------------------
// Crops
// ---------------------------------------------------------------------------------------------------------------

/// `--crop`: the whole image, or the bottom-left `W×H` window (spec §11.2: bottom rows, leftmost columns).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CropArg {
    /// The whole image (the engine pads to multiples of 32 internally and crops its output back).
    Full,
    /// The bottom-left `width × height` window.
    Size { width: u32, height: u32 },
    /// The demo's default: the bottom `height` rows (fewer when the image is shorter) and the leftmost
    /// multiple-of-32 columns (1216 of KITTI's 1242). Not a `--crop` spelling.
    BottomRows { height: u32 },
}

impl FromStr for CropArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let t = s.trim().to_ascii_lowercase();
        if t == "full" || t == "none" {
            return Ok(CropArg::Full);
        }
        let bad = || format!("bad crop {s:?}: expected WxH (e.g. 1216x256) or \"full\"");
        let (w, h) = t.split_once(['x', '×']).ok_or_else(bad)?;
        let width: u32 = w.trim().parse().map_err(|_| bad())?;
        let height: u32 = h.trim().parse().map_err(|_| bad())?;
        if width == 0 || height == 0 {
            return Err(format!("bad crop {s:?}: width and height must be positive"));
        }
        Ok(CropArg::Size { width, height })
    }
}

impl fmt::Display for CropArg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CropArg::Full => write!(f, "full"),
            CropArg::Size { width, height } => write!(f, "{width}x{height}"),
            CropArg::BottomRows { height } => {
                write!(f, "bottom {height} rows x full width rounded down to 32")
            }
        }
    }
}

impl CropArg {
    /// The window in an image of `width × height` (`None` = the whole image); `path` names the image when
    /// the window does not fit.
    pub fn rect(&self, width: u32, height: u32, path: &Path) -> Result<Option<CropRect>, IoError> {
        match *self {
            CropArg::Full => Ok(None),
            CropArg::Size {
                width: cw,
                height: ch,
            } => CropRect::bottom_left(width, height, cw, ch, path).map(Some),
            CropArg::BottomRows { height: rows } => {
                let cw = (width / 32 * 32).max(width.min(32));
                let ch = rows.min(height);
                CropRect::bottom_left(width, height, cw, ch, path).map(Some)
            }
        }
    }
}

/// One line saying what a crop does.
pub fn describe_crop(rect: Option<&CropRect>, width: u32, height: u32) -> String {
    match rect {
        None => format!("none: the whole {width}x{height} image"),
        Some(r) if r.width == width && r.height == height => {
            format!("{}x{} = the whole image", r.width, r.height)
        }
        Some(r) => format!(
            "bottom-left {}x{} of the {width}x{height} image (columns {}..{}, rows {}..{})",
            r.width,
            r.height,
            r.x,
            r.x + r.width,
            r.y,
            r.y + r.height
        ),
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Files of the crate: weights/ and data/
// ---------------------------------------------------------------------------------------------------------------

/// The shipped full model.
pub const DEFAULT_WEIGHTS: &str = "weights/ccvnorm_full.safetensors";

/// `rel` under the current directory when it exists there, else under the crate's source directory
/// (`CARGO_MANIFEST_DIR`) when it exists there, else `rel` as given (so errors name what was asked for).
pub fn locate(rel: &str) -> PathBuf {
    let here = PathBuf::from(rel);
    if here.exists() {
        return here;
    }
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    if crate_dir.exists() {
        return crate_dir;
    }
    here
}

/// The weights to use: `given`, or the shipped [`DEFAULT_WEIGHTS`] found with [`locate`]. A missing file is a
/// clear error that says where it was looked for and how to make it.
pub fn resolve_weights(given: Option<&Path>) -> Result<PathBuf> {
    match given {
        Some(p) => {
            if !p.exists() {
                bail!(
                    "{}: weights file not found (convert a checkpoint with tools/convert_checkpoint.py; \
                     weights/README.md explains how)",
                    p.display()
                );
            }
            Ok(p.to_path_buf())
        }
        None => {
            let p = locate(DEFAULT_WEIGHTS);
            if !p.exists() {
                let crate_path = Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_WEIGHTS);
                bail!(
                    "{DEFAULT_WEIGHTS}: weights file not found (looked in ./{DEFAULT_WEIGHTS} and {}). \
                     weights/README.md explains how to make it from the authors' checkpoint; or pass \
                     --weights FILE.safetensors",
                    crate_path.display()
                );
            }
            Ok(p)
        }
    }
}

/// The variant and widths of a weights file, from its names and shapes (cheap; no device needed).
pub fn peek_spec(path: &Path) -> Result<ModelSpec> {
    let src = SafetensorsFile::open(path)?;
    Ok(weights::detect(&src, 192)?)
}

/// One line about a model.
pub fn describe_spec(spec: &ModelSpec) -> String {
    format!(
        "{} (2D width {}, 3D widths {}/{}/{}, max disparity {})",
        spec.variant.name(),
        spec.f,
        spec.c1,
        spec.c2,
        spec.c3,
        spec.maxdisp
    )
}

// ---------------------------------------------------------------------------------------------------------------
// Depth <-> disparity
// ---------------------------------------------------------------------------------------------------------------

/// `--lidar-format`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum LidarFormatArg {
    /// Disparity in pixels (KITTI stereo convention, value/256).
    #[default]
    Disparity,
    /// Depth in metres (KITTI depth completion velodyne_raw, value/256).
    Depth,
}

impl From<LidarFormatArg> for LidarFormat {
    fn from(a: LidarFormatArg) -> LidarFormat {
        match a {
            LidarFormatArg::Disparity => LidarFormat::Disparity,
            LidarFormatArg::Depth => LidarFormat::Depth,
        }
    }
}

/// `--focal-convention`: which focal·baseline turns depth into disparity (and back).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FocalConvention {
    /// f·B from the calibration: fx = P2[0][0], B = (P2[0][3] − P3[0][3]) / fx.
    #[default]
    Calib,
    /// The authors' 0.54·f, f from their image-width table (spec §9); the convention the published
    /// weights were trained with.
    Authors,
}

/// The depth ↔ disparity conversion for a frame whose **uncropped** image is `width` wide, and a line
/// describing it. `Ok(None)` when the calibrated convention is asked for and there is no calibration.
pub fn conversion(
    focal: FocalConvention,
    calib: Option<&StereoCalib>,
    width: u32,
) -> Result<Option<(DepthToDisparity, String)>> {
    match focal {
        FocalConvention::Calib => Ok(calib.map(|c| {
            (
                DepthToDisparity::from_calib(c),
                format!(
                    "f*B = {:.2} px*m from the calibration (fx {:.4} px, baseline {:.5} m)",
                    c.fb(),
                    c.focal(),
                    c.baseline()
                ),
            )
        })),
        FocalConvention::Authors => {
            if let Some(f) = authors_focal_for_width(width) {
                Ok(Some((
                    DepthToDisparity::Authors { focal: f },
                    format!(
                        "authors' 0.54*f = {:.2} px*m (f = {f} px from their table for width {width})",
                        0.54 * f
                    ),
                )))
            } else if let Some(c) = calib {
                Ok(Some((
                    DepthToDisparity::Authors { focal: c.focal() },
                    format!(
                        "authors' 0.54*f = {:.2} px*m (width {width} is not in their table; f = fx = {:.4} px \
                         from the calibration)",
                        0.54 * c.focal(),
                        c.focal()
                    ),
                )))
            } else {
                bail!(
                    "--focal-convention authors: image width {width} is not in the authors' width->focal \
                     table (1242, 1241, 1238, 1226, 1224) and no calibration is given (--calib)"
                )
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// One frame
// ---------------------------------------------------------------------------------------------------------------

/// Reads a left/right RGB pair and checks that both have the same size.
pub fn read_pair(left: &Path, right: &Path) -> Result<(RgbImage, RgbImage)> {
    let l = read_rgb(left).context("reading the left image")?;
    let r = read_rgb(right).context("reading the right image")?;
    if (l.width, l.height) != (r.width, r.height) {
        bail!(
            "left and right images differ in size: {} is {}x{} but {} is {}x{}",
            left.display(),
            l.width,
            l.height,
            right.display(),
            r.width,
            r.height
        );
    }
    Ok((l, r))
}

/// A LiDAR map read from `path` (KITTI 16-bit PNG, or PFM by extension) of `format`, as disparity, checked
/// against the image size.
pub fn read_lidar_map(
    path: &Path,
    format: LidarFormat,
    conv: Option<&DepthToDisparity>,
    width: u32,
    height: u32,
) -> Result<DispMap> {
    let map = io::read_disparity(path)?;
    map.expect_size(width, height, "LiDAR map vs left image", path)?;
    match format {
        LidarFormat::Disparity => Ok(map),
        LidarFormat::Depth => {
            let Some(conv) = conv else {
                bail!(
                    "{}: a depth map needs a focal*baseline to become disparity: give --calib FILE, or \
                     --focal-convention authors",
                    path.display()
                );
            };
            Ok(conv.depth_map_to_disp(&map))
        }
    }
}

/// One stereo frame with everything known about it, at its working size (after any crop).
#[derive(Debug, Clone)]
pub struct StereoInput {
    pub left: RgbImage,
    pub right: RgbImage,
    /// Sparse LiDAR disparity (px, 0 = none) in the left and right views; `None` for GC-Net.
    pub left_sd: Option<DispMap>,
    pub right_sd: Option<DispMap>,
    /// The calibration of the uncropped image.
    pub calib: Option<StereoCalib>,
    /// The depth ↔ disparity conversion in use.
    pub conv: Option<DepthToDisparity>,
    /// Ground truth (eval only): disparity in px and/or depth in m, 0 = none.
    pub gt_disp: Option<DispMap>,
    pub gt_depth: Option<DepthMap>,
    /// Where the working window starts in the uncropped image.
    pub offset: (u32, u32),
    /// The left image's path (names the frame in errors).
    pub left_path: PathBuf,
    /// The model runs at this multiple of the working size (`--scale`, in (0, 4]; see
    /// [`ccvnorm::resample`] and [`super::scale::choose_scale`]); its outputs come back at the working size.
    pub scale: f64,
}

impl StereoInput {
    /// The 99th percentile of the left LiDAR map's disparities ([`resample::high_disparity`]), the
    /// value `--scale auto` goes by; `None` without LiDAR or points.
    pub fn lidar_high_disparity(&self) -> Option<f32> {
        self.left_sd
            .as_ref()
            .and_then(|m| resample::high_disparity(&m.data))
    }

    pub fn width(&self) -> u32 {
        self.left.width
    }

    pub fn height(&self) -> u32 {
        self.left.height
    }

    /// Crops everything to `rect` (a window of the current images).
    pub fn crop(mut self, rect: &CropRect) -> Result<StereoInput> {
        let p = self.left_path.clone();
        let p = p.as_path();
        self.left = self.left.crop(rect, p)?;
        self.right = self.right.crop(rect, p)?;
        for m in [
            &mut self.left_sd,
            &mut self.right_sd,
            &mut self.gt_disp,
            &mut self.gt_depth,
        ]
        .into_iter()
        .flatten()
        {
            *m = m.crop(rect, p)?;
        }
        self.offset = (self.offset.0 + rect.x, self.offset.1 + rect.y);
        Ok(self)
    }

    /// The left camera of the working window (principal point shifted by the crop), with the f·B of the
    /// conversion in use; `None` without a calibration.
    pub fn camera(&self) -> Option<PinholeStereo> {
        let c = self.calib.as_ref()?;
        let mut cam = PinholeStereo::from_calib(c);
        cam.cx -= self.offset.0 as f64;
        cam.cy -= self.offset.1 as f64;
        if let Some(conv) = &self.conv {
            cam.fb = conv.fb();
        }
        Some(cam)
    }

    /// Runs the frame through the engine; returns the disparity (px) and its confidence (in [0, 1]; see
    /// [`ccvnorm::confidence`]) at the working size.
    pub fn run_output(&self, engine: &mut Engine) -> Result<(DispMap, Vec<f32>)> {
        let t = self.submit(engine)?;
        self.collect(engine, t)
    }

    /// The size the model runs at: the working size times [`Self::scale`].
    pub fn model_size(&self) -> (u32, u32) {
        resample::scaled_size(self.width(), self.height(), self.scale)
    }

    /// Uploads the frame (resampled to [`Self::model_size`] first where `scale` is not 1) and queues its work
    /// ([`Engine::submit`]); collect it with [`Self::collect`].
    pub fn submit(&self, engine: &mut Engine) -> Result<ccvnorm::model::Ticket> {
        let lidar = engine.spec.variant.uses_lidar();
        if lidar && (self.left_sd.is_none() || self.right_sd.is_none()) {
            bail!(
                "the {} model needs LiDAR for both views",
                engine.spec.variant.name()
            );
        }
        let (w, h) = self.model_size();
        let small = ((w, h) != (self.width(), self.height())).then(|| {
            let l = self.left_sd.as_ref().filter(|_| lidar);
            let r = self.right_sd.as_ref().filter(|_| lidar);
            resample::resize_frame(&self.left, &self.right, l.zip(r), w, h)
        });
        let (left, right, left_sd, right_sd) = match &small {
            Some(s) => (&s.left, &s.right, &s.left_sd, &s.right_sd),
            None => (&self.left, &self.right, &self.left_sd, &self.right_sd),
        };
        let (left_sd, right_sd) = match lidar {
            true => (left_sd.as_ref(), right_sd.as_ref()),
            false => (None, None),
        };
        let frame = Frame {
            width: w,
            height: h,
            left_rgb: &left.data,
            right_rgb: &right.data,
            left_sd: left_sd.map(|m| m.data.as_slice()),
            right_sd: right_sd.map(|m| m.data.as_slice()),
        };
        Ok(engine.submit(&frame)?)
    }

    /// Waits for a frame queued by [`Self::submit`]: its disparity (px of the working size) and
    /// confidence, at the working size (resampled back from [`Self::model_size`] where `scale` is not 1).
    pub fn collect(
        &self,
        engine: &mut Engine,
        t: ccvnorm::model::Ticket,
    ) -> Result<(DispMap, Vec<f32>)> {
        let out = engine.collect_output(t)?;
        let (width, height) = (self.width(), self.height());
        let (data, conf) = resample::grow_output(
            out.disparity,
            out.confidence,
            self.model_size(),
            (width, height),
        );
        Ok((
            DispMap {
                width,
                height,
                data,
            },
            conf,
        ))
    }
}

/// `valid/total (pct)` of a sparse map.
pub fn describe_density(m: &DispMap) -> String {
    format!(
        "{} px valid ({:.2} %)",
        m.valid_count(),
        100.0 * m.density()
    )
}

// ---------------------------------------------------------------------------------------------------------------
// Outputs of one frame
// ---------------------------------------------------------------------------------------------------------------

/// The files `infer` writes, in order.
pub const OUTPUT_NAMES: [&str; 6] = [
    "disparity.png",
    "disparity.pfm",
    "disparity_color.png",
    "confidence.png",
    "depth.png",
    "points.ply",
];

/// Checks that none of the outputs in `dir` would overwrite an input, and that `dir` is usable.
pub fn check_outputs(dir: &Path, guard: &OutputGuard) -> Result<()> {
    if dir.exists() && !dir.is_dir() {
        bail!(
            "{}: output folder is an existing file, not a folder",
            dir.display()
        );
    }
    for n in OUTPUT_NAMES {
        guard.check(dir.join(n))?;
    }
    Ok(())
}

/// (path, description) of each file written, and notes about the files skipped.
pub type Written = (Vec<(PathBuf, String)>, Vec<String>);

/// Encodes every output of a frame in memory, then writes each one atomically (checking the guard again).
/// `conf` (the confidence, when known) becomes `confidence.png`. Returns (path, what) of each file
/// written and notes about the ones skipped.
pub fn write_outputs(
    dir: &Path,
    input: &StereoInput,
    disp: &DispMap,
    conf: Option<&[f32]>,
    guard: &OutputGuard,
) -> Result<Written> {
    let path = |n: &str| dir.join(n);
    let mut files: Vec<(PathBuf, Vec<u8>, String)> = Vec::new();
    let mut notes = Vec::new();
    let p = path("disparity.png");
    files.push((
        p.clone(),
        encode_kitti_png(disp, &p)?,
        "disparity, KITTI 16-bit PNG (px = value/256)".into(),
    ));
    let p = path("disparity.pfm");
    files.push((
        p.clone(),
        encode_pfm(disp, &p)?,
        "disparity, PFM float32 (px)".into(),
    ));
    let p = path("disparity_color.png");
    let opts = ColorizeOptions::default();
    let range = io::colormap::color_range(disp, &opts);
    files.push((
        p.clone(),
        io::colormap::encode_disparity_color_png(disp, &opts, &p)?,
        format!(
            "disparity colour map (turbo, {:.1}..{:.1} px) with scale bar",
            range.0, range.1
        ),
    ));
    if let Some(c) = conf {
        let p = path("confidence.png");
        files.push((
            p.clone(),
            ccvnorm::confidence::encode_png(disp.width, disp.height, c, &p)?,
            "confidence, 16-bit PNG (value/65535: softmax mass within ±2 px of the mode)".into(),
        ));
    }
    match &input.conv {
        Some(conv) => {
            let depth = conv.disp_map_to_depth(disp);
            let p = path("depth.png");
            files.push((
                p.clone(),
                encode_kitti_png(&depth, &p)?,
                format!(
                    "depth, KITTI 16-bit PNG (m = value/256), f*B = {:.2} px*m",
                    conv.fb()
                ),
            ));
        }
        None => notes.push(
            "depth.png skipped: no calibration (give --calib, or --focal-convention authors)"
                .into(),
        ),
    }
    match input.camera() {
        Some(cam) => {
            let p = path("points.ply");
            let pts: Vec<_> = disparity_to_points(disp, Some(&input.left), &cam, &p)?
                .into_iter()
                .filter(|q| q.z.is_finite() && q.z <= MAX_EVAL_DEPTH_M)
                .collect();
            let n = pts.len();
            files.push((
                p,
                encode_ply(&pts, PlyFormat::BinaryLittleEndian),
                format!(
                    "coloured point cloud, {n} points (left camera frame, m, depth <= {MAX_EVAL_DEPTH_M} m)"
                ),
            ));
        }
        None => notes.push("points.ply skipped: no calibration (give --calib)".into()),
    }
    for (p, _, _) in &files {
        guard.check(p)?;
    }
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create the output folder", dir.display()))?;
    let mut written = Vec::new();
    for (p, bytes, what) in files {
        guard.write(&p, &bytes)?;
        written.push((p, what));
    }
    Ok((written, notes))
}

/// (min, max) of the valid values of a map, as text.
pub fn describe_range(m: &DispMap, unit: &str) -> String {
    let (lo, hi) = m
        .data
        .iter()
        .filter(|v| is_valid(**v))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if lo.is_finite() {
        format!("{lo:.2} .. {hi:.2} {unit}")
    } else {
        "no valid value".into()
    }
}
