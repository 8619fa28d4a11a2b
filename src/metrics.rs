//! Disparity and depth metrics (spec §11.4), per image, and their mean over images.
//!
//! Rules shared by every metric (as in the CCVNorm repo's `misc/metric.py`):
//! - valid pixels are those with **target > 0** (and finite); predictions are not masked;
//! - every metric is computed per image, and a data set's score is the **mean of the per-image values**
//!   ([`mean_over_frames`]), not a pooled mean over all pixels.
//!
//! Disparity (px):
//! - `err_Npx` (N = 1, 2, 3): fraction (0…1) of valid pixels that are not "correct", where correct means
//!   |e| < N **or** |e| < 0.05·target. So an error pixel has |e| **≥** N **and** |e| **≥** 0.05·target
//!   (non-strict, computed in float32 like the repo's torch code).
//! - `d1`: the KITTI 2015 devkit's D1 outlier rate: |e| **>** 3 **and** |e| / target **>** 0.05 (strict,
//!   computed in float64 like the devkit's MATLAB). It differs from `err_3px` only on pixels exactly at a
//!   boundary (|e| = 3 or |e| = 5% of the target).
//! - `bad_Npx` (N = 1, 2, 3): the plain outlier rate, fraction with |e| **>** N px (no relative term).
//! - `rmse_px`, `mae_px`.
//!
//! Depth (KITTI Depth Completion):
//! - pred_depth = fb / (pred_disp + 1e-8) in float32, clipped at **100 m** (only from above, as the repo);
//!   `fb` is the repo's 0.54·f ([`crate::io::DepthToDisparity::fb`]) or a calibrated f·B;
//! - target = ground-truth depth in metres;
//! - `rmse_mm`, `mae_mm`: computed in metres, reported ×1000 in **millimetres** (the unit of the KITTI
//!   leaderboard and of the paper's 749.3 / 252.5);
//! - `irmse_1km`, `imae_1km`: on 1000·(1/pred − 1/target) with depths in metres, i.e. in **1/km**;
//! - `mre`: mean(|pred − target| / target).

use serde::Serialize;

use crate::io::DispMap;

/// Errors of the metric functions (on bad arguments; metrics never panic).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error(
        "prediction is {pred_width}x{pred_height} but the target is {target_width}x{target_height}"
    )]
    SizeMismatch {
        pred_width: u32,
        pred_height: u32,
        target_width: u32,
        target_height: u32,
    },
    #[error("map data length {len} does not match its {width}x{height} size")]
    BadLength { width: u32, height: u32, len: usize },
    #[error("the target has no valid (> 0) pixel, so the metrics are undefined")]
    NoValidPixels,
    #[error("prediction is {value} at pixel (x={x}, y={y}), where the target is valid")]
    NonFinitePrediction { x: u32, y: u32, value: f32 },
    #[error("focal·baseline must be positive and finite, got {0}")]
    BadFocalBaseline(f64),
    #[error("depth metrics need focal·baseline, but none was given")]
    MissingFocalBaseline,
}

/// Per-image disparity metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DisparityMetrics {
    /// Number of valid target pixels the metrics are over.
    pub valid_px: u64,
    /// Fraction with |e| ≥ 1 and |e| ≥ 5 % of the target.
    pub err_1px: f64,
    /// Fraction with |e| ≥ 2 and |e| ≥ 5 %.
    pub err_2px: f64,
    /// Fraction with |e| ≥ 3 and |e| ≥ 5 %.
    pub err_3px: f64,
    /// KITTI D1: fraction with |e| > 3 and |e|/target > 5 % (strict).
    pub d1: f64,
    pub rmse_px: f64,
    pub mae_px: f64,
    /// Plain outlier rates: fraction with |e| > 1, 2, 3 px.
    pub bad_1px: f64,
    pub bad_2px: f64,
    pub bad_3px: f64,
}

/// Per-image depth metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DepthMetrics {
    /// Number of valid target pixels.
    pub valid_px: u64,
    /// RMSE in millimetres.
    pub rmse_mm: f64,
    /// MAE in millimetres.
    pub mae_mm: f64,
    /// Inverse-depth RMSE in 1/km.
    pub irmse_1km: f64,
    /// Inverse-depth MAE in 1/km.
    pub imae_1km: f64,
    /// Mean relative error (fraction).
    pub mre: f64,
}

