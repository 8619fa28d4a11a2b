//! Loading one frame of a data-set layout ([`super::layout`]) for `ccvnorm eval`: images, calibration and
//! depth <-> disparity conversion, ground truth, and the input LiDAR with the held-out area removed
//! (`--holdout`), the input pixels excluded from scoring and the input thinned (`--input-fraction`).

use anyhow::{bail, Result};
use ccvnorm::holdout::{exclude_input_pixels, simulate_sensor, thin, HoldOut, SensorParams};
use ccvnorm::io::{
    self, Camera, DepthToDisparity, DispMap, LidarFormat, ProjectionOptions, StereoCalib,
};

use super::common::{conversion, read_lidar_map, read_pair, FocalConvention, StereoInput};
use super::layout::{FrameFiles, LidarFiles};

/// How frames are loaded.
#[derive(Clone, Copy, Debug)]
pub struct LoadOptions {
    pub uses_lidar: bool,
    /// What the LiDAR maps hold (KITTI layouts; velodyne_raw is depth).
    pub lidar_format: LidarFormat,
    pub focal: FocalConvention,
    /// The area held out of the LiDAR input and scored.
    pub holdout: HoldOut,
    /// Also score ground-truth pixels that have an input LiDAR point (the authors' protocol); by default
    /// they are not scored.
    pub score_input_pixels: bool,
    /// The fraction of the input LiDAR kept (1 = all; see [`ccvnorm::holdout::thin`]).
    pub input_fraction: f64,
}

/// Loads one frame at full size (no crop), with its LiDAR as disparity and its ground truth.
/// Also returns a line describing the depth ↔ disparity conversion in use, when there is one.
pub fn load(f: &FrameFiles, opts: &LoadOptions) -> Result<(StereoInput, Option<String>)> {
    let (left, right) = read_pair(&f.left, &f.right)?;
    let (w, h) = (left.width, left.height);
    let calib = f.calib.as_ref().map(|c| c.load()).transpose()?;
    // The calibrated f*B when there is a calibration, else (or when asked) the authors' width table.
    let conv = match conversion(opts.focal, calib.as_ref(), w)? {
        Some(c) => Some(c),
        None => conversion(FocalConvention::Authors, None, w)
            .ok()
            .flatten()
            .map(|(c, what)| (c, format!("{what}; no calibration found"))),
    };
    let (conv, conv_what) = match conv {
        Some((c, what)) => (Some(c), Some(what)),
        None => (None, None),
    };
    let gt_disp = match &f.gt_disp {
        Some(p) => {
            let m = io::read_disparity(p)?;
            m.expect_size(w, h, "ground truth vs left image", p)?;
            Some(m)
        }
        None => None,
    };
    let gt_depth = match &f.gt_depth {
        Some(p) => {
            let m = io::read_kitti_depth_png(p)?;
            m.expect_size(w, h, "ground truth vs left image", p)?;
            Some(m)
        }
        None => None,
    };
    if gt_depth.is_some() && conv.is_none() {
        bail!(
            "{}: no calibration found and width {w} is not in the authors' focal table, so the depth ground \
             truth cannot be compared (give --calib)",
            f.left.display()
        );
    }
    let mut gt_disp = gt_disp;
    let lidar = load_lidar(f, opts, calib.as_ref(), conv, &mut gt_disp, w, h)?;
    let ho = opts.holdout;
    if let Some(g) = gt_disp.as_mut() {
        *g = ho.restrict(g);
        if !opts.score_input_pixels {
            if let Some((l, _)) = &lidar {
                let n = exclude_input_pixels(g, l);
                if n > 0 && g.valid_count() == 0 {
                    bail!(
                        "{}: every ground-truth pixel ({n}) has an input LiDAR point, and such pixels are \
                         not scored (--score-input-pixels scores them, as the authors' protocol does)",
                        f.left.display()
                    );
                }
            }
        }
    }
    // thinned after the scored pixels are fixed, so that every fraction is scored on the same pixels
    let lidar = match lidar {
        Some((l, r)) if opts.input_fraction < 1.0 => Some(thin(&l, &r, opts.input_fraction)),
        other => other,
    };
    let (left_sd, right_sd) = match lidar {
        Some((l, r)) => (Some(l), Some(r)),
        None => (None, None),
    };
    let input = StereoInput {
        left,
        right,
        left_sd,
        right_sd,
        calib,
        conv,
        gt_disp,
        gt_depth,
        offset: (0, 0),
        scale: 1.0,
        left_path: f.left.clone(),
    };
    Ok((input, conv_what))
}

