//! Builds a one-frame kitti2015-layout folder from the shipped KITTI frame for a held-out-LiDAR
//! evaluation: the Velodyne points are split by index into an input part (a fraction `keep` of the even
//! points, projected into both views as the network's LiDAR) and the odd points, projected into the left
//! view as ground truth. `ccvnorm eval --layout kitti2015 --lidar-format disparity` then scores a model on
//! LiDAR it never saw.
//!
//! cargo run --release --example kitti_split -- OUT_DIR [KEEP=1.0]

use anyhow::Result;
use ccvnorm::io::{self, Camera, DepthToDisparity, ProjectionOptions};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let out = std::path::PathBuf::from(args.get(1).expect("usage: kitti_split OUT_DIR [KEEP]"));
    let keep: f64 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1.0);
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/kitti");
    let pts = io::read_velodyne(data.join("velodyne.bin"))?;
    let calib = io::load_calib(data.join("calib.txt"))?;
    let left = io::read_rgb(data.join("left.png"))?;
    let (w, h) = (left.width, left.height);
    let even: Vec<_> = pts.iter().step_by(2).copied().collect();
    let n_in = (even.len() as f64 * keep).round() as usize;
    // a deterministic spread-out subset of the even points
    let input: Vec<_> = (0..n_in)
        .map(|i| even[i * even.len() / n_in.max(1)])
        .collect();
    let held: Vec<_> = pts.iter().skip(1).step_by(2).copied().collect();
    let opts = ProjectionOptions::default();
    let conv = DepthToDisparity::from_calib(&calib);
    for d in [
        "image_2",
        "image_3",
        "disp_noc_0",
        "velodyne_2",
        "velodyne_3",
        "calib",
    ] {
        std::fs::create_dir_all(out.join(d))?;
    }
    std::fs::copy(data.join("left.png"), out.join("image_2/000000_10.png"))?;
    std::fs::copy(data.join("right.png"), out.join("image_3/000000_10.png"))?;
    std::fs::copy(data.join("calib.txt"), out.join("calib/000000.txt"))?;
    let gt = io::project_disparity(&held, &calib, Camera::Left, w, h, &opts, conv);
    io::write_kitti_png(out.join("disp_noc_0/000000_10.png"), &gt)?;
    let (l, r) = io::project_stereo_disparity(&input, &calib, w, h, &opts, conv);
    io::write_kitti_png(out.join("velodyne_2/000000_10.png"), &l)?;
    io::write_kitti_png(out.join("velodyne_3/000000_10.png"), &r)?;
    println!(
        "{}: input {} points ({} px left), held-out {} points ({} px)",
        out.display(),
        input.len(),
        l.valid_count(),
        held.len(),
        gt.valid_count()
    );
    Ok(())
}
