//! The data-set layouts `ccvnorm eval` reads: which files make a frame, and how a frame is loaded.
//!
//! - `kitti2015`: the KITTI Stereo 2015 `training/` folder plus the authors' LiDAR copies.
//! - `kitti-depth-completion`: one drive folder of KITTI Depth Completion (or a folder of drive folders),
//!   with the raw images merged in.
//! - `middlebury`: Middlebury scenes (or the project's `data/middlebury-motorcycle` layout) with LiDAR
//!   simulated from the ground truth by a sensor beside the camera ([`ccvnorm::holdout::simulate_sensor`]).
//! - `kitti-velodyne`: frames with a raw Velodyne sweep and no curated ground truth (the project's
//!   `data/kitti`): the sweep is split by area (`--holdout`), one part is the input, the held-out points are
//!   the ground truth.
//!
//! Finding the frames ([`discover`]) only lists paths; a missing or broken file fails its frame when it is
//! loaded (`super::load::load`), so one bad frame does not stop an evaluation.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use ccvnorm::holdout::HoldOut;
use ccvnorm::io::{self, load_calib, parse_raw_calib, read_raw_calib, StereoCalib};
use ccvnorm::resample::ScaleArg;

use super::common::CropArg;

/// `--layout`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// KITTI Stereo 2015 training: image_2/, image_3/, disp_noc_0/, velodyne_2/, velodyne_3/.
    Kitti2015,
    /// KITTI Depth Completion drive(s): image_02/, image_03/, proj_depth/{velodyne_raw,groundtruth}/.
    KittiDepthCompletion,
    /// Middlebury scenes: <scene>/im0.png, im1.png, disp0GT.pfm (LiDAR simulated from the GT).
    Middlebury,
    /// Frames of left.png, right.png, velodyne.bin, calib.txt (KITTI object format); the ground truth is
    /// the held-out part of the sweep (--holdout).
    KittiVelodyne,
}

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Layout::Kitti2015 => "kitti2015",
            Layout::KittiDepthCompletion => "kitti-depth-completion",
            Layout::Middlebury => "middlebury",
            Layout::KittiVelodyne => "kitti-velodyne",
        }
    }

    /// The default `--holdout`: area hold-out where the ground truth is the LiDAR itself, none elsewhere
    /// (every ground-truth pixel without an input point is scored).
    pub fn default_holdout(self) -> HoldOut {
        match self {
            Layout::KittiVelodyne => HoldOut::Tiles { size: 64, phase: 0 },
            _ => HoldOut::None,
        }
    }

    /// The `--scale` a layout's frames run at unless one is given: `auto` for Middlebury scenes, which
    /// are used at a fraction of their camera's resolution (quarter- and half-size: 7–60 px and
    /// 20–105 px of disparity, the images' detail per pixel that of a far larger frame), 1 for the KITTI
    /// layouts, whose frames come at their sensor's own resolution (on synthetic frames like them,
    /// enlarging the ones with small disparities made them worse; README.md, "Scale").
    pub fn default_scale(self) -> ScaleArg {
        match self {
            Layout::Middlebury => ScaleArg::Auto,
            Layout::Kitti2015 | Layout::KittiDepthCompletion | Layout::KittiVelodyne => {
                ScaleArg::Fixed(1.0)
            }
        }
    }

    /// The crop of spec §11.2 for the layout.
    pub fn default_crop(self) -> CropArg {
        match self {
            Layout::Kitti2015 => CropArg::Size {
                width: io::KITTI_2015_CROP.0,
                height: io::KITTI_2015_CROP.1,
            },
            Layout::KittiDepthCompletion => CropArg::Size {
                width: io::KITTI_DEPTH_COMPLETION_CROP.0,
                height: io::KITTI_DEPTH_COMPLETION_CROP.1,
            },
            Layout::Middlebury => CropArg::Full,
            Layout::KittiVelodyne => CropArg::Full,
        }
    }
}

/// A calibration on disk.
#[derive(Clone, Debug)]
pub enum CalibFiles {
    /// KITTI object format (`calib/NNNNNN.txt`), or whatever [`load_calib`] accepts (`--calib`).
    Any(PathBuf),
    /// KITTI raw `calib_cam_to_cam` (P_rect_02, P_rect_03, R_rect_00), with its `calib_velo_to_cam` when
    /// present (only the projections are needed to convert depth to disparity).
    Raw { cam: PathBuf, velo: Option<PathBuf> },
}

impl CalibFiles {
    fn paths(&self) -> Vec<PathBuf> {
        match self {
            CalibFiles::Any(p) => vec![p.clone()],
            CalibFiles::Raw { cam, velo } => {
                std::iter::once(cam.clone()).chain(velo.clone()).collect()
            }
        }
    }

