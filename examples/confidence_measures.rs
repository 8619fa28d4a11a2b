//! Which confidence measure of the soft-argmin's distribution ranks the errors best? Runs frame
//! `000000_10` of a kitti2015-layout folder (`image_2/`, `image_3/`, LiDAR **disparity** maps in
//! `velodyne_2/` and `velodyne_3/`, ground truth in `disp_noc_0/`) at a bottom-left crop with a debug plan
//! (which keeps l37's cost volume), computes several per-pixel measures of the softmax over the 192
//! levels on the host, and prints each one's sparsification curve against the ground truth
//! (|disparity − GT disparity|, px, at every valid GT pixel), beside the engine's own confidence map.
//! The README's comparison was made on the KITTI frame split by alternating Velodyne points (even points
//! in, odd points as GT), the split main's `kitti_split` example wrote before it was removed.
//!
//! cargo run --release --example confidence_measures -- DIR [WxH=1216x352] [WEIGHTS]

use anyhow::{Context, Result};
use ccvnorm::confidence::{sparsification, Sparsification};
use ccvnorm::gpu::{Gpu, GpuOptions};
use ccvnorm::io::{self, CropRect};
use ccvnorm::model::{Engine, Frame};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::PathBuf::from(
        args.get(1)
            .context("usage: confidence_measures DIR [WxH] [WEIGHTS]")?,
    );
    let (cw, ch) = match args.get(2) {
        Some(s) => {
            let (a, b) = s.split_once('x').context("WxH")?;
            (a.parse::<u32>()?, b.parse::<u32>()?)
        }
        None => (1216, 352),
    };
    let weights = args
        .get(3)
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("weights/ccvnorm_full.safetensors")
        });
    let name = "000000_10.png";
    let left = io::read_rgb(dir.join("image_2").join(name))?;
    let right = io::read_rgb(dir.join("image_3").join(name))?;
    let ll = io::read_kitti_png(dir.join("velodyne_2").join(name))?;
    let lr = io::read_kitti_png(dir.join("velodyne_3").join(name))?;
    let gt = io::read_kitti_png(dir.join("disp_noc_0").join(name))?;
    let rect = CropRect::bottom_left(left.width, left.height, cw, ch, &dir)?;
    let p = dir.as_path();
    let (left, right) = (left.crop(&rect, p)?, right.crop(&rect, p)?);
    let (ll, lr, gt) = (ll.crop(&rect, p)?, lr.crop(&rect, p)?, gt.crop(&rect, p)?);

    let gpu = Gpu::new(&GpuOptions::default())?;
    let mut engine = Engine::from_file(gpu, &weights)?;
    let frame = Frame {
        width: cw,
        height: ch,
        left_rgb: &left.data,
        right_rgb: &right.data,
        left_sd: Some(&ll.data),
        right_sd: Some(&lr.data),
    };
    let prod = engine.infer_output(&frame)?;
    let (disp, dumps) = engine.debug_run(&frame)?;
    let cost = dumps
        .iter()
        .find(|d| d.name == "l37")
        .context("no l37 tensor in the debug dump")?;
    let conf_dbg = &dumps
        .iter()
        .find(|d| d.name == "confidence")
        .context("confidence")?
        .data;
    let (d, hp, wp) = (cost.shape[2], cost.shape[3], cost.shape[4]);
    let (h, w) = (ch as usize, cw as usize);
    println!("cost volume {d}x{hp}x{wp}, output {w}x{h}");

    let names = [
        "mode mass ±1",
        "mode mass ±2",
        "mode mass ±3",
        "mode mass ±4",
        "peak probability",
        "-std",
        "-entropy",
        "estimate mass ±2 (two passes)",
        "mode mass ±2, 0 if |E-mode|>2",
        "erf(2/(std sqrt2)) (engine)",
    ];
    let mut m = vec![vec![0f32; h * w]; names.len()];
    let mut p = vec![0f64; d];
    for y in 0..h {
        for x in 0..w {
            let l = |k: usize| -(cost.data[(k * hp + y) * wp + x] as f64);
            let mut a = 0;
            for k in 1..d {
                if l(k) > l(a) {
                    a = k;
                }
            }
            let mx = l(a);
            let mut s = 0.0;
            for (k, pk) in p.iter_mut().enumerate() {
                *pk = (l(k) - mx).exp();
                s += *pk;
            }
            let (mut e, mut e2, mut ent) = (0.0, 0.0, 0.0);
            for (k, pk) in p.iter_mut().enumerate() {
                *pk /= s;
                e += k as f64 * *pk;
                e2 += (k * k) as f64 * *pk;
                if *pk > 0.0 {
                    ent -= *pk * pk.ln();
                }
            }
            let win = |c: f64, r: f64| -> f64 {
                p.iter()
                    .enumerate()
                    .filter(|(k, _)| (*k as f64 - c).abs() <= r)
                    .map(|(_, v)| v)
                    .sum()
            };
            let i = y * w + x;
            let mm2 = win(a as f64, 2.0);
            m[0][i] = win(a as f64, 1.0) as f32;
            m[1][i] = mm2 as f32;
            m[2][i] = win(a as f64, 3.0) as f32;
            m[3][i] = win(a as f64, 4.0) as f32;
            m[4][i] = p[a] as f32;
            m[5][i] = -((e2 - e * e).max(0.0).sqrt()) as f32;
            m[6][i] = -ent as f32;
            m[7][i] = win(e, 2.0) as f32;
            m[8][i] = if (e - a as f64).abs() > 2.0 {
                0.0
            } else {
                mm2 as f32
            };
            let sd = (e2 - e * e).max(0.0).sqrt().max(1e-4);
            m[9][i] = ccvnorm::reference::erf(2.0 / (sd * std::f64::consts::SQRT_2)) as f32;
        }
    }
    let show = |name: &str, s: &Sparsification| {
        let c: Vec<String> = s.curve.iter().map(|v| format!("{v:.3}")).collect();
        println!(
            "{name:32} half/all {:.3}  AUC {:.3}  AUSE {:.3}  curve {}",
            s.half_ratio(),
            s.auc,
            s.ause(),
            c.join(" ")
        );
    };
    let max_diff = m[9]
        .iter()
        .zip(conf_dbg)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    println!(
        "engine confidence (debug plan) vs host erf(2/(std sqrt2)): max |diff| {max_diff:.2e}"
    );
    let max_diff = prod
        .confidence
        .iter()
        .zip(conf_dbg)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    println!("engine confidence, production (fused) vs debug plan: max |diff| {max_diff:.2e}");
    println!(
        "scored: |disparity - held-out LiDAR disparity| at the held-out points inside the crop"
    );
    show(
        "engine (production plan)",
        &sparsification(&prod.disparity, &prod.confidence, &gt.data).context("no GT")?,
    );
    for (n, c) in names.iter().zip(&m) {
        show(n, &sparsification(&disp, c, &gt.data).context("no GT")?);
    }
    let s = sparsification(&disp, &m[9], &gt.data).unwrap();
    let o: Vec<String> = s.oracle.iter().map(|v| format!("{v:.3}")).collect();
    println!(
        "{:32} AUC {:.3}  curve {}",
        "oracle",
        s.oracle_auc,
        o.join(" ")
    );
    Ok(())
}
