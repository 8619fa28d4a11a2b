//! Per-op wall-clock profile of one frame: cargo run --release --example profile -- WEIGHTS [H] [W]
//! [--first-use]. With `--first-use` each op is timed on its first dispatch and again on its second
//! (`Engine::profile_first_use`); run it on an empty driver cache (lavapipe:
//! `MESA_SHADER_CACHE_DISABLE=true CCVNORM_PIPELINE_CACHE=0`) to see where a cold start goes. With
//! `--steps` each op's dispatches are timed one by one and shown per kernel (the passes of an op).
use anyhow::Result;
use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::model::{Engine, Frame};

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let h: u32 = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(64);
    let w: u32 = a.get(3).map(|s| s.parse()).transpose()?.unwrap_or(128);
    let gpu = Gpu::new(&GpuOptions {
        choice: DeviceChoice::from_env()?,
        max_binding_override: None,
        ..Default::default()
    })?;
    let mut e = Engine::from_file(gpu, a[1].as_ref())?;
    let n = (h * w) as usize;
    let rgb: Vec<f32> = (0..3 * n)
        .map(|i| ((i * 31) % 101) as f32 / 101.0)
        .collect();
    let sd: Vec<f32> = (0..n)
        .map(|i| if i % 17 == 0 { (i % 150) as f32 } else { 0.0 })
        .collect();
    let f = Frame {
        width: w,
        height: h,
        left_rgb: &rgb,
        right_rgb: &rgb,
        left_sd: Some(&sd),
        right_sd: Some(&sd),
    };
    if a.iter().any(|s| s == "--first-use") {
        let t0 = std::time::Instant::now();
        let prof = e.profile_first_use(&f)?;
        let wall = t0.elapsed().as_secs_f64();
        let (mut first, mut second) = (0.0, 0.0);
        let mut rows = prof.clone();
        rows.sort_by(|x, y| (y.1 - y.2).total_cmp(&(x.1 - x.2)));
        println!(
            "{:16} {:>12} {:>12} {:>12}",
            "op", "first ms", "second ms", "extra ms"
        );
        for (l, t1, t2) in &rows {
            first += t1;
            second += t2;
            println!(
                "{l:16} {:12.1} {:12.1} {:12.1}",
                t1 * 1e3,
                t2 * 1e3,
                (t1 - t2) * 1e3
            );
        }
        println!(
            "first pass {:.1} s, second {:.1} s, first-use extra {:.1} s (whole call {:.1} s, plan and pipelines included)",
            first,
            second,
            first - second,
            wall
        );
        return Ok(());
    }
    if a.iter().any(|s| s == "--steps") {
        let rows = e.profile_steps(&f)?;
        println!(
            "{:16} {:40} {:>12} {:>10}",
            "op", "kernel", "ms", "dispatches"
        );
        for r in &rows {
            let (op, k, n) = (&r.op, &r.kernel, r.dispatches);
            println!("{op:16} {k:40} {:9.2} ms {n:10}", r.seconds * 1e3);
        }
        let total: f64 = rows.iter().map(|r| r.seconds).sum();
        println!("total {:.1} ms", total * 1e3);
        return Ok(());
    }
    let prof = e.profile(&f)?;
    let total: f64 = prof.iter().map(|p| p.seconds).sum();
    let groups: u64 = prof.iter().map(|p| p.workgroups).sum();
    println!(
        "{:16} {:>12} {:>13} {:>11} {:>10}",
        "op", "ms", "GFLOP/s", "workgroups", "us/group"
    );
    for op in &prof {
        let t = op.seconds;
        println!(
            "{:16} {:9.2} ms {:7.2} GFLOP/s {:11} {:10.2}",
            op.label,
            t * 1e3,
            2.0 * op.macs as f64 / t / 1e9,
            op.workgroups,
            t * 1e6 / op.workgroups as f64
        );
    }
    println!("total {:.1} ms, {groups} workgroups", total * 1e3);
    Ok(())
}
