//! `ccvnorm infer --sequence DIR`: a drive (or a folder of numbered frames) streamed through one engine.
//! A loader thread reads, projects and crops frame i+1 while the device runs frame i, and frame i+1 is
//! submitted (uploaded) before frame i is collected. Each frame's outputs go to OUT/disparity/,
//! OUT/confidence/ and OUT/depth/; a bad frame is reported and skipped. At the end: latency (submit to
//! result) and interval (between results) percentiles.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ccvnorm::confidence;
use ccvnorm::io::{
    self, encode_kitti_png, load_calib, project_stereo_disparity, read_velodyne, DepthToDisparity,
    DispMap, OutputGuard, ProjectionOptions, StereoCalib,
};
use ccvnorm::model::Engine;
use ccvnorm::resample::ScaleArg;
use indicatif::{ProgressBar, ProgressStyle};

use super::common::{
    conversion, describe_spec, peek_spec, read_pair, resolve_weights, StereoInput,
};
use super::infer::InferArgs;
use super::scale::choose_scale;

/// One frame of a sequence.
#[derive(Clone, Debug)]
pub struct SeqFrame {
    pub name: String,
    pub left: PathBuf,
    pub right: PathBuf,
    pub velodyne: Option<PathBuf>,
}

/// The frames of `dir` in name order, the calibration path the layout implies, and the layout's name.
///
/// - KITTI raw drive: `image_02/data/*.png`, `image_03/data/<same>`, `velodyne_points/data/<stem>.bin`;
///   calibration `calib_cam_to_cam.txt` + `calib_velo_to_cam.txt` in the drive's date folder (the parent)
///   or the drive folder itself.
/// - Numbered frames: `left/*.{png,jpg}`, `right/<same>`, `velodyne/<stem>.bin`; calibration `calib.txt`
///   (object format) or the raw pair in DIR.
pub fn discover(dir: &Path) -> Result<(Vec<SeqFrame>, Option<PathBuf>, &'static str)> {
    let raw = dir.join("image_02").join("data");
    let (ldir, rdir, vdir, what) = if raw.is_dir() {
        (
            raw,
            dir.join("image_03").join("data"),
            dir.join("velodyne_points").join("data"),
            "KITTI raw drive",
        )
    } else if dir.join("left").is_dir() {
        (
            dir.join("left"),
            dir.join("right"),
            dir.join("velodyne"),
            "numbered frames",
        )
    } else {
        bail!(
            "{}: not a sequence folder: expected a KITTI raw drive (image_02/data, image_03/data, \
             velodyne_points/data) or numbered frames (left/, right/, velodyne/)",
            dir.display()
        );
    };
    let mut names: Vec<String> = std::fs::read_dir(&ldir)
        .with_context(|| format!("{}: cannot list the left images", ldir.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| {
            let l = n.to_ascii_lowercase();
            l.ends_with(".png") || l.ends_with(".jpg") || l.ends_with(".jpeg")
        })
        .collect();
    names.sort();
    if names.is_empty() {
        bail!("{}: no PNG or JPEG images", ldir.display());
    }
    let frames = names
        .into_iter()
        .map(|n| {
            let stem = Path::new(&n)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let v = vdir.join(format!("{stem}.bin"));
            SeqFrame {
                left: ldir.join(&n),
                right: rdir.join(&n),
                velodyne: vdir.is_dir().then_some(v),
                name: stem,
            }
        })
        .collect();
    let has_pair = |d: &Path| d.join(io::calib::RAW_CAM_TO_CAM).is_file();
    let calib = if has_pair(dir) {
        Some(dir.to_path_buf())
    } else if let Some(p) = dir.parent().filter(|p| has_pair(p)) {
        Some(p.to_path_buf())
    } else if dir.join("calib.txt").is_file() {
        Some(dir.join("calib.txt"))
    } else {
        None
    };
    Ok((frames, calib, what))
}

/// Reads one frame: images, the Velodyne sweep projected on the full frame, then the crop.
fn load_frame(
    f: &SeqFrame,
    calib: Option<&StereoCalib>,
    conv: Option<DepthToDisparity>,
    uses_lidar: bool,
    crop: super::common::CropArg,
) -> Result<StereoInput> {
    let (left, right) = read_pair(&f.left, &f.right)?;
    let (w, h) = (left.width, left.height);
    let (left_sd, right_sd) = if uses_lidar {
        let Some(v) = &f.velodyne else {
            bail!("frame {}: no velodyne folder beside the images", f.name);
        };
        let (Some(c), Some(conv)) = (calib, conv) else {
            bail!("projecting {} needs a calibration", v.display());
        };
        let pts = read_velodyne(v)?;
        let (l, r) = project_stereo_disparity(&pts, c, w, h, &ProjectionOptions::default(), conv);
        (Some(l), Some(r))
    } else {
        (None, None)
    };
    let input = StereoInput {
        left,
        right,
        left_sd,
        right_sd,
        calib: calib.cloned(),
        conv,
        gt_disp: None,
        gt_depth: None,
        offset: (0, 0),
        scale: 1.0,
        left_path: f.left.clone(),
    };
    Ok(match crop.rect(w, h, &f.left)? {
        Some(r) => input.crop(&r)?,
        None => input,
    })
}

/// p-quantile (nearest rank) of sorted seconds, in ms.
fn pct(sorted: &[f64], p: f64) -> f64 {
    let i = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i] * 1e3
}

