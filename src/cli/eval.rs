//! `ccvnorm eval`: every frame of a data set through the model (or a baseline: the LiDAR-only nearest
//! fill, or disparity maps from files such as OpenCV SGBM's); per-frame and mean metrics (spec §11.4, KITTI
//! D1 and plain bad-N), error maps, a table.
//!
//! Every method is scored on the same pixels: ground truth inside the held-out area (`--holdout`) and never
//! at a pixel that has an input LiDAR point (unless `--score-input-pixels`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ccvnorm::confidence::{self, Sparsification};
use ccvnorm::holdout::HoldOut;
use ccvnorm::io::{write_atomic, LidarFormat, OutputGuard};
use ccvnorm::metrics::{mean_over_frames, FrameMetrics};
use ccvnorm::model::ModelSpec;
use ccvnorm::resample::ScaleArg;

use super::common::{
    describe_spec, peek_spec, resolve_weights, CropArg, DeviceArgs, FocalConvention, LidarFormatArg,
};
use super::eval_frame::{evaluate_frames, file_name, Collected, FrameJob, Predictor};
use super::eval_table::print_table;
use super::layout::{discover, FrameFiles, Layout};
use super::load::LoadOptions;

/// Arguments of `ccvnorm eval`.
#[derive(clap::Args, Clone, Debug)]
pub struct EvalArgs {
    /// The data-set folder (see --layout).
    #[arg(long)]
    pub dataset: PathBuf,
    /// How the folder is organised.
    #[arg(long, value_enum)]
    pub layout: Layout,
    /// Weights (safetensors). Default: weights/ccvnorm_full.safetensors.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub dev: DeviceArgs,
    /// "full" or WxH (bottom-left window). Default: 1216x352 for kitti2015, 1216x256 for
    /// kitti-depth-completion (the authors' crops), full for middlebury.
    #[arg(long)]
    pub crop: Option<CropArg>,
    /// Run the model at S times the size of the (cropped) frame, 0 < S <= 4, or `auto` (per frame,
    /// from its LiDAR's disparities, or for a model without LiDAR from a first pass; see `infer
    /// --scale`). Default: `auto` for middlebury (frames at a fraction of their camera's resolution), 1
    /// for the KITTI layouts. The disparity comes back at the frame's size and is scored there, on
    /// the same pixels as without. With `--method model` only (the fill and the files are not
    /// resampled).
    #[arg(long, value_name = "S", value_parser = ccvnorm::resample::parse_scale)]
    pub scale: Option<ScaleArg>,
    /// The most `--scale auto` enlarges a frame by (1 to 4; the model's work grows with its square).
    #[arg(long, value_name = "M", default_value_t = 2.0, value_parser = ccvnorm::resample::parse_max_scale)]
    pub max_scale: f64,
    /// Output folder: metrics.csv, metrics.json, error_maps/ (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Evaluate only the first N frames (in name order).
    #[arg(long)]
    pub limit: Option<usize>,
    /// What the KITTI LiDAR maps hold. Default: depth (velodyne_raw, as KITTI ships it).
    #[arg(long, value_enum)]
    pub lidar_format: Option<LidarFormatArg>,
    /// Depth <-> disparity: calib (f*B of each frame's calibration; the authors' table when a frame has
    /// none) or authors (0.54*f, spec §9, always).
    #[arg(long, value_enum, default_value_t)]
    pub focal_convention: FocalConvention,
    /// One calibration for every frame, instead of the layout's own calibration files.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// |error| in px shown at the top of the error maps' colour scale.
    #[arg(long, default_value_t = 5.0)]
    pub error_max: f32,
    /// Also write each frame's predicted disparity (KITTI 16-bit PNG) to OUT/disparity/, and the pixels it
    /// was scored on (the ground truth after the hold-out and the input exclusion; 0 = not scored, same
    /// encoding) to OUT/ground_truth/.
    #[arg(long)]
    pub save_disparity: bool,
    /// What makes the disparity: the model (default); lidar-nearest, the LiDAR-only baseline (each pixel
    /// takes the nearest input LiDAR point; no images, no weights); files, disparity maps read from
    /// --disparity-dir (e.g. another stereo method's output).
    #[arg(long, value_enum, default_value_t = Method::Model)]
    pub method: Method,
    /// With --method files: a folder of <frame>.png (KITTI 16-bit disparity, the frame's full size, as
    /// --save-disparity names them; cropped like the images).
    #[arg(long)]
    pub disparity_dir: Option<PathBuf>,
    /// LiDAR held out of the input by area and scored: none, tiles:N[:PHASE] (checkerboard of NxN px
    /// tiles, PHASE 0/1 picks the colour held out) or bands:N[:PHASE] (alternate bands of N image rows).
    /// Default: tiles:64:0 for kitti-velodyne, none elsewhere.
    #[arg(long)]
    pub holdout: Option<HoldOut>,
    /// Also score ground-truth pixels that have an input LiDAR point (the authors' protocol). By default a
    /// scored pixel is never in the input.
    #[arg(long)]
    pub score_input_pixels: bool,
    /// Keep only this fraction (0 < F <= 1) of the input LiDAR points (a fixed hash per pixel; smaller
    /// fractions are subsets of larger ones), for error-against-density curves. The scored pixels do not
    /// change: points removed this way are not scored either.
    #[arg(long, default_value_t = 1.0)]
    pub input_fraction: f64,
}