/// The frame's input LiDAR (left, right) with the held-out area removed; for a Velodyne frame also sets the
/// ground truth to the held-out points.
fn load_lidar(
    f: &FrameFiles,
    opts: &LoadOptions,
    calib: Option<&StereoCalib>,
    conv: Option<DepthToDisparity>,
    gt_disp: &mut Option<DispMap>,
    w: u32,
    h: u32,
) -> Result<Option<(DispMap, DispMap)>> {
    let ho = opts.holdout;
    // The LiDAR is read whenever the frame has it, so that every model (GC-Net too) and baseline is
    // scored on the same pixels: inside the held-out area, never on an input point.
    let lidar = match &f.lidar {
        LidarFiles::Maps { left: l, right: r } if opts.uses_lidar || l.exists() || r.exists() => {
            let lm = read_lidar_map(l, opts.lidar_format, conv.as_ref(), w, h)?;
            let rm = read_lidar_map(r, opts.lidar_format, conv.as_ref(), w, h)?;
            Some((ho.split_left(&lm).0, ho.filter_right(&rm)))
        }
        LidarFiles::Maps { .. } => None,
        LidarFiles::FromGroundTruth => {
            let Some(gt) = gt_disp.as_ref() else {
                bail!(
                    "{}: simulating LiDAR needs the ground truth",
                    f.left.display()
                );
            };
            let (l, r) = simulate_sensor(gt, &SensorParams::default());
            Some((ho.split_left(&l).0, ho.filter_right(&r)))
        }
        LidarFiles::Velodyne(bin) => {
            let Some(cal) = calib else {
                bail!(
                    "{}: projecting a Velodyne sweep needs a calibration",
                    bin.display()
                );
            };
            if ho == HoldOut::None {
                bail!(
                    "{}: the kitti-velodyne layout scores held-out LiDAR points, so --holdout must be \
                     tiles:N or bands:N, not none",
                    bin.display()
                );
            }
            let conv = conv.unwrap_or(DepthToDisparity::from_calib(cal));
            let pts = io::read_velodyne(bin)?;
            let (input, held) = split_sweep(&pts, cal, &ho, w, h);
            let popts = ProjectionOptions::default();
            *gt_disp = Some(io::project_disparity(
                &held,
                cal,
                Camera::Left,
                w,
                h,
                &popts,
                conv,
            ));
            Some(io::project_stereo_disparity(
                &input, cal, w, h, &popts, conv,
            ))
        }
    };
    Ok(lidar)
}

/// Splits a sweep by where its points land in the left image: (input: outside the held-out area or outside
/// the image, held: inside the held-out area), with the projection of [`io::project_depth_f64`].
pub fn split_sweep(
    pts: &[io::VeloPoint],
    calib: &StereoCalib,
    ho: &HoldOut,
    width: u32,
    height: u32,
) -> (Vec<io::VeloPoint>, Vec<io::VeloPoint>) {
    let m = calib.velo_to_image(Camera::Left);
    let (mut input, mut held) = (Vec::new(), Vec::new());
    for p in pts {
        let q = m * glam::DVec4::new(p.x as f64, p.y as f64, p.z as f64, 1.0);
        let inside = q.z > 0.0 && {
            let (u, v) = ((q.x / q.z).round_ties_even(), (q.y / q.z).round_ties_even());
            u >= 0.0
                && v >= 0.0
                && u < width as f64
                && v < height as f64
                && ho.is_held(u as i64, v as i64)
        };
        if inside {
            held.push(*p);
        } else {
            input.push(*p);
        }
    }
    (input, held)
}