fn check_pair(pred: &DispMap, target: &DispMap) -> Result<(), MetricsError> {
    for m in [pred, target] {
        if m.data.len() != m.width as usize * m.height as usize {
            return Err(MetricsError::BadLength {
                width: m.width,
                height: m.height,
                len: m.data.len(),
            });
        }
    }
    if pred.width != target.width || pred.height != target.height {
        return Err(MetricsError::SizeMismatch {
            pred_width: pred.width,
            pred_height: pred.height,
            target_width: target.width,
            target_height: target.height,
        });
    }
    Ok(())
}

/// The valid (target > 0, finite) pixels as (prediction, target), erroring on a non-finite prediction there.
fn valid_pairs(pred: &DispMap, target: &DispMap) -> Result<Vec<(f32, f32)>, MetricsError> {
    check_pair(pred, target)?;
    let w = target.width.max(1) as usize;
    let mut out = Vec::new();
    for (i, (&p, &t)) in pred.data.iter().zip(&target.data).enumerate() {
        if !(t > 0.0 && t.is_finite()) {
            continue;
        }
        if !p.is_finite() {
            return Err(MetricsError::NonFinitePrediction {
                x: (i % w) as u32,
                y: (i / w) as u32,
                value: p,
            });
        }
        out.push((p, t));
    }
    if out.is_empty() {
        return Err(MetricsError::NoValidPixels);
    }
    Ok(out)
}

/// Disparity metrics of one image (see the module docs for the exact definitions).
pub fn disparity_metrics(
    pred: &DispMap,
    target: &DispMap,
) -> Result<DisparityMetrics, MetricsError> {
    let pairs = valid_pairs(pred, target)?;
    let n = pairs.len() as f64;
    let (mut bad, mut plain, mut d1, mut se, mut ae) = ([0u64; 3], [0u64; 3], 0u64, 0f64, 0f64);
    for &(p, t) in &pairs {
        // float32, as torch: correct = e < N or e < 0.05·t.
        let e = (p - t).abs();
        let rel = 0.05f32 * t;
        for (k, thr) in [1f32, 2.0, 3.0].iter().enumerate() {
            if e >= *thr && e >= rel {
                bad[k] += 1;
            }
            if e > *thr {
                plain[k] += 1;
            }
        }
        // float64, as the KITTI devkit: outlier = e > 3 and e / |t| > 0.05.
        let e64 = (p as f64 - t as f64).abs();
        if e64 > 3.0 && e64 / (t as f64) > 0.05 {
            d1 += 1;
        }
        se += e64 * e64;
        ae += e64;
    }
    Ok(DisparityMetrics {
        valid_px: pairs.len() as u64,
        err_1px: bad[0] as f64 / n,
        err_2px: bad[1] as f64 / n,
        err_3px: bad[2] as f64 / n,
        d1: d1 as f64 / n,
        rmse_px: (se / n).sqrt(),
        mae_px: ae / n,
        bad_1px: plain[0] as f64 / n,
        bad_2px: plain[1] as f64 / n,
        bad_3px: plain[2] as f64 / n,
    })
}

/// The depth (m) the repo derives from a predicted disparity: `fb / (disp + 1e-8)` in float32, clipped at
/// 100 m from above only.
pub fn pred_disp_to_depth(disp: f32, fb: f64) -> f32 {
    ((fb as f32) / (disp + 1e-8f32)).min(MAX_EVAL_DEPTH_M)
}

/// The depth clip of the repo's evaluation, in metres.
pub const MAX_EVAL_DEPTH_M: f32 = 100.0;