    pub(super) fn load(&self) -> Result<StereoCalib> {
        Ok(match self {
            CalibFiles::Any(p) => load_calib(p)?,
            CalibFiles::Raw { cam, velo: Some(v) } => read_raw_calib(cam, v)?,
            CalibFiles::Raw { cam, velo: None } => {
                let text = std::fs::read_to_string(cam)
                    .with_context(|| format!("{}: cannot read the calibration", cam.display()))?;
                // Without calib_velo_to_cam only P2/P3 matter here; an identity Velodyne transform stands in.
                let identity = "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n";
                parse_raw_calib(&text, cam, identity, Path::new("(no calib_velo_to_cam)"))?
            }
        })
    }
}

/// Where a frame's LiDAR comes from.
#[derive(Clone, Debug)]
pub enum LidarFiles {
    /// Left and right sparse maps (KITTI 16-bit PNG).
    Maps { left: PathBuf, right: PathBuf },
    /// Sampled from the left ground truth (Middlebury).
    FromGroundTruth,
    /// A Velodyne sweep (KITTI .bin), projected with the frame's calibration.
    Velodyne(PathBuf),
}

/// The files of one frame.
#[derive(Clone, Debug)]
pub struct FrameFiles {
    pub name: String,
    pub left: PathBuf,
    pub right: PathBuf,
    pub lidar: LidarFiles,
    /// Ground-truth disparity (px; KITTI PNG or PFM).
    pub gt_disp: Option<PathBuf>,
    /// Ground-truth depth (m; KITTI PNG).
    pub gt_depth: Option<PathBuf>,
    pub calib: Option<CalibFiles>,
}

impl FrameFiles {
    /// Every file the frame reads (outputs must not overwrite any).
    pub fn inputs(&self) -> Vec<PathBuf> {
        let mut v = vec![self.left.clone(), self.right.clone()];
        match &self.lidar {
            LidarFiles::Maps { left, right } => {
                v.push(left.clone());
                v.push(right.clone());
            }
            LidarFiles::Velodyne(p) => v.push(p.clone()),
            LidarFiles::FromGroundTruth => {}
        }
        v.extend(self.gt_disp.clone());
        v.extend(self.gt_depth.clone());
        if let Some(c) = &self.calib {
            v.extend(c.paths());
        }
        v
    }
}

/// What [`discover`] found: the frames, and notes for the user.
pub struct Discovery {
    pub frames: Vec<FrameFiles>,
    pub notes: Vec<String>,
}

/// Lists the frames of a data set. Fails only when the folder does not look like the layout at all.
pub fn discover(
    layout: Layout,
    dir: &Path,
    calib: Option<&Path>,
    uses_lidar: bool,
) -> Result<Discovery> {
    if !dir.is_dir() {
        bail!("{}: data-set folder not found", dir.display());
    }
    let calib = calib.map(|p| CalibFiles::Any(p.to_path_buf()));
    match layout {
        Layout::Kitti2015 => kitti2015(dir, calib, uses_lidar),
        Layout::KittiDepthCompletion => depth_completion(dir, calib),
        Layout::Middlebury => middlebury(dir),
        Layout::KittiVelodyne => kitti_velodyne(dir, calib),
    }
}

/// Whether `d` holds one kitti-velodyne frame.
fn velodyne_frame(d: &Path) -> bool {
    ["left.png", "right.png", "velodyne.bin"]
        .iter()
        .all(|f| d.join(f).is_file())
}

fn kitti_velodyne(dir: &Path, calib: Option<CalibFiles>) -> Result<Discovery> {
    let mut found: Vec<(String, PathBuf)> = Vec::new();
    if velodyne_frame(dir) {
        let name = dir
            .canonicalize()
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "frame".into());
        found.push((name, dir.to_path_buf()));
    } else {
        let mut v: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && velodyne_frame(p))
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), p))
            .collect();
        v.sort();
        found = v;
    }
    if found.is_empty() {
        bail!(
            "{}: no frame found; the kitti-velodyne layout expects left.png, right.png, velodyne.bin and \
             calib.txt, in this folder or its sub-folders",
            dir.display()
        );
    }
    let frames = found
        .into_iter()
        .map(|(name, d)| FrameFiles {
            name,
            left: d.join("left.png"),
            right: d.join("right.png"),
            lidar: LidarFiles::Velodyne(d.join("velodyne.bin")),
            gt_disp: None,
            gt_depth: None,
            calib: Some(
                calib
                    .clone()
                    .unwrap_or_else(|| CalibFiles::Any(d.join("calib.txt"))),
            ),
        })
        .collect();
    Ok(Discovery {
        frames,
        notes: vec![
            "kitti-velodyne: the ground truth is the held-out part of each sweep (single-sweep LiDAR, \
             noisy; not KITTI's curated ground truth)"
                .into(),
        ],
    })
}

