//! One frame of `ccvnorm eval`: load it, make its disparity with the chosen method, score it, write its
//! error map (and disparity); the loop over frames with its progress bar.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ccvnorm::confidence::{self, Sparsification};
use ccvnorm::holdout::nearest_fill;
use ccvnorm::io::{self, is_valid, ColorMap, ColorizeOptions, DispMap, OutputGuard};
use ccvnorm::metrics::{evaluate_frame, input_agreement, FrameMetrics};
use ccvnorm::model::Engine;
use ccvnorm::resample::ScaleArg;
use indicatif::{ProgressBar, ProgressStyle};

use super::common::{describe_crop, CropArg, StereoInput};
use super::layout::FrameFiles;
use super::load::{load, LoadOptions};

/// What makes each frame's disparity.
pub enum Predictor {
    /// The network.
    Engine(Box<Engine>),
    /// The LiDAR-only nearest fill.
    Nearest,
    /// Disparity maps from this folder, one per frame (`file_name`).
    Files(PathBuf),
}

/// What every frame of a run shares: how to load it, the crop, where its outputs go.
pub struct FrameJob<'a> {
    pub opts: &'a LoadOptions,
    pub crop: CropArg,
    pub guard: &'a OutputGuard,
    pub err_dir: &'a Path,
    pub disp_dir: &'a Path,
    /// With save_disparity: the scored ground truth of each frame goes here.
    pub gt_dir: &'a Path,
    /// The top of the error maps' colour scale, px.
    pub error_max: f32,
    /// `--scale`: the model runs at this multiple of the (cropped) frame's size, or one chosen per
    /// frame (`auto`, at most `max_scale`; [`super::scale::choose_scale`]).
    pub scale: ScaleArg,
    pub max_scale: f64,
    pub save_disparity: bool,
}

/// A frame that could not be evaluated.
#[derive(serde::Serialize)]
pub struct Failure {
    pub frame: String,
    pub error: String,
}

/// What the frame loop collects.
pub struct Collected {
    pub rows: Vec<FrameMetrics>,
    pub seconds: Vec<(String, f64)>,
    pub failed: Vec<Failure>,
    pub sparse: Vec<Sparsification>,
    /// The scale the model ran each frame at (the model only).
    pub scales: Vec<(String, f64)>,
}