/// "p50 12.3 ms, p90 14.0 ms, max 20.1 ms" of seconds.
pub fn percentiles(v: &[f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    format!(
        "p50 {:.1} ms, p90 {:.1} ms, max {:.1} ms",
        pct(&s, 0.5),
        pct(&s, 0.9),
        s[s.len() - 1] * 1e3
    )
}

struct InFlight {
    name: String,
    input: StereoInput,
    ticket: ccvnorm::model::Ticket,
    submitted: Instant,
}

/// What `run` needs before the first frame: the frames, their calibration and conversion, the
/// protected inputs and the created output folders.
struct Setup {
    weights: PathBuf,
    frames: Vec<SeqFrame>,
    calib: Option<StereoCalib>,
    conv: Option<DepthToDisparity>,
    uses_lidar: bool,
    guard: OutputGuard,
    dirs: Vec<PathBuf>,
}

fn prepare(a: &InferArgs, dir: &Path) -> Result<Setup> {
    let weights = resolve_weights(a.weights.as_deref())?;
    let spec = peek_spec(&weights)?;
    println!("model: {} from {}", describe_spec(&spec), weights.display());
    let (frames, found_calib, what) = discover(dir)?;
    let calib_path = a.calib.clone().or(found_calib);
    let calib = match &calib_path {
        Some(p) => Some(load_calib(p).context("reading the calibration")?),
        None => None,
    };
    let uses_lidar = spec.variant.uses_lidar();
    if uses_lidar && calib.is_none() {
        bail!(
            "{}: no calibration found (calib_cam_to_cam.txt + calib_velo_to_cam.txt in the drive's date \
             folder, or calib.txt): give --calib",
            dir.display()
        );
    }
    println!(
        "sequence: {} ({what}), {} frames{}",
        dir.display(),
        frames.len(),
        calib_path
            .as_ref()
            .map(|p| format!(", calibration {}", p.display()))
            .unwrap_or_default()
    );
    // the conversion needs the image width; every frame of a drive has the same
    let first_w = io::read_rgb(&frames[0].left)
        .map(|i| i.width)
        .unwrap_or(1242);
    let conv = conversion(a.focal_convention, calib.as_ref(), first_w)?;
    if let Some((_, w)) = &conv {
        println!("depth<->disparity: {w}");
    }
    let conv = conv.map(|c| c.0);

    let mut guard = OutputGuard::new([weights.as_path()]);
    for f in &frames {
        guard.protect(&f.left);
        guard.protect(&f.right);
        if let Some(v) = &f.velodyne {
            guard.protect(v);
        }
    }
    let sub = |s: &str| a.out.join(s);
    let mut dirs = vec![sub("disparity"), sub("confidence")];
    if conv.is_some() {
        dirs.push(sub("depth"));
    }
    for d in &dirs {
        std::fs::create_dir_all(d)
            .with_context(|| format!("{}: cannot create the output folder", d.display()))?;
    }
    Ok(Setup {
        weights,
        frames,
        calib,
        conv,
        uses_lidar,
        guard,
        dirs,
    })
}

/// The loader thread: reads frame after frame into a channel that holds one (so it runs one frame
/// ahead of the frame being submitted).
type Loaded = (String, Result<StereoInput>);

fn spawn_loader(a: &InferArgs, s: &Setup) -> (mpsc::Receiver<Loaded>, std::thread::JoinHandle<()>) {
    let (tx, rx) = mpsc::sync_channel::<Loaded>(1);
    let frames = s.frames.clone();
    let (calib, conv, uses_lidar, crop) = (s.calib, s.conv, s.uses_lidar, a.crop);
    let handle = std::thread::spawn(move || {
        for f in &frames {
            let r = load_frame(f, calib.as_ref(), conv, uses_lidar, crop)
                .with_context(|| format!("frame {}", f.name));
            if tx.send((f.name.clone(), r)).is_err() {
                break;
            }
        }
    });
    (rx, handle)
}

/// The frames in flight and what became of the finished ones.
struct Stream<'a> {
    a: &'a InferArgs,
    guard: &'a OutputGuard,
    pb: ProgressBar,
    t0: Instant,
    inflight: VecDeque<InFlight>,
    failed: Vec<(String, String)>,
    latency: Vec<f64>,
    done: Vec<Instant>,
}

