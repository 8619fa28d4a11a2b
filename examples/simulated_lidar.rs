//! Writes the LiDAR that `ccvnorm eval --layout middlebury` simulates from a dense ground truth (the
//! sensor of `ccvnorm::holdout::simulate_sensor` with its default parameters: beside and above the left
//! camera, range noise, dropouts, outliers), as PFM disparity maps of the left and right views (0 = no
//! point), so that the input a model gets on a Middlebury frame can be inspected or scored on its own
//! (`tools/edge_agreement.py` does).
//!
//! cargo run --release --example simulated_lidar -- GT.pfm|GT.png LEFT_OUT.pfm [RIGHT_OUT.pfm]

use anyhow::{Context, Result};
use ccvnorm::holdout::{simulate_sensor, SensorParams};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: simulated_lidar GT.pfm|GT.png LEFT_OUT.pfm [RIGHT_OUT.pfm]";
    let gt_path = args.get(1).context(usage)?;
    let left_out = args.get(2).context(usage)?;
    // the io errors name the file and the fault
    let gt = ccvnorm::io::read_disparity(gt_path)?;
    let (left, right) = simulate_sensor(&gt, &SensorParams::default());
    ccvnorm::io::write_pfm(left_out, &left)?;
    if let Some(right_out) = args.get(3) {
        ccvnorm::io::write_pfm(right_out, &right)?;
    }
    println!(
        "{gt_path}: {} left and {} right points",
        left.valid_count(),
        right.valid_count()
    );
    Ok(())
}
