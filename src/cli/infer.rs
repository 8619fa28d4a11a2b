//! `ccvnorm infer`: one stereo pair (+ LiDAR) through the model, written as disparity, depth, a colour map
//! and a point cloud.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ccvnorm::io::{
    load_calib, project_stereo_disparity, read_velodyne, LidarFormat, OutputGuard,
    ProjectionOptions,
};
use ccvnorm::model::engine::MIN_SIDE;
use ccvnorm::model::Engine;
use ccvnorm::resample::ScaleArg;

use super::common::{
    check_outputs, conversion, describe_crop, describe_density, describe_range, describe_spec,
    peek_spec, read_lidar_map, read_pair, resolve_weights, write_outputs, CropArg, DeviceArgs,
    FocalConvention, LidarFormatArg, StereoInput,
};

/// Arguments of `ccvnorm infer`.
#[derive(clap::Args, Clone, Debug)]
pub struct InferArgs {
    /// Left (reference) RGB image, PNG or JPEG.
    #[arg(long, required_unless_present = "sequence")]
    pub left: Option<PathBuf>,
    /// Right RGB image, same size as the left.
    #[arg(long, required_unless_present = "sequence")]
    pub right: Option<PathBuf>,
    /// Stream a sequence through one engine instead of one pair: a KITTI raw drive (image_02/data,
    /// image_03/data, velodyne_points/data; calibration in the date folder) or a folder of numbered
    /// frames (left/, right/, velodyne/ with .bin sweeps, calib.txt). Writes OUT/disparity/,
    /// OUT/confidence/, OUT/depth/ per frame; a bad frame is reported and skipped.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["left", "right", "lidar_left", "lidar_right", "velodyne"])]
    pub sequence: Option<PathBuf>,
    /// Sparse LiDAR map of the left view: KITTI 16-bit PNG (value/256; 0 = none) or PFM.
    #[arg(long, requires = "lidar_right", conflicts_with = "velodyne")]
    pub lidar_left: Option<PathBuf>,
    /// Sparse LiDAR map of the right view (in right-image pixels).
    #[arg(long, requires = "lidar_left", conflicts_with = "velodyne")]
    pub lidar_right: Option<PathBuf>,
    /// KITTI Velodyne sweep (.bin), projected into the left view with P2 and the right view with P3.
    #[arg(long, requires = "calib")]
    pub velodyne: Option<PathBuf>,
    /// KITTI calibration: an object-format file (P2, P3, R0_rect, Tr_velo_to_cam), or a raw
    /// calib_cam_to_cam.txt (with calib_velo_to_cam.txt beside it), or the folder holding that pair.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// What the --lidar-left/--lidar-right maps hold.
    #[arg(long, value_enum, default_value_t)]
    pub lidar_format: LidarFormatArg,
    /// Which focal*baseline converts depth to disparity (and the output back to depth).
    #[arg(long, value_enum, default_value_t)]
    pub focal_convention: FocalConvention,
    /// "full" (default: the whole image; the engine pads to multiples of 32) or WxH: the bottom-left
    /// W x H window, as the authors crop (e.g. 1216x256).
    #[arg(long, default_value = "full")]
    pub crop: CropArg,
    /// Run the model at S times the size of the (cropped) frame, 0 < S <= 4 (default 1), or `auto`:
    /// the images resampled (bilinear; anti-aliased when shrinking), the LiDAR map with them (its
    /// disparities scaled); the disparity comes back bilinearly at the frame's size and in its pixels.
    /// Below 1 for pairs whose disparities exceed the model's 192 px (0.5 doubles its reach), or for
    /// speed; above 1 for frames taken at a fraction of their camera's resolution whose disparities
    /// use little of that range (a quarter-size Middlebury scene: sharper depth edges). `auto` makes
    /// the 99th percentile of the LiDAR's disparities (for a model without LiDAR: of a first pass at
    /// scale 1, or below where 1 would not fit the device) fill at most 3/4 of the range, in steps
    /// of 0.25, from 1 up to --max-scale; where the LiDAR's 99th percentile lies beyond the range, it
    /// shrinks the frame, in steps of 0.05, just enough to bring it within (down to 0.25); lower
    /// still where the frame would not fit the device.
    #[arg(long, value_name = "S", default_value = "1", value_parser = ccvnorm::resample::parse_scale)]
    pub scale: ScaleArg,
    /// The most `--scale auto` enlarges a frame by (1 to 4; the model's work grows with its square).
    #[arg(long, value_name = "M", default_value_t = 2.0, value_parser = ccvnorm::resample::parse_max_scale)]
    pub max_scale: f64,
    /// Weights (safetensors). Default: weights/ccvnorm_full.safetensors.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    #[command(flatten)]
    pub dev: DeviceArgs,
    /// Invalidate (0 in disparity.png, depth.png; left out of points.ply) every pixel whose confidence
    /// (softmax mass within ±2 px of the mode, in [0, 1]) is below C.
    #[arg(long, value_name = "C", value_parser = parse_min_confidence)]
    pub min_confidence: Option<f32>,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

fn parse_min_confidence(s: &str) -> std::result::Result<f32, String> {
    let v: f32 = s
        .parse()
        .map_err(|_| format!("--min-confidence {s}: not a number"))?;
    ccvnorm::confidence::check_min(v)
}

/// Where the LiDAR comes from.
#[derive(Clone, Debug)]
pub enum LidarInput {
    None,
    Maps {
        left: PathBuf,
        right: PathBuf,
        format: LidarFormat,
    },
    Velodyne(PathBuf),
}

/// A resolved `infer` (also what `demo` runs).
#[derive(Clone, Debug)]
pub struct InferJob {
    pub left: PathBuf,
    pub right: PathBuf,
    pub lidar: LidarInput,
    pub calib: Option<PathBuf>,
    pub focal: FocalConvention,
    pub crop: CropArg,
    pub scale: ScaleArg,
    pub max_scale: f64,
    pub weights: Option<PathBuf>,
    pub dev: DeviceArgs,
    pub min_confidence: Option<f32>,
    pub out: PathBuf,
}

impl InferArgs {
    pub fn job(&self) -> InferJob {
        let lidar = match (&self.lidar_left, &self.lidar_right, &self.velodyne) {
            (Some(l), Some(r), _) => LidarInput::Maps {
                left: l.clone(),
                right: r.clone(),
                format: self.lidar_format.into(),
            },
            (_, _, Some(v)) => LidarInput::Velodyne(v.clone()),
            _ => LidarInput::None,
        };
        InferJob {
            left: self
                .left
                .clone()
                .expect("clap requires --left without --sequence"),
            right: self
                .right
                .clone()
                .expect("clap requires --right without --sequence"),
            lidar,
            calib: self.calib.clone(),
            focal: self.focal_convention,
            crop: self.crop,
            scale: self.scale,
            max_scale: self.max_scale,
            weights: self.weights.clone(),
            dev: self.dev.clone(),
            min_confidence: self.min_confidence,
            out: self.out.clone(),
        }
    }
}

/// `ccvnorm infer` on one frame (`--sequence` goes to [`super::sequence::run`]; `main` picks).
pub fn run(args: &InferArgs) -> Result<()> {
    run_job(&args.job())
}

/// Runs one frame: check everything that can be checked cheaply (weights header, inputs, outputs), then
/// open the device, load, infer and write.
pub fn run_job(job: &InferJob) -> Result<()> {
    let weights = resolve_weights(job.weights.as_deref())?;
    let spec = peek_spec(&weights)?;
    println!("model: {} from {}", describe_spec(&spec), weights.display());

    let guard = input_guard(job, &weights);
    let mut input = load_input(job, spec.variant.uses_lidar())?;
    if let ScaleArg::Fixed(s) = job.scale {
        input.scale = s;
    }
    check_outputs(&job.out, &guard)?;

    check_side(job, &input)?;
    let t0 = Instant::now();
    let gpu = job.dev.open()?;
    let mut engine = job.dev.engine(gpu.clone(), &weights)?;
    let load = t0.elapsed();
    let t1 = Instant::now();
    let choice = super::scale::choose_scale(&mut input, job.scale, job.max_scale, &mut engine)?;
    if let ScaleArg::Fixed(_) = job.scale {
        if let Some(b) = super::scale::lidar_beyond_reach(&input, spec.maxdisp, job.max_scale) {
            eprintln!("note: {b}");
        }
    }
    match &choice.note {
        Some(n) => println!("scale: {n}"),
        None if input.scale != 1.0 => {
            let (w, h) = input.model_size();
            let (fw, fh) = (input.width(), input.height());
            println!(
                "scale: the model runs at {w}x{h} ({} of {fw}x{fh}); outputs at {fw}x{fh}",
                input.scale
            );
        }
        None => {}
    }
    check_side(job, &input)?;
    let (w, h) = input.model_size();
    let (wp, hp) = (w.div_ceil(32) * 32, h.div_ceil(32) * 32);
    let scratch = engine.planned_scratch_bytes(h, w)?;
    println!(
        "plan: {w}x{h}{}, {:.1} GMAC, about {:.0} MiB of device memory ({} activations{})",
        if (wp, hp) != (w, h) {
            format!(" (padded to {wp}x{hp})")
        } else {
            String::new()
        },
        Engine::macs(&spec, h, w) as f64 / 1e9,
        (Engine::planned_peak_bytes(&spec, h, w, gpu.limits.max_buffer_size, engine.storage())
            + scratch) as f64
            / (1 << 20) as f64,
        engine.storage().name(),
        if scratch > 0 {
            format!(
                ", {:.0} MiB Winograd scratch",
                scratch as f64 / (1 << 20) as f64
            )
        } else {
            String::new()
        }
    );

    if gpu.is_cpu() {
        eprintln!("note: running on a CPU adapter; a frame can take minutes (use --crop to run a smaller window)");
    }
    let (mut disp, conf) = match choice.first {
        Some(out) => out,
        None => input
            .run_output(&mut engine)
            .with_context(|| format!("running the model on {}", job.left.display()))?,
    };
    let first = t1.elapsed();
    let tuned = engine.tune_report(h, w);
    if let Some(rows) = tuned {
        super::common::print_tune_report(rows);
        job.dev.save_tune_cache(&engine)?;
    }
    println!(
        "timing: load {:.2?} (device + weights), first frame {:.2?} (includes pipeline compilation{})",
        load,
        first,
        if tuned.is_some() { " and tuning" } else { "" }
    );
    println!("disparity: {}", describe_range(&disp, "px"));
    println!("confidence: {}", describe_confidence(&conf));
    if let Some(min) = job.min_confidence {
        let n = ccvnorm::confidence::mask_below(&mut disp, &conf, min);
        println!(
            "--min-confidence {min}: {n} of {} px ({:.1} %) invalidated",
            conf.len(),
            100.0 * n as f64 / conf.len() as f64
        );
    }

    let (written, notes) = write_outputs(&job.out, &input, &disp, Some(&conf), &guard)?;
    for n in notes {
        eprintln!("note: {n}");
    }
    println!("wrote:");
    for (p, what) in written {
        println!("  {}  ({what})", p.display());
    }
    Ok(())
}

/// Mean and quartiles of a confidence map.
fn describe_confidence(conf: &[f32]) -> String {
    let mut v: Vec<f32> = conf.iter().copied().filter(|c| c.is_finite()).collect();
    if v.is_empty() {
        return "no finite value".into();
    }
    v.sort_by(f32::total_cmp);
    let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    format!(
        "mean {:.3}, quartiles {:.3} / {:.3} / {:.3}",
        v.iter().map(|&c| c as f64).sum::<f64>() / v.len() as f64,
        q(0.25),
        q(0.5),
        q(0.75)
    )
}

/// Reads the images, the calibration and the LiDAR of a job, and applies the crop.
fn load_input(job: &InferJob, uses_lidar: bool) -> Result<StereoInput> {
    let (left, right) = read_pair(&job.left, &job.right)?;
    let (w, h) = (left.width, left.height);
    let calib = match &job.calib {
        Some(p) => Some(load_calib(p).context("reading the calibration")?),
        None => None,
    };
    let conv = conversion(job.focal, calib.as_ref(), w)?;
    if let Some((_, what)) = &conv {
        println!("depth<->disparity: {what}");
    }
    let conv = conv.map(|c| c.0);

    let (left_sd, right_sd) = if !uses_lidar {
        match &job.lidar {
            LidarInput::None => {}
            LidarInput::Maps { .. } => eprintln!(
                "note: these are GC-Net weights, which use no LiDAR; ignoring --lidar-left/--lidar-right"
            ),
            LidarInput::Velodyne(_) => eprintln!(
                "note: these are GC-Net weights, which use no LiDAR; ignoring --velodyne (the calibration \
                 is still used for depth.png and points.ply)"
            ),
        }
        (None, None)
    } else {
        match &job.lidar {
            LidarInput::None => bail!(
                "this model uses LiDAR: give --lidar-left and --lidar-right (KITTI 16-bit PNG maps), or \
                 --velodyne with --calib"
            ),
            LidarInput::Maps {
                left: lp,
                right: rp,
                format,
            } => {
                let l = read_lidar_map(lp, *format, conv.as_ref(), w, h)?;
                let r = read_lidar_map(rp, *format, conv.as_ref(), w, h)?;
                println!(
                    "lidar: {} (left, {}), {} (right, {})",
                    lp.display(),
                    describe_density(&l),
                    rp.display(),
                    describe_density(&r)
                );
                (Some(l), Some(r))
            }
            LidarInput::Velodyne(vp) => {
                let Some(calib) = &calib else {
                    bail!(
                        "{}: projecting a Velodyne sweep needs --calib",
                        vp.display()
                    );
                };
                let conv = conv.expect("a calibration always gives a conversion");
                let points = read_velodyne(vp)?;
                let (l, r) = project_stereo_disparity(
                    &points,
                    calib,
                    w,
                    h,
                    &ProjectionOptions::default(),
                    conv,
                );
                println!(
                    "lidar: {} points from {}, projected: left (P2) {}, right (P3) {}",
                    points.len(),
                    vp.display(),
                    describe_density(&l),
                    describe_density(&r)
                );
                (Some(l), Some(r))
            }
        }
    };

    let input = StereoInput {
        left,
        right,
        left_sd,
        right_sd,
        calib,
        conv,
        gt_disp: None,
        gt_depth: None,
        offset: (0, 0),
        scale: 1.0,
        left_path: job.left.clone(),
    };
    let rect = job.crop.rect(w, h, &job.left)?;
    println!("crop: {}", describe_crop(rect.as_ref(), w, h));
    let input = match rect {
        Some(r) => input.crop(&r)?,
        None => input,
    };
    if let (Some(l), Some(r), Some(_)) = (&input.left_sd, &input.right_sd, rect) {
        println!(
            "lidar inside the crop: left {}, right {}",
            describe_density(l),
            describe_density(r)
        );
    }
    if let Some(l) = &input.left_sd {
        if l.valid_count() == 0 {
            eprintln!(
                "note: the left LiDAR map has no valid pixel inside the crop; the model runs on stereo alone"
            );
        }
    }
    Ok(input)
}

/// The frame, after the crop and at the scale the model runs at, must be at least MIN_SIDE on each side.
fn check_side(job: &InferJob, input: &StereoInput) -> Result<()> {
    let (w, h) = input.model_size();
    if w < MIN_SIDE || h < MIN_SIDE {
        bail!(
            "{}: the frame is {w}x{h}{}; the network needs at least {MIN_SIDE}x{MIN_SIDE}",
            job.left.display(),
            match (
                input.offset != (0, 0) || job.crop != CropArg::Full,
                input.scale != 1.0
            ) {
                (false, false) => "",
                (true, false) => " after the crop",
                (false, true) => " at --scale",
                (true, true) => " after the crop, at --scale",
            }
        );
    }
    Ok(())
}

/// A guard over every input a job names, also those the model ignores.
fn input_guard(job: &InferJob, weights: &Path) -> OutputGuard {
    let mut g = OutputGuard::new([job.left.as_path(), job.right.as_path(), weights]);
    match &job.lidar {
        LidarInput::None => {}
        LidarInput::Maps { left, right, .. } => {
            g.protect(left);
            g.protect(right);
        }
        LidarInput::Velodyne(v) => g.protect(v),
    }
    if let Some(c) = &job.calib {
        g.protect(c);
    }
    g
}
