//! `ccvnorm` / `ccvnorm demo`: the shipped KITTI frame (data/kitti/) through the shipped full model.

use std::path::PathBuf;

use anyhow::{bail, Result};

use super::common::{locate, CropArg, DeviceArgs, FocalConvention};
use super::infer::{run_job, InferJob, LidarInput};

/// The demo crops the bottom rows of KITTI like the authors' depth-completion test (256 rows), over the
/// widest multiple of 32 columns (1216 of 1242).
pub const DEMO_ROWS: u32 = 256;

/// Arguments of `ccvnorm demo` (also accepted with no subcommand).
#[derive(clap::Args, Clone, Debug, Default)]
pub struct DemoArgs {
    /// Weights (safetensors). Default: weights/ccvnorm_full.safetensors (the paper's full model).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Default: the bottom 256 rows x the leftmost 1216 columns (full width rounded down to 32).
    /// "full" runs the whole 1242x375 frame; WxH takes the bottom-left W x H window.
    #[arg(long)]
    pub crop: Option<CropArg>,
    /// Depth to disparity for the projected LiDAR: calib (f*B from calib.txt) or authors (0.54*f).
    #[arg(long, value_enum, default_value_t)]
    pub focal_convention: FocalConvention,
    #[command(flatten)]
    pub dev: DeviceArgs,
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let dir = locate("data/kitti");
    let files = ["left.png", "right.png", "velodyne.bin", "calib.txt"];
    for f in files {
        if !dir.join(f).exists() {
            bail!(
                "{}: demo input missing (the demo needs data/kitti/ with {}; run from the crate folder or \
                 keep the crate's data/ folder)",
                dir.join(f).display(),
                files.join(", ")
            );
        }
    }
    let crop = args
        .crop
        .unwrap_or(CropArg::BottomRows { height: DEMO_ROWS });
    println!(
        "demo: the KITTI frame in {} (stereo pair + Velodyne sweep projected with calib.txt), crop: {crop}",
        dir.display()
    );
    run_job(&InferJob {
        left: dir.join("left.png"),
        right: dir.join("right.png"),
        lidar: LidarInput::Velodyne(dir.join("velodyne.bin")),
        calib: Some(dir.join("calib.txt")),
        focal: args.focal_convention,
        crop,
        scale: ccvnorm::resample::ScaleArg::Fixed(1.0),
        max_scale: 2.0,
        weights: args.weights.clone(),
        dev: args.dev.clone(),
        min_confidence: None,
        out: args.out.clone(),
    })
}