/// Depth metrics of one image from a predicted **disparity** map and a ground-truth **depth** map (metres,
/// 0 = invalid), with `fb` = focal · baseline (see the module docs).
pub fn depth_metrics(
    pred_disp: &DispMap,
    target_depth: &DispMap,
    fb: f64,
) -> Result<DepthMetrics, MetricsError> {
    if !(fb.is_finite() && fb > 0.0) {
        return Err(MetricsError::BadFocalBaseline(fb));
    }
    let pairs = valid_pairs(pred_disp, target_depth)?;
    let n = pairs.len() as f64;
    let (mut se, mut ae, mut ise, mut iae, mut rel) = (0f64, 0f64, 0f64, 0f64, 0f64);
    for &(d, t) in &pairs {
        let p = pred_disp_to_depth(d, fb) as f64;
        let t = t as f64;
        let e = p - t;
        se += e * e;
        ae += e.abs();
        let ie = 1000.0 * (1.0 / p - 1.0 / t);
        ise += ie * ie;
        iae += ie.abs();
        rel += e.abs() / t;
    }
    Ok(DepthMetrics {
        valid_px: pairs.len() as u64,
        rmse_mm: 1000.0 * (se / n).sqrt(),
        mae_mm: 1000.0 * ae / n,
        irmse_1km: (ise / n).sqrt(),
        imae_1km: iae / n,
        mre: rel / n,
    })
}

/// One row of an evaluation: a frame's disparity and/or depth metrics, flat so that it serialises to one
/// CSV row as well as to JSON (absent groups are empty cells / `null`).
///
/// For the row made by [`mean_over_frames`], `frame` is `"mean"`, `frames` is the number of frames averaged,
/// each metric is the mean of the per-frame values over the frames that have it, and the `*_valid_px`
/// counts are **totals** over those frames.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameMetrics {
    pub frame: String,
    pub frames: u64,
    pub disp_valid_px: Option<u64>,
    pub err_1px: Option<f64>,
    pub err_2px: Option<f64>,
    pub err_3px: Option<f64>,
    pub d1: Option<f64>,
    pub rmse_px: Option<f64>,
    pub mae_px: Option<f64>,
    pub bad_1px: Option<f64>,
    pub bad_2px: Option<f64>,
    pub bad_3px: Option<f64>,
    pub depth_valid_px: Option<u64>,
    pub rmse_mm: Option<f64>,
    pub mae_mm: Option<f64>,
    pub irmse_1km: Option<f64>,
    pub imae_1km: Option<f64>,
    pub mre: Option<f64>,
    /// Agreement of the prediction with its own input LiDAR ([`input_agreement`]): the number of input
    /// points (a total in the mean row), the fraction of them with |e| > 3 px, and the mean |e| in px.
    pub input_px: Option<u64>,
    pub input_bad_3px: Option<f64>,
    pub input_mae_px: Option<f64>,
}

impl FrameMetrics {
    /// Sets the input-agreement columns.
    pub fn set_input_agreement(&mut self, a: Option<(u64, f64, f64)>) {
        self.input_px = a.map(|a| a.0);
        self.input_bad_3px = a.map(|a| a.1);
        self.input_mae_px = a.map(|a| a.2);
    }

    /// A row from the metric groups a frame has.
    pub fn new(
        frame: impl Into<String>,
        disparity: Option<DisparityMetrics>,
        depth: Option<DepthMetrics>,
    ) -> FrameMetrics {
        FrameMetrics {
            frame: frame.into(),
            frames: 1,
            disp_valid_px: disparity.map(|m| m.valid_px),
            err_1px: disparity.map(|m| m.err_1px),
            err_2px: disparity.map(|m| m.err_2px),
            err_3px: disparity.map(|m| m.err_3px),
            d1: disparity.map(|m| m.d1),
            rmse_px: disparity.map(|m| m.rmse_px),
            mae_px: disparity.map(|m| m.mae_px),
            bad_1px: disparity.map(|m| m.bad_1px),
            bad_2px: disparity.map(|m| m.bad_2px),
            bad_3px: disparity.map(|m| m.bad_3px),
            depth_valid_px: depth.map(|m| m.valid_px),
            rmse_mm: depth.map(|m| m.rmse_mm),
            mae_mm: depth.map(|m| m.mae_mm),
            irmse_1km: depth.map(|m| m.irmse_1km),
            imae_1km: depth.map(|m| m.imae_1km),
            mre: depth.map(|m| m.mre),
            input_px: None,
            input_bad_3px: None,
            input_mae_px: None,
        }
    }

    /// The disparity group, when present.
    pub fn disparity(&self) -> Option<DisparityMetrics> {
        Some(DisparityMetrics {
            valid_px: self.disp_valid_px?,
            err_1px: self.err_1px?,
            err_2px: self.err_2px?,
            err_3px: self.err_3px?,
            d1: self.d1?,
            rmse_px: self.rmse_px?,
            mae_px: self.mae_px?,
            bad_1px: self.bad_1px?,
            bad_2px: self.bad_2px?,
            bad_3px: self.bad_3px?,
        })
    }

