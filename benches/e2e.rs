//! End-to-end latency: first frame (pipeline compilation included) and steady state (median of the
//! frames after it, plan and buffers reused), planned peak device memory, for each model given.
//! The steady-state frames of all models are interleaved (A B A B ...), so background load on a
//! shared machine hits them alike, and the ratio of the first two models is also given as the median
//! of the per-round ratios.
//!
//! cargo bench --bench e2e [-- HxW FRAMES WEIGHTS[:f16]...]
//! defaults: 128x256, 3 frames, weights/ccvnorm_full.safetensors and weights/gcnet.safetensors
//! (same widths, so their ratio is CCVNorm's overhead over plain GC-Net), then the full model again
//! with f16 activation storage where the adapter has SHADER_F16. A `:f16` suffix runs a model with
//! f16 storage; each f16 run is compared with the f32 run of the same file (time ratio and the
//! largest disparity difference on the bench frame). A `:wino` suffix (after `:f16` if both) runs
//! every stride-1 conv3d of that model in the one-pass Winograd form (kernels::winograd) instead of
//! the default, `:wino3` in the three-pass form (kernels::winograd_split) with F(2,3) tiles, `:wino4`
//! in the three-pass form with F(4,3) tiles, e.g. `W W:wino3` times
//! the two interleaved; `:direct` runs every conv3d in the direct form (by default the large, wide
//! stride-1 layers take the three-pass form: kernels::tune::winograd_default). A last `:wino2d` runs
//! the 2D tower's wide 3x3 convs in the F(4x4, 3x3) Winograd form (Kernels::set_winograd_2d; off by
//! default), e.g. `W W:wino2d`.
//! With CCVNORM_TUNE=1 the models are then tuned for the device (Engine::tune: row blocks per layer)
//! and timed again, interleaved the same way, and the tuned / default ratio of each is printed.

use std::time::Instant;