impl<'a> Stream<'a> {
    fn new(a: &'a InferArgs, guard: &'a OutputGuard, frames: usize) -> Self {
        let pb = ProgressBar::new(frames as u64);
        pb.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} frames, {msg}",
            )
            .expect("valid template"),
        );
        Stream {
            a,
            guard,
            pb,
            t0: Instant::now(),
            inflight: VecDeque::new(),
            failed: Vec::new(),
            latency: Vec::new(),
            done: Vec::new(),
        }
    }

    fn fail(&mut self, name: &str, e: anyhow::Error) {
        let msg = format!("{e:#}");
        self.pb
            .suspend(|| eprintln!("frame {name}: FAILED (skipped): {msg}"));
        self.failed.push((name.to_string(), msg));
        self.pb.inc(1);
    }

    fn submit(&mut self, engine: &mut Engine, name: String, loaded: Result<StereoInput>) {
        let input = match loaded {
            Ok(i) => i,
            Err(e) => return self.fail(&name, e),
        };
        let submitted = Instant::now();
        match input.submit(engine) {
            Ok(ticket) => self.inflight.push_back(InFlight {
                name,
                input,
                ticket,
                submitted,
            }),
            Err(e) => self.fail(&name, e),
        }
    }

    /// Collects and writes the oldest frames until at most `keep` are in flight.
    fn drain(&mut self, engine: &mut Engine, keep: usize) {
        while self.inflight.len() > keep {
            let f = self.inflight.pop_front().expect("a frame in flight");
            let name = f.name.clone();
            if let Err(e) = self.finish(f, engine) {
                self.fail(&name, e);
            }
        }
    }

    fn finish(&mut self, f: InFlight, engine: &mut Engine) -> Result<()> {
        let (disp, conf) = f.input.collect(engine, f.ticket)?;
        let now = Instant::now();
        self.latency.push((now - f.submitted).as_secs_f64());
        self.done.push(now);
        write_frame(self.a, self.guard, &f.name, &f.input, disp.data, &conf)?;
        self.pb.inc(1);
        let n = self.done.len();
        self.pb.set_message(format!(
            "{:.2} frames/s",
            n as f64 / (now - self.t0).as_secs_f64().max(1e-9)
        ));
        Ok(())
    }

    /// The summary lines; an error listing the failed frames if there were any.
    fn report(self, frames: usize, dirs: &[PathBuf]) -> Result<()> {
        self.pb.finish_and_clear();
        let total = self.t0.elapsed();
        let intervals: Vec<f64> = self
            .done
            .windows(2)
            .map(|w| (w[1] - w[0]).as_secs_f64())
            .collect();
        let ok = self.latency.len();
        println!(
            "{ok} of {frames} frames in {:.2?} ({:.2} frames/s); outputs in {}",
            total,
            ok as f64 / total.as_secs_f64().max(1e-9),
            dirs.iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        if let Some(first) = self.latency.first() {
            println!(
                "first frame: {:.1} ms (includes pipeline compilation)",
                first * 1e3
            );
            println!(
                "latency (submit to result), frames 2..: {}",
                percentiles(&self.latency[1..])
            );
            println!("interval (between results): {}", percentiles(&intervals));
        }
        if !self.failed.is_empty() {
            bail!(
                "{} of {frames} frames failed and were skipped: {}",
                self.failed.len(),
                self.failed
                    .iter()
                    .map(|f| f.0.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
        Ok(())
    }
}

/// `ccvnorm infer --sequence DIR`.
pub fn run(a: &InferArgs, dir: &Path) -> Result<()> {
    let setup = prepare(a, dir)?;
    let gpu = a.dev.open()?;
    let mut engine = a.dev.engine(gpu, &setup.weights)?;
    let (rx, loader) = spawn_loader(a, &setup);
    let mut stream = Stream::new(a, &setup.guard, setup.frames.len());
    // `auto` in a stream: chosen once, on the first frame that loads (as `infer` chooses for one
    // frame: from its LiDAR or a first pass, lowered to what the device holds), and kept, so that
    // every frame runs on the same plan
    let mut scale = match a.scale {
        ScaleArg::Fixed(s) => Some(s),
        ScaleArg::Auto => None,
    };
    for (name, loaded) in rx {
        let loaded = loaded.and_then(|mut i| {
            match scale {
                Some(s) => i.scale = s,
                None => {
                    let c = choose_scale(&mut i, a.scale, a.max_scale, &mut engine)
                        .context("choosing --scale auto")?;
                    let note = c.note.unwrap_or_default();
                    stream.pb.suspend(|| {
                        println!("scale: {note}; for the whole sequence (chosen on frame {name})")
                    });
                    scale = Some(i.scale);
                }
            }
            Ok(i)
        });
        stream.submit(&mut engine, name, loaded);
        // frame i+1 is uploaded and queued; now wait for frame i
        stream.drain(&mut engine, 1);
    }
    stream.drain(&mut engine, 0);
    loader.join().expect("loader thread");
    stream.report(setup.frames.len(), &setup.dirs)
}

/// OUT/disparity/<name>.png (KITTI 16-bit, --min-confidence applied), OUT/confidence/<name>.png,
/// OUT/depth/<name>.png (when a conversion is known).
fn write_frame(
    a: &InferArgs,
    guard: &OutputGuard,
    name: &str,
    input: &StereoInput,
    disparity: Vec<f32>,
    conf: &[f32],
) -> Result<()> {
    let mut disp = DispMap {
        width: input.width(),
        height: input.height(),
        data: disparity,
    };
    if let Some(min) = a.min_confidence {
        confidence::mask_below(&mut disp, conf, min);
    }
    let file = format!("{name}.png");
    let p = a.out.join("disparity").join(&file);
    guard.write(&p, &encode_kitti_png(&disp, &p)?)?;
    let p = a.out.join("confidence").join(&file);
    guard.write(
        &p,
        &confidence::encode_png(disp.width, disp.height, conf, &p)?,
    )?;
    if let Some(conv) = &input.conv {
        let p = a.out.join("depth").join(&file);
        guard.write(&p, &encode_kitti_png(&conv.disp_map_to_depth(&disp), &p)?)?;
    }
    Ok(())
}