/// `--method`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// The network in --weights.
    Model,
    /// Each pixel takes the disparity of the nearest input LiDAR point.
    LidarNearest,
    /// Disparity maps read from --disparity-dir.
    Files,
}

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::Model => "model",
            Method::LidarNearest => "lidar-nearest",
            Method::Files => "files",
        }
    }
}

/// `ccvnorm eval`.
pub fn run(a: &EvalArgs) -> Result<()> {
    let holdout = a.holdout.unwrap_or(a.layout.default_holdout());
    let model = select_method(a)?;
    let uses_lidar = match &model {
        Some((_, spec)) => spec.variant.uses_lidar(),
        None => a.method == Method::LidarNearest,
    } || holdout != HoldOut::None;
    announce_scoring(a, holdout);
    let frames = frames_to_evaluate(a, uses_lidar)?;
    let crop = a.crop.unwrap_or(a.layout.default_crop());
    let opts = LoadOptions {
        uses_lidar,
        lidar_format: a
            .lidar_format
            .map(LidarFormat::from)
            .unwrap_or(LidarFormat::Depth),
        focal: a.focal_convention,
        holdout,
        score_input_pixels: a.score_input_pixels,
        input_fraction: a.input_fraction,
    };

    let (guard, out) = prepare_outputs(a, model.as_ref().map(|m| &m.0), &frames)?;
    let (csv_path, json_path, err_dir, disp_dir, gt_dir) = (
        &out.csv,
        &out.json,
        &out.err_dir,
        &out.disp_dir,
        &out.gt_dir,
    );
    let t0 = Instant::now();
    let (mut predictor, device) = make_predictor(a, model.as_ref().map(|m| &m.0))?;
    let load_s = t0.elapsed().as_secs_f64();
    if model.is_some() {
        println!("timing: load {load_s:.2} s (device + weights)");
    }

    let job = FrameJob {
        opts: &opts,
        crop,
        guard: &guard,
        err_dir,
        disp_dir,
        gt_dir,
        error_max: a.error_max,
        scale: a.scale.unwrap_or(a.layout.default_scale()),
        max_scale: a.max_scale,
        save_disparity: a.save_disparity,
    };
    let done = evaluate_frames(&frames, &job, &mut predictor);
    let Collected {
        rows,
        seconds,
        failed,
        sparse,
        ..
    } = &done;
    if let Predictor::Engine(engine) = &predictor {
        if engine.tuned_sizes() > 0 {
            a.dev.save_tune_cache(engine)?;
        }
    }

    let mean = mean_over_frames(rows);
    write_csv(&guard, csv_path, rows, &mean)?;
    let run = RunInfo {
        model: model.as_ref(),
        holdout,
        crop,
        device: &device,
        load_s,
    };
    write_json(a, &guard, json_path, &run, &done, &mean)?;

    print_table(rows, &mean);
    if let Some(s) = Sparsification::mean(sparse) {
        println!(
            "sparsification (MAE of the most confident fraction of the GT pixels, mean over {} frames):\n{}",
            sparse.len(),
            confidence::describe(&s)
        );
    }
    print_timing_and_paths(
        seconds,
        &[csv_path, json_path],
        err_dir,
        a.save_disparity.then_some((disp_dir, gt_dir)),
        rows.len(),
    );
    if !failed.is_empty() {
        bail!(
            "{} of {} frames failed: {}",
            failed.len(),
            frames.len(),
            failed
                .iter()
                .map(|f| f.frame.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    Ok(())
}

/// Says which pixels are scored.
fn announce_scoring(a: &EvalArgs, holdout: HoldOut) {
    println!(
        "scored: ground truth {}{}",
        match holdout {
            HoldOut::None => "everywhere".to_string(),
            h => format!("in the held-out area {h} (its LiDAR removed from the input)"),
        },
        if a.score_input_pixels {
            ", input LiDAR pixels included"
        } else {
            ", never at an input LiDAR pixel"
        }
    );
}

/// The data set's frames in the layout (at most `--limit`), with the layout's notes printed.
fn frames_to_evaluate(a: &EvalArgs, uses_lidar: bool) -> Result<Vec<FrameFiles>> {
    let found = discover(a.layout, &a.dataset, a.calib.as_deref(), uses_lidar)?;
    for n in &found.notes {
        eprintln!("note: {n}");
    }
    let mut frames = found.frames;
    let total = frames.len();
    if let Some(n) = a.limit {
        frames.truncate(n);
    }
    if frames.is_empty() {
        bail!(
            "{}: no frame to evaluate in the {} layout",
            a.dataset.display(),
            a.layout.name()
        );
    }
    println!(
        "dataset: {} ({}), {} of {total} frames",
        a.dataset.display(),
        a.layout.name(),
        frames.len()
    );
    Ok(frames)
}

/// What metrics.json says about the run besides the frames.
struct RunInfo<'a> {
    model: Option<&'a (PathBuf, ModelSpec)>,
    holdout: HoldOut,
    crop: CropArg,
    device: &'a str,
    load_s: f64,
}

/// `metrics.json`: the run, every frame, the mean, the failures, sparsification and timing.
fn write_json(
    a: &EvalArgs,
    guard: &OutputGuard,
    json_path: &Path,
    run: &RunInfo,
    done: &Collected,
    mean: &FrameMetrics,
) -> Result<()> {
    let Collected {
        rows,
        seconds,
        failed,
        sparse,
        scales,
    } = done;
    let json = serde_json::json!({
        "dataset": a.dataset.display().to_string(),
        "layout": a.layout.name(),
        "method": a.method.name(),
        "weights": run.model.map(|m| m.0.display().to_string()),
        "model": run.model.map(|m| m.1.variant.name()),
        "holdout": run.holdout.to_string(),
        "score_input_pixels": a.score_input_pixels,
        "input_fraction": a.input_fraction,
        "crop": run.crop.to_string(),
        "scale": a.scale.unwrap_or(a.layout.default_scale()).to_string(),
        "max_scale": a.max_scale,
        "scales": scales.iter().map(|(f, s)| serde_json::json!({"frame": f, "scale": s})).collect::<Vec<_>>(),
        "device": run.device,
        "frames": rows,
        "mean": mean,
        "failed": failed,
        "sparsification": Sparsification::mean(sparse),
        "seconds": {
            "load": run.load_s,
            "per_frame": seconds.iter().map(|(n, s)| serde_json::json!({"frame": n, "seconds": s})).collect::<Vec<_>>(),
        },
    });
    let json_bytes = serde_json::to_vec_pretty(&json).context("encoding metrics.json")?;
    guard.check(json_path)?;
    write_atomic(json_path, &json_bytes)?;

    Ok(())
}

/// `metrics.csv`: one row per frame and the mean row.
fn write_csv(
    guard: &OutputGuard,
    path: &Path,
    rows: &[FrameMetrics],
    mean: &FrameMetrics,
) -> Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in rows.iter().chain(std::iter::once(mean)) {
        w.serialize(r).context("encoding metrics.csv")?;
    }
    let csv_bytes = w.into_inner().context("encoding metrics.csv")?;
    guard.check(path)?;
    write_atomic(path, &csv_bytes)?;
    Ok(())
}

/// The engine (model) or baseline that makes each frame's disparity, and the device it runs on.
fn make_predictor(a: &EvalArgs, weights: Option<&PathBuf>) -> Result<(Predictor, String)> {
    Ok(match (weights, a.method) {
        (Some(weights), _) => {
            let gpu = a.dev.open()?;
            let device = gpu.describe();
            (
                Predictor::Engine(Box::new(a.dev.engine(gpu, weights)?)),
                device,
            )
        }
        (None, Method::Files) => (
            Predictor::Files(a.disparity_dir.clone().expect("checked by select_method")),
            "none".into(),
        ),
        (None, _) => (Predictor::Nearest, "none".into()),
    })
}

/// The output paths of a run.
struct OutPaths {
    csv: PathBuf,
    json: PathBuf,
    err_dir: PathBuf,
    disp_dir: PathBuf,
    gt_dir: PathBuf,
}

/// Checks that no output lands on an input and creates the output folders.
fn prepare_outputs(
    a: &EvalArgs,
    weights: Option<&PathBuf>,
    frames: &[FrameFiles],
) -> Result<(OutputGuard, OutPaths)> {
    // outputs: never over an input
    let mut guard = OutputGuard::new(weights);
    if let Some(d) = &a.disparity_dir {
        guard.protect(d);
    }
    if let Some(c) = &a.calib {
        guard.protect(c);
    }
    for f in frames {
        for p in f.inputs() {
            guard.protect(p);
        }
    }
    if a.out.exists() && !a.out.is_dir() {
        bail!("{}: output folder is an existing file", a.out.display());
    }
    let csv_path = a.out.join("metrics.csv");
    let json_path = a.out.join("metrics.json");
    let err_dir = a.out.join("error_maps");
    let disp_dir = a.out.join("disparity");
    let gt_dir = a.out.join("ground_truth");
    guard.check(&csv_path)?;
    guard.check(&json_path)?;
    for f in frames {
        guard.check(err_dir.join(file_name(&f.name)))?;
        if a.save_disparity {
            guard.check(disp_dir.join(file_name(&f.name)))?;
            guard.check(gt_dir.join(file_name(&f.name)))?;
        }
    }
    std::fs::create_dir_all(&err_dir)
        .with_context(|| format!("{}: cannot create the output folder", err_dir.display()))?;
    if a.save_disparity {
        for d in [&disp_dir, &gt_dir] {
            std::fs::create_dir_all(d)
                .with_context(|| format!("{}: cannot create the output folder", d.display()))?;
        }
    }

    Ok((
        guard,
        OutPaths {
            csv: csv_path,
            json: json_path,
            err_dir,
            disp_dir,
            gt_dir,
        },
    ))
}

/// The weights and their spec for `--method model` (printing what runs), after checking the method's
/// arguments.
fn select_method(a: &EvalArgs) -> Result<Option<(PathBuf, ModelSpec)>> {
    let model = match a.method {
        Method::Model => {
            let weights = resolve_weights(a.weights.as_deref())?;
            let spec = peek_spec(&weights)?;
            println!("model: {} from {}", describe_spec(&spec), weights.display());
            Some((weights, spec))
        }
        Method::LidarNearest => {
            println!(
                "method: lidar-nearest (each pixel takes its nearest input LiDAR point; no images)"
            );
            None
        }
        Method::Files => {
            let Some(d) = &a.disparity_dir else {
                bail!("--method files needs --disparity-dir DIR");
            };
            if !d.is_dir() {
                bail!("{}: disparity folder not found", d.display());
            }
            println!("method: disparity files from {}", d.display());
            None
        }
    };
    if !(a.input_fraction > 0.0 && a.input_fraction <= 1.0) {
        bail!(
            "--input-fraction must be in (0, 1], got {}",
            a.input_fraction
        );
    }
    if a.method != Method::Files && a.disparity_dir.is_some() {
        bail!("--disparity-dir is only used with --method files");
    }
    if a.method != Method::Model && !matches!(a.scale, None | Some(ScaleArg::Fixed(1.0))) {
        bail!(
            "--scale is only used with --method model (the fill and the files are not resampled)"
        );
    }
    Ok(model)
}

/// The timing line and the written paths.
fn print_timing_and_paths(
    seconds: &[(String, f64)],
    files: &[&Path],
    err_dir: &Path,
    disp_dirs: Option<(&PathBuf, &PathBuf)>,
    n: usize,
) {
    if let Some(first) = seconds.first() {
        let rest: Vec<f64> = seconds.iter().skip(1).map(|s| s.1).collect();
        if rest.is_empty() {
            println!(
                "timing: first frame {:.2} s (includes pipeline compilation)",
                first.1
            );
        } else {
            println!(
                "timing: first frame {:.2} s (includes pipeline compilation), then {:.2} s per frame",
                first.1,
                rest.iter().sum::<f64>() / rest.len() as f64
            );
        }
    }
    println!("wrote:");
    for f in files {
        println!("  {}", f.display());
    }
    println!("  {}/ ({n} error maps)", err_dir.display());
    if let Some((d, g)) = disp_dirs {
        println!("  {}/ ({n} disparity maps)", d.display());
        println!("  {}/ (the scored ground truth of each frame)", g.display());
    }
}
