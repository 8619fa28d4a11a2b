//! A long run through one engine: host RSS and device memory over N frames (default 1,000) at a small
//! size, to show that neither grows. Frames differ (synthetic texture, shift and LiDAR per frame) and are
//! streamed as `infer --sequence` streams them (frame i+1 submitted before frame i is collected).
//! Prints both every `N/10` frames and the change from the first report to the last.
//!
//! cargo run --release --example soak -- [WEIGHTS] [FRAMES=1000] [HEIGHT=64] [WIDTH=128]

use std::time::Instant;

use anyhow::Result;
use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::model::{Engine, Frame};

/// Resident set size of this process, bytes (Linux /proc/self/status VmRSS).
fn rss_bytes() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// (allocated, reserved) device memory in bytes from wgpu's allocator report, where the backend has one.
fn device_bytes(gpu: &Gpu) -> Option<(u64, u64)> {
    gpu.device
        .generate_allocator_report()
        .map(|r| (r.total_allocated_bytes, r.total_reserved_bytes))
}

fn mib(b: u64) -> f64 {
    b as f64 / (1 << 20) as f64
}

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let weights = a
        .get(1)
        .map(String::as_str)
        .unwrap_or("weights/ccvnorm_full.safetensors");
    let n: usize = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(1000);
    let h: usize = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(64);
    let w: usize = a.get(4).map(|s| s.parse()).transpose()?.unwrap_or(128);
    let gpu = Gpu::new(&GpuOptions {
        choice: DeviceChoice::from_env()?,
        ..Default::default()
    })?;
    println!("device: {}", gpu.describe());
    let mut engine = Engine::from_file(gpu.clone(), weights.as_ref())?;
    let frame_data = |i: usize| {
        let shift = 4 + i % 7;
        let tex = |c: usize, y: usize, x: usize| {
            (((x * 7 + y * 13 + c * 29 + i * 3) % 97) as f32 / 97.0) * 0.5
                + 0.5 * (((x / 5 + y / 3 + c) % 2) as f32)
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
        let sd: Vec<f32> = (0..h * w)
            .map(|k| {
                if (k + i).is_multiple_of(11) {
                    shift as f32
                } else {
                    0.0
                }
            })
            .collect();
        (l, r, sd)
    };
    let every = (n / 10).max(1);
    let mut first: Option<(u64, Option<(u64, u64)>)> = None;
    let mut last = None;
    let t0 = Instant::now();
    let mut pending = None;
    let mut checksum = 0f64;
    for i in 0..=n {
        let next = if i < n {
            let (l, r, sd) = frame_data(i);
            let f = Frame {
                width: w as u32,
                height: h as u32,
                left_rgb: &l,
                right_rgb: &r,
                left_sd: Some(&sd),
                right_sd: Some(&sd),
            };
            Some(engine.submit(&f)?)
        } else {
            None
        };
        if let Some(t) = pending.take() {
            let out = engine.collect_output(t)?;
            checksum += out.disparity[0] as f64 + out.confidence[0] as f64;
            let done = i; // frames completed
            if done == 1 || done % every == 0 || done == n {
                let rss = rss_bytes().unwrap_or(0);
                let dev = device_bytes(&gpu);
                println!(
                    "frame {done:5}: host RSS {:8.1} MiB, device {} ({:.1} s)",
                    mib(rss),
                    dev.map_or(
                        "n/a (no allocator report on this backend)".into(),
                        |(al, re)| {
                            format!("{:.1} MiB allocated, {:.1} MiB reserved", mib(al), mib(re))
                        }
                    ),
                    t0.elapsed().as_secs_f64()
                );
                if first.is_none() {
                    first = Some((rss, dev));
                }
                last = Some((rss, dev));
            }
        }
        pending = next;
    }
    if let (Some((r0, d0)), Some((r1, d1))) = (first, last) {
        println!(
            "after frame 1 -> after frame {n}: host RSS {:+.1} MiB, device {}",
            mib(r1) - mib(r0),
            match (d0, d1) {
                (Some(a), Some(b)) => format!(
                    "{:+.1} MiB allocated, {:+.1} MiB reserved",
                    mib(b.0) - mib(a.0),
                    mib(b.1) - mib(a.1)
                ),
                _ => "n/a".into(),
            }
        );
    }
    println!("({n} frames {w}x{h}, checksum {checksum:.3})");
    Ok(())
}