/// Every frame through the predictor, with a progress bar; a failed frame is reported and skipped.
pub fn evaluate_frames(
    frames: &[FrameFiles],
    job: &FrameJob,
    predictor: &mut Predictor,
) -> Collected {
    let pb = ProgressBar::new(frames.len() as u64);
    pb.set_style(
        ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} frames, eta {eta} {msg}",
        )
        .expect("valid template"),
    );
    let mut rows: Vec<FrameMetrics> = Vec::new();
    let mut seconds: Vec<(String, f64)> = Vec::new();
    let mut failed: Vec<Failure> = Vec::new();
    let mut sparse: Vec<Sparsification> = Vec::new();
    let mut scales: Vec<(String, f64)> = Vec::new();
    let mut said_conv = false;
    for f in frames {
        pb.set_message(f.name.clone());
        let t = Instant::now();
        let res = eval_frame(f, job, predictor, &mut said_conv, &pb);
        match res {
            Ok((row, sp, scale)) => {
                seconds.push((f.name.clone(), t.elapsed().as_secs_f64()));
                scales.extend(scale.map(|s| (f.name.clone(), s)));
                rows.push(row);
                sparse.extend(sp);
            }
            Err(e) => {
                let msg = format!("{e:#}");
                pb.suspend(|| eprintln!("frame {}: FAILED: {msg}", f.name));
                failed.push(Failure {
                    frame: f.name.clone(),
                    error: msg,
                });
            }
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    Collected {
        rows,
        seconds,
        failed,
        sparse,
        scales,
    }
}

/// A frame name as a file name in an output folder.
pub fn file_name(frame: &str) -> String {
    format!("{}.png", frame.replace(['/', '\\'], "_"))
}

fn eval_frame(
    f: &FrameFiles,
    job: &FrameJob,
    predictor: &mut Predictor,
    said_conv: &mut bool,
    pb: &ProgressBar,
) -> Result<(FrameMetrics, Option<Sparsification>, Option<f64>)> {
    let (crop, guard) = (job.crop, job.guard);
    let (input, conv_what) = load(f, job.opts)?;
    let (w, h) = (input.width(), input.height());
    let rect = crop.rect(w, h, &f.left)?;
    if !*said_conv {
        *said_conv = true;
        pb.suspend(|| {
            println!("crop: {}", describe_crop(rect.as_ref(), w, h));
            if let Some(c) = &conv_what {
                println!("depth<->disparity: {c}");
            }
        });
    }
    let mut input: StereoInput = match rect {
        Some(r) => input.crop(&r)?,
        None => input,
    };
    let first = scale_for(f, job, &mut input, predictor, pb)?;
    // the engine's confidence ranks its pixels for the sparsification curve; the other methods have none
    let (pred, conf) = match predictor {
        Predictor::Engine(engine) => {
            let (p, c) = match first {
                Some(out) => out,
                None => input.run_output(engine)?,
            };
            (p, Some(c))
        }
        Predictor::Nearest => {
            let Some(l) = &input.left_sd else {
                bail!(
                    "{}: lidar-nearest needs LiDAR and the frame has none",
                    f.left.display()
                );
            };
            let p = nearest_fill(l).with_context(|| {
                format!(
                    "{}: lidar-nearest: no input LiDAR point in the evaluated window",
                    f.left.display()
                )
            })?;
            (p, None)
        }
        Predictor::Files(dir) => {
            let p = dir.join(file_name(&f.name));
            let m = io::read_disparity(&p)?;
            m.expect_size(w, h, "disparity file vs left image", &p)?;
            let m = match rect {
                Some(r) => m.crop(&r, &p)?,
                None => m,
            };
            (m, None)
        }
    };
    // Depth GT (KITTI depth completion): disparity metrics against it converted to disparity too.
    let conv = input.conv;
    let gt_disp = match (&input.gt_disp, &input.gt_depth, &conv) {
        (Some(g), _, _) => Some(g.clone()),
        (None, Some(d), Some(c)) => Some(c.depth_map_to_disp(d)),
        _ => None,
    };
    let mut row = evaluate_frame(
        f.name.clone(),
        &pred,
        gt_disp.as_ref(),
        input.gt_depth.as_ref(),
        conv.map(|c| c.fb()),
    )
    .with_context(|| format!("{}: metrics", f.left.display()))?;
    if let Some(l) = &input.left_sd {
        row.set_input_agreement(input_agreement(&pred, l));
    }
    if let Some(gt) = &gt_disp {
        let p = job.err_dir.join(file_name(&f.name));
        let bytes = error_map_png(&pred, gt, job.error_max, &p)?;
        guard.write(&p, &bytes)?;
    }
    if job.save_disparity {
        let p = job.disp_dir.join(file_name(&f.name));
        guard.write(&p, &io::encode_kitti_png(&pred, &p)?)?;
        if let Some(gt) = &gt_disp {
            let p = job.gt_dir.join(file_name(&f.name));
            guard.write(&p, &io::encode_kitti_png(gt, &p)?)?;
        }
    }
    let sp = match (&gt_disp, &conf) {
        (Some(gt), Some(c)) => confidence::sparsification(&pred.data, c, &gt.data),
        _ => None,
    };
    let scale = matches!(predictor, Predictor::Engine(_)).then_some(input.scale);
    Ok((row, sp, scale))
}

/// `--scale` for the model's frame ([`super::scale::choose_scale`], said on the progress bar), and a
/// note when more than 1% of the ground truth lies beyond the model's reach at that scale. Returns the
/// first pass that choosing made, to be used as the frame's output (see [`super::scale::ScaleChoice`]).
fn scale_for(
    f: &FrameFiles,
    job: &FrameJob,
    input: &mut StereoInput,
    predictor: &mut Predictor,
    pb: &ProgressBar,
) -> Result<Option<(DispMap, Vec<f32>)>> {
    let Predictor::Engine(e) = predictor else {
        return Ok(None);
    };
    let c = super::scale::choose_scale(input, job.scale, job.max_scale, e)?;
    if let Some(n) = c.note {
        pb.suspend(|| println!("frame {}: scale {n}", f.name));
    }
    if let Some(g) = &input.gt_disp {
        // the network's cost volume ends at maxdisp px of the size it runs at
        let maxdisp = e.spec.maxdisp as f64;
        let reach = maxdisp / input.scale;
        // one pass: valid pixels, those beyond reach, the largest value
        let (valid, beyond, top) = g
            .data
            .iter()
            .filter(|&&d| is_valid(d))
            .fold((0usize, 0usize, 0.0f32), |(n, b, m), &d| {
                (n + 1, b + usize::from(d as f64 >= reach), m.max(d))
            });
        if valid > 0 && beyond * 100 > valid {
            pb.suspend(|| {
                eprintln!(
                    "note: frame {}: the ground truth reaches beyond the model's {reach:.0} px at {:.1}% of its \
                     pixels (up to {top:.1} px); --scale {} would bring it within reach",
                    f.name,
                    100.0 * beyond as f64 / valid as f64,
                    suggest_scale(g, input.scale, maxdisp)
                )
            });
        }
    }
    Ok(c.first)
}

/// A `--scale` that brings 99% of the valid ground truth under the model's reach (`maxdisp` px at
/// the size it runs at): the current scale halved, and halved again until it does.
fn suggest_scale(g: &DispMap, scale: f64, maxdisp: f64) -> f64 {
    let mut v: Vec<f32> = g.data.iter().copied().filter(|&d| is_valid(d)).collect();
    v.sort_by(f32::total_cmp);
    let p99 = v[(v.len() * 99 / 100).min(v.len() - 1)] as f64;
    let mut s = scale / 2.0;
    while s > 1.0 / 64.0 && p99 * s >= maxdisp {
        s /= 2.0;
    }
    s
}

/// |pred − gt| colour-coded over 0..`max` px (turbo, with scale bar); black where the GT is invalid.
fn error_map_png(pred: &DispMap, gt: &DispMap, max: f32, path: &Path) -> Result<Vec<u8>> {
    let data = pred
        .data
        .iter()
        .zip(&gt.data)
        .map(|(&p, &t)| {
            if is_valid(t) {
                // a perfect pixel still gets the bottom colour, not the invalid black
                (p - t).abs().max(f32::MIN_POSITIVE)
            } else {
                0.0
            }
        })
        .collect();
    let err = DispMap {
        width: gt.width,
        height: gt.height,
        data,
    };
    let opts = ColorizeOptions {
        colormap: ColorMap::Turbo,
        range: Some((0.0, max.max(1e-3))),
        scale_bar: true,
    };
    Ok(io::colormap::encode_disparity_color_png(&err, &opts, path)?)
}