    /// The depth group, when present.
    pub fn depth(&self) -> Option<DepthMetrics> {
        Some(DepthMetrics {
            valid_px: self.depth_valid_px?,
            rmse_mm: self.rmse_mm?,
            mae_mm: self.mae_mm?,
            irmse_1km: self.irmse_1km?,
            imae_1km: self.imae_1km?,
            mre: self.mre?,
        })
    }
}

/// Evaluates one frame: disparity metrics against `target_disp` and/or depth metrics against `target_depth`
/// (with `fb`, required when `target_depth` is given).
pub fn evaluate_frame(
    frame: impl Into<String>,
    pred_disp: &DispMap,
    target_disp: Option<&DispMap>,
    target_depth: Option<&DispMap>,
    fb: Option<f64>,
) -> Result<FrameMetrics, MetricsError> {
    let disparity = target_disp
        .map(|t| disparity_metrics(pred_disp, t))
        .transpose()?;
    let depth = match target_depth {
        Some(t) => Some(depth_metrics(
            pred_disp,
            t,
            fb.ok_or(MetricsError::MissingFocalBaseline)?,
        )?),
        None => None,
    };
    Ok(FrameMetrics::new(frame, disparity, depth))
}

/// The mean of per-frame values (spec §11.4), see [`FrameMetrics`] for the fields of the result.
/// An empty slice gives a row with `frames = 0` and every group absent.
pub fn mean_over_frames(frames: &[FrameMetrics]) -> FrameMetrics {
    fn mean(vals: impl Iterator<Item = Option<f64>>) -> Option<f64> {
        let (s, n) = vals
            .flatten()
            .fold((0f64, 0u64), |(s, n), v| (s + v, n + 1));
        (n > 0).then(|| s / n as f64)
    }
    fn total(vals: impl Iterator<Item = Option<u64>>) -> Option<u64> {
        let v: Vec<u64> = vals.flatten().collect();
        (!v.is_empty()).then(|| v.iter().sum())
    }
    macro_rules! m {
        ($f:ident) => {
            mean(frames.iter().map(|r| r.$f))
        };
    }
    FrameMetrics {
        frame: "mean".into(),
        frames: frames.len() as u64,
        disp_valid_px: total(frames.iter().map(|r| r.disp_valid_px)),
        err_1px: m!(err_1px),
        err_2px: m!(err_2px),
        err_3px: m!(err_3px),
        d1: m!(d1),
        rmse_px: m!(rmse_px),
        mae_px: m!(mae_px),
        bad_1px: m!(bad_1px),
        bad_2px: m!(bad_2px),
        bad_3px: m!(bad_3px),
        depth_valid_px: total(frames.iter().map(|r| r.depth_valid_px)),
        rmse_mm: m!(rmse_mm),
        mae_mm: m!(mae_mm),
        irmse_1km: m!(irmse_1km),
        imae_1km: m!(imae_1km),
        mre: m!(mre),
        input_px: total(frames.iter().map(|r| r.input_px)),
        input_bad_3px: m!(input_bad_3px),
        input_mae_px: m!(input_mae_px),
    }
}

/// How far a prediction is from the model's own input LiDAR: (input points, fraction with |e| > 3 px,
/// mean |e| px) over the valid pixels of `input`; `None` when it has none. A fused model that ignores its
/// LiDAR shows a large value here.
pub fn input_agreement(pred: &DispMap, input: &DispMap) -> Option<(u64, f64, f64)> {
    if (pred.width, pred.height) != (input.width, input.height) {
        return None;
    }
    let (mut n, mut bad, mut ae) = (0u64, 0u64, 0f64);
    for (&p, &t) in pred.data.iter().zip(&input.data) {
        if !(t > 0.0 && t.is_finite() && p.is_finite()) {
            continue;
        }
        let e = (p as f64 - t as f64).abs();
        n += 1;
        bad += (e > 3.0) as u64;
        ae += e;
    }
    (n > 0).then(|| (n, bad as f64 / n as f64, ae / n as f64))
}