/// Sorted `*.png` file names in `dir` (ending in `suffix`).
fn pngs(dir: &Path, suffix: &str) -> Result<Vec<String>> {
    let rd = std::fs::read_dir(dir).with_context(|| format!("{}: cannot list", dir.display()))?;
    let mut names: Vec<String> = rd
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_file())
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter(|n| n.ends_with(suffix) && n.to_ascii_lowercase().ends_with(".png"))
        .collect();
    names.sort();
    Ok(names)
}

fn first_existing(cands: &[PathBuf]) -> Option<PathBuf> {
    cands.iter().find(|p| p.exists()).cloned()
}

fn kitti2015(dir: &Path, calib: Option<CalibFiles>, uses_lidar: bool) -> Result<Discovery> {
    let root = if !dir.join("image_2").is_dir() && dir.join("training/image_2").is_dir() {
        dir.join("training")
    } else {
        dir.to_path_buf()
    };
    let img2 = root.join("image_2");
    if !img2.is_dir() {
        bail!(
            "{}: not found; the kitti2015 layout expects image_2/, image_3/, disp_noc_0/ (and velodyne_2/, \
             velodyne_3/ for LiDAR models) under {}",
            img2.display(),
            dir.display()
        );
    }
    if !root.join("disp_noc_0").is_dir() {
        bail!(
            "{}: ground-truth folder not found (kitti2015 evaluates against disp_noc_0/*_10.png)",
            root.join("disp_noc_0").display()
        );
    }
    if uses_lidar && !root.join("velodyne_2").is_dir() {
        bail!(
            "{}: LiDAR folder not found (the model uses LiDAR; the authors' misc/copy_lidar_file.py makes \
             velodyne_2/ and velodyne_3/ from KITTI depth completion's velodyne_raw)",
            root.join("velodyne_2").display()
        );
    }
    let mut frames = Vec::new();
    let mut no_lidar = 0usize;
    for name in pngs(&img2, "_10.png")? {
        let stem = name.trim_end_matches(".png").to_string();
        let id = stem.trim_end_matches("_10").to_string();
        let lidar_of = |v: &str| {
            let c = [
                root.join(v).join(&name),
                root.join(v).join(format!("{id}.png")),
            ];
            first_existing(&c).unwrap_or_else(|| c[0].clone())
        };
        let (ll, lr) = (lidar_of("velodyne_2"), lidar_of("velodyne_3"));
        if uses_lidar && !ll.exists() && !lr.exists() {
            // as in the paper: only the 142 frames that map to a raw drive have LiDAR
            no_lidar += 1;
            continue;
        }
        let frame_calib = calib.clone().or_else(|| {
            let cam = root.join("calib_cam_to_cam").join(format!("{id}.txt"));
            let velo = root.join("calib_velo_to_cam").join(format!("{id}.txt"));
            let obj = root.join("calib").join(format!("{id}.txt"));
            if cam.exists() {
                Some(CalibFiles::Raw {
                    cam,
                    velo: velo.exists().then_some(velo),
                })
            } else if obj.exists() {
                Some(CalibFiles::Any(obj))
            } else {
                None
            }
        });
        frames.push(FrameFiles {
            name: stem.clone(),
            left: img2.join(&name),
            right: root.join("image_3").join(&name),
            lidar: LidarFiles::Maps {
                left: ll,
                right: lr,
            },
            gt_disp: Some(root.join("disp_noc_0").join(&name)),
            gt_depth: None,
            calib: frame_calib,
        });
    }
    let mut notes = Vec::new();
    if no_lidar > 0 {
        notes.push(format!(
            "{no_lidar} frame{} no velodyne_2/velodyne_3 map and {} left out, as in the paper \
             (142 of the 200 KITTI 2015 training frames have LiDAR)",
            if no_lidar == 1 { " has" } else { "s have" },
            if no_lidar == 1 { "is" } else { "are" }
        ));
    }
    Ok(Discovery { frames, notes })
}

