//! End-to-end latency: first frame (pipeline compilation included) and steady state (median of the
//! frames after it, plan and buffers reused), planned peak device memory, for each model given.
//! The steady-state frames of all models are interleaved (A B A B ...), so background load on a
//! shared machine hits them alike, and the ratio of the first two models is also given as the median
//! of the per-round ratios.
//!
//! cargo bench --bench e2e [-- HxW FRAMES WEIGHTS...]
//! defaults: 128x256, 3 frames, weights/ccvnorm_full.safetensors and weights/gcnet.safetensors
//! (same widths, so their ratio is CCVNorm's overhead over plain GC-Net).

use std::time::Instant;

use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::model::{Engine, Frame};

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let (h, w) = args
        .first()
        .and_then(|s| s.split_once('x'))
        .map(|(a, b)| (a.parse().unwrap(), b.parse().unwrap()))
        .unwrap_or((128u32, 256u32));
    let frames: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3).max(2);
    let mut weights: Vec<String> = args.iter().skip(2).cloned().collect();
    if weights.is_empty() {
        weights = vec![
            "weights/ccvnorm_full.safetensors".into(),
            "weights/gcnet.safetensors".into(),
        ];
    }
    let gpu = Gpu::new(&GpuOptions {
        choice: DeviceChoice::from_env().unwrap(),
        max_binding_override: None,
        ..Default::default()
    })
    .unwrap();
    println!("device: {}", gpu.describe());
    let n = (h * w) as usize;
    let tex = |c: usize, i: usize, s: usize| {
        (((i % w as usize + s) * 7 + (i / w as usize) * 13 + c * 29) % 97) as f32 / 97.0
    };
    let left: Vec<f32> = (0..3 * n).map(|i| tex(i / n, i % n, 0)).collect();
    let right: Vec<f32> = (0..3 * n).map(|i| tex(i / n, i % n, 9)).collect();
    let sd: Vec<f32> = (0..n)
        .map(|i| if i % 23 == 0 { 18.0 } else { 0.0 })
        .collect();
    println!(
        "{:38} {:>9} {:>8} {:>12} {:>12} {:>9} {:>10}",
        "model", "size", "GMAC", "first ms", "steady ms", "GFLOP/s", "peak MiB"
    );
    let f = Frame {
        width: w,
        height: h,
        left_rgb: &left,
        right_rgb: &right,
        left_sd: Some(&sd),
        right_sd: Some(&sd),
    };
    let mut engines = Vec::new();
    for wpath in &weights {
        match Engine::from_file(gpu.clone(), wpath.as_ref()) {
            Ok(mut e) => {
                let t = Instant::now();
                e.infer(&f).unwrap();
                engines.push((wpath, e, t.elapsed().as_secs_f64() * 1e3, Vec::new()));
            }
            Err(err) => println!("{wpath}: {err}"),
        }
    }
    for _ in 1..frames {
        for (_, e, _, ts) in engines.iter_mut() {
            let t = Instant::now();
            e.infer(&f).unwrap();
            ts.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v[v.len() / 2]
    };
    for (wpath, e, first, ts) in &engines {
        let med = median(ts.clone());
        let macs = Engine::macs(&e.spec, h, w) as f64;
        let peak = Engine::planned_peak_bytes(&e.spec, h, w, gpu.limits.max_buffer_size) as f64
            / 1048576.0;
        let name = format!(
            "{} ({})",
            wpath.rsplit('/').next().unwrap_or(wpath),
            e.spec.variant.name()
        );
        println!(
            "{name:38} {:>9} {:>8.1} {first:>12.1} {med:>12.1} {:>9.2} {peak:>10.1}",
            format!("{h}x{w}"),
            macs / 1e9,
            2.0 * macs / med / 1e6
        );
    }
    if engines.len() >= 2 {
        let (a, b) = (&engines[0].3, &engines[1].3);
        let per_round: Vec<f64> = a.iter().zip(b).map(|(x, y)| x / y).collect();
        println!(
            "ratio first/second model, steady state: {:.3} (ratio of medians), {:.3} (median of {} interleaved rounds)",
            median(a.clone()) / median(b.clone()),
            median(per_round.clone()),
            per_round.len()
        );
    }
}
