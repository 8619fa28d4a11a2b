//! Streams a sequence of frames through one engine and prints the latency of each.
//! The next frame is prepared and submitted before the previous one is collected, so its host work and
//! upload overlap the device work of the frame before.
//!
//! cargo run --release --example stream -- [WEIGHTS.safetensors] [FRAMES] [HEIGHT] [WIDTH]
//! (CCVNORM_DEVICE picks the device, CCVNORM_STORAGE=f16 the activation storage, CCVNORM_TUNE=1 tunes
//! on the first frame)

use std::time::Instant;

use anyhow::{Context, Result};
use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::model::{Engine, Frame, Storage};

/// A synthetic frame: a textured left view, the right view shifted by `shift`, sparse LiDAR on a grid.
fn synth(h: usize, w: usize, shift: usize, seed: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let tex = |c: usize, y: usize, x: usize| {
        let v = ((x * 7 + y * 13 + c * 29 + seed * 3) % 97) as f32 / 97.0;
        0.5 * v + 0.5 * (((x / 5 + y / 3 + c) % 2) as f32)
    };
    let mut l = vec![0f32; 3 * h * w];
    let mut r = vec![0f32; 3 * h * w];
    for c in 0..3 {
        for y in 0..h {
            for x in 0..w {
                l[(c * h + y) * w + x] = tex(c, y, x);
                r[(c * h + y) * w + x] = tex(c, y, x + shift);
            }
        }
    }
    let sd = (0..h * w)
        .map(|i| {
            if (i / w).is_multiple_of(4) && i % 7 == 0 {
                shift as f32
            } else {
                0.0
            }
        })
        .collect();
    (l, r, sd)
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let weights = args
        .get(1)
        .map(String::as_str)
        .unwrap_or("weights/ccvnorm_full.safetensors");
    let n: usize = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(5);
    let h: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(64);
    let w: usize = args.get(4).map(|s| s.parse()).transpose()?.unwrap_or(128);
    let gpu = Gpu::new(&GpuOptions {
        choice: DeviceChoice::from_env()?,
        max_binding_override: None,
        ..Default::default()
    })?;
    println!("device: {}", gpu.describe());
    let mut engine =
        Engine::from_file(gpu, weights.as_ref()).with_context(|| format!("loading {weights}"))?;
    engine.set_storage(Storage::from_env()?)?;
    // CCVNORM_TUNE=1: the first frame tunes the row blocks for this device (Engine::tune)
    engine.set_auto_tune(ccvnorm::model::tune_from_env());
    println!("activation storage: {}", engine.storage().name());
    let frames: Vec<_> = (0..n).map(|i| synth(h, w, 8 + i % 5, i)).collect();
    let frame = |i: usize| Frame {
        width: w as u32,
        height: h as u32,
        left_rgb: &frames[i].0,
        right_rgb: &frames[i].1,
        left_sd: Some(&frames[i].2),
        right_sd: Some(&frames[i].2),
    };
    let mut pending = None;
    let mut started = Vec::new();
    let mut last_done: Option<Instant> = None;
    for i in 0..=n {
        // submit frame i, then collect frame i-1 while i runs
        let next = if i < n {
            started.push(Instant::now());
            Some(engine.submit(&frame(i))?)
        } else {
            None
        };
        if let Some(t) = pending.take() {
            let disp = engine.collect(t)?;
            let now = Instant::now();
            let mean = disp.iter().sum::<f32>() / disp.len() as f32;
            // latency: submit to result (includes waiting behind the frame before it);
            // interval: time since the previous result (the throughput of the stream)
            let interval = last_done.map_or(String::from("-"), |l| {
                format!("{:.1} ms", (now - l).as_secs_f64() * 1e3)
            });
            println!(
                "frame {:3}: latency {:8.1} ms, interval {interval:>10} (mean disparity {mean:.2} px)",
                i - 1,
                (now - started[i - 1]).as_secs_f64() * 1e3
            );
            last_done = Some(now);
        }
        pending = next;
    }
    Ok(())
}