fn depth_completion(dir: &Path, calib: Option<CalibFiles>) -> Result<Discovery> {
    let drives: Vec<PathBuf> = if dir.join("proj_depth").is_dir() {
        vec![dir.to_path_buf()]
    } else {
        let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.join("proj_depth").is_dir())
            .collect();
        v.sort();
        v
    };
    if drives.is_empty() {
        bail!(
            "{}: no proj_depth/ folder here or in any sub-folder; the kitti-depth-completion layout expects \
             a drive folder with image_02/, image_03/, proj_depth/velodyne_raw/image_0{{2,3}}/ and \
             proj_depth/groundtruth/image_02/",
            dir.display()
        );
    }
    let single = drives.len() == 1 && drives[0] == dir;
    let mut frames = Vec::new();
    let mut notes = Vec::new();
    for drive in &drives {
        let gt_dir = drive.join("proj_depth/groundtruth/image_02");
        if !gt_dir.is_dir() {
            notes.push(format!(
                "{}: no ground truth; drive left out",
                gt_dir.display()
            ));
            continue;
        }
        let drive_calib = calib.clone().or_else(|| {
            let parent = drive.parent().unwrap_or(drive);
            for base in [drive.as_path(), parent, dir] {
                let cam = base.join("calib_cam_to_cam.txt");
                if cam.exists() {
                    let velo = base.join("calib_velo_to_cam.txt");
                    return Some(CalibFiles::Raw {
                        cam,
                        velo: velo.exists().then_some(velo),
                    });
                }
            }
            [drive.join("calib.txt"), dir.join("calib.txt")]
                .into_iter()
                .find(|p| p.exists())
                .map(CalibFiles::Any)
        });
        let image = |cam: &str, name: &str| {
            let c = [
                drive.join(cam).join("data").join(name),
                drive.join(cam).join(name),
            ];
            first_existing(&c).unwrap_or_else(|| c[0].clone())
        };
        for name in pngs(&gt_dir, ".png")? {
            let stem = name.trim_end_matches(".png");
            let label = if single {
                stem.to_string()
            } else {
                format!(
                    "{}/{stem}",
                    drive.file_name().unwrap_or_default().to_string_lossy()
                )
            };
            frames.push(FrameFiles {
                name: label,
                left: image("image_02", &name),
                right: image("image_03", &name),
                lidar: LidarFiles::Maps {
                    left: drive.join("proj_depth/velodyne_raw/image_02").join(&name),
                    right: drive.join("proj_depth/velodyne_raw/image_03").join(&name),
                },
                gt_disp: None,
                gt_depth: Some(gt_dir.join(&name)),
                calib: drive_calib.clone(),
            });
        }
    }
    Ok(Discovery { frames, notes })
}

/// (left, right, ground truth) file names of one Middlebury scene folder, when it is one.
fn middlebury_scene(d: &Path) -> Option<(PathBuf, PathBuf, PathBuf)> {
    for (l, r) in [("im0.png", "im1.png"), ("left.png", "right.png")] {
        if d.join(l).is_file() {
            let gts = [
                "disp0GT.pfm",
                "disp0.pfm",
                "disp_gt.pfm",
                "disp0GT.png",
                "disp_gt.png",
            ]
            .map(|g| d.join(g));
            let gt = first_existing(&gts).unwrap_or_else(|| gts[0].clone());
            return Some((d.join(l), d.join(r), gt));
        }
    }
    None
}

fn middlebury(dir: &Path) -> Result<Discovery> {
    let mut scenes: Vec<(String, PathBuf)> = Vec::new();
    if middlebury_scene(dir).is_some() {
        let name = dir
            .canonicalize()
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "scene".into());
        scenes.push((name, dir.to_path_buf()));
    } else {
        let mut v: Vec<(String, PathBuf)> = std::fs::read_dir(dir)
            .with_context(|| format!("{}: cannot list", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir() && middlebury_scene(p).is_some())
            .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), p))
            .collect();
        v.sort();
        scenes = v;
    }
    if scenes.is_empty() {
        bail!(
            "{}: no scene found; the middlebury layout expects <scene>/im0.png, im1.png, disp0GT.pfm (or \
             left.png, right.png, disp_gt.pfm), in this folder or its sub-folders",
            dir.display()
        );
    }
    let frames = scenes
        .into_iter()
        .map(|(name, d)| {
            let (left, right, gt) = middlebury_scene(&d).expect("checked above");
            FrameFiles {
                name,
                left,
                right,
                lidar: LidarFiles::FromGroundTruth,
                gt_disp: Some(gt),
                gt_depth: None,
                calib: None,
            }
        })
        .collect();
    Ok(Discovery {
        frames,
        notes: vec![
            "middlebury: LiDAR is simulated from the ground truth by a sensor beside the camera (beams, \
             parallax, range noise, dropouts, outliers; ~5% of pixels, deterministic)"
                .into(),
        ],
    })
}