use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::model::{Engine, Frame, Storage};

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
    let gpu = Gpu::new(&GpuOptions {
        choice: DeviceChoice::from_env().unwrap(),
        max_binding_override: None,
        ..Default::default()
    })
    .unwrap();
    if weights.is_empty() {
        weights = vec![
            "weights/ccvnorm_full.safetensors".into(),
            "weights/gcnet.safetensors".into(),
        ];
        if gpu.shader_f16 {
            weights.push("weights/ccvnorm_full.safetensors:f16".into());
        }
    }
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
        "{:50} {:>9} {:>8} {:>12} {:>12} {:>9} {:>10}",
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
    let mut outputs = Vec::new();
    for spec in &weights {
        let (spec, wino2d) = match spec.strip_suffix(":wino2d") {
            Some(p) => (p.to_string(), true),
            None => (spec.clone(), false),
        };
        let spec = &spec;
        // `:wino` / `:wino3` / `:wino4`: every stride-1 conv3d in the one-pass / three-pass F(2,3) /
        // three-pass F(4,3) Winograd form (for this engine's plan only)
        // `:direct`: every conv3d in the direct form (u32::MAX here)
        let (spec_s, wino) = if let Some(p) = spec.strip_suffix(":direct") {
            (p.to_string(), Some(u32::MAX))
        } else if let Some(p) = spec.strip_suffix(":wino4") {
            (p.to_string(), Some(ccvnorm::kernels::winograd_split::FORM4))
        } else if let Some(p) = spec.strip_suffix(":wino3") {
            (p.to_string(), Some(ccvnorm::kernels::winograd_split::FORM))
        } else if let Some(p) = spec.strip_suffix(":wino") {
            (p.to_string(), Some(ccvnorm::kernels::winograd::FORM))
        } else {
            (spec.clone(), None)
        };
        let (wpath, storage) = match spec_s.strip_suffix(":f16") {
            Some(p) => (p.to_string(), Storage::F16),
            None => (spec_s.clone(), Storage::F32),
        };
        let opened = Engine::from_file(gpu.clone(), wpath.as_ref())
            .map_err(|e| e.to_string())
            .and_then(|mut e| e.set_storage(storage).map(|_| e).map_err(|e| e.to_string()));
        match opened {
            Ok(mut e) => {
                let half = storage == Storage::F16;
                let io = ccvnorm::kernels::Io {
                    in_f16: half,
                    out_f16: half,
                };
                let shapes: Vec<_> = ccvnorm::model::graph::Graph::build(
                    &e.spec,
                    h,
                    w,
                    ccvnorm::model::graph::GraphOptions {
                        in_place: true,
                        fused_tail: false,
                        half,
                    },
                )
                .ops
                .iter()
                .filter_map(|op| match op {
                    ccvnorm::model::graph::Op::Conv3d { s, .. } => Some(*s),
                    _ => None,
                })
                .collect();
                match wino {
                    // on this engine's own kernel library: the other engines keep the defaults
                    Some(u32::MAX) => {
                        for s in &shapes {
                            let ocb = ccvnorm::kernels::ocb_for(s.cout);
                            let key = ccvnorm::kernels::conv3d::tune_key(s, ocb, io);
                            e.kernels().set_row_block(key, Some(key.direct_row_block()));
                        }
                    }
                    Some(form) => {
                        let k = e.kernels();
                        ccvnorm::kernels::winograd::select(k, shapes.iter().copied(), io, form);
                    }
                    None => {}
                }
                e.kernels().set_winograd_2d(wino2d);
                let t = Instant::now();
                let out = e.infer(&f).unwrap();
                let tag = match wino {
                    None => "",
                    Some(u32::MAX) => " direct",
                    Some(ccvnorm::kernels::winograd_split::FORM) => " winograd3",
                    Some(ccvnorm::kernels::winograd_split::FORM4) => " winograd4",
                    Some(_) => " winograd",
                };
                let tag2d = if wino2d { " winograd2d" } else { "" };
                engines.push((
                    format!("{wpath}{tag}{tag2d}"),
                    e,
                    t.elapsed().as_secs_f64() * 1e3,
                    Vec::new(),
                ));
                outputs.push(out);
            }
            Err(err) => println!("{spec}: {err}"),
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
    let tune = ccvnorm::model::tune_from_env();
    let mut tuned: Vec<Vec<f64>> = vec![Vec::new(); engines.len()];
    if tune {
        for (wpath, e, _, _) in engines.iter_mut() {
            let t = Instant::now();
            let rows = e.tune(&f).unwrap();
            let changed = rows.iter().filter(|r| r.best_xb != r.default_xb).count();
            println!(
                "tuned {} ({}): {changed} of {} layer shapes changed, {:.1} s",
                wpath.rsplit('/').next().unwrap_or(wpath),
                e.storage().name(),
                rows.len(),
                t.elapsed().as_secs_f64()
            );
        }
        for (_, e, _, _) in engines.iter_mut() {
            e.infer(&f).unwrap(); // re-record with the tuned blocks
        }
        for _ in 1..frames {
            for (i, (_, e, _, _)) in engines.iter_mut().enumerate() {
                let t = Instant::now();
                e.infer(&f).unwrap();
                tuned[i].push(t.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    for (wpath, e, first, ts) in &engines {
        let med = median(ts.clone());
        let macs = Engine::macs(&e.spec, h, w) as f64;
        // activations and the three-pass Winograd layers' scratch
        let peak =
            (Engine::planned_peak_bytes(&e.spec, h, w, gpu.limits.max_buffer_size, e.storage())
                + e.planned_scratch_bytes(h, w).unwrap()) as f64
                / 1048576.0;
        let name = format!(
            "{} ({}, {})",
            wpath.rsplit('/').next().unwrap_or(wpath),
            e.spec.variant.name(),
            e.storage().name()
        );
        println!(
            "{name:50} {:>9} {:>8.1} {first:>12.1} {med:>12.1} {:>9.2} {peak:>10.1}",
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
    for (i, (wpath, e, _, ts)) in engines.iter().enumerate() {
        if tune {
            println!(
                "tuned / default, {} ({}): steady {:.1} -> {:.1} ms, ratio {:.3}",
                wpath.rsplit('/').next().unwrap_or(wpath),
                e.storage().name(),
                median(ts.clone()),
                median(tuned[i].clone()),
                median(tuned[i].clone()) / median(ts.clone())
            );
        }
        if e.storage() != Storage::F16 {
            continue;
        }
        let Some(j) = engines
            .iter()
            .position(|(p, e2, _, _)| p == wpath && e2.storage() == Storage::F32)
        else {
            continue;
        };
        let per_round: Vec<f64> = ts.iter().zip(&engines[j].3).map(|(x, y)| x / y).collect();
        let diff = outputs[i]
            .iter()
            .zip(&outputs[j])
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let mean = outputs[i]
            .iter()
            .zip(&outputs[j])
            .map(|(a, b)| (a - b).abs() as f64)
            .sum::<f64>()
            / outputs[i].len() as f64;
        println!(
            "f16/f32 storage, {}: time {:.3} (median of {} interleaved rounds), disparity difference max {diff:.4} px, mean {mean:.5} px",
            wpath.rsplit('/').next().unwrap_or(wpath),
            median(per_round.clone()),
            per_round.len()
        );
    }
}
