//! Per-op wall-clock profile of one frame: cargo run --release --example profile -- WEIGHTS [H] [W]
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
    let prof = e.profile(&f)?;
    let total: f64 = prof.iter().map(|p| p.1).sum();
    for (l, t, m, _) in &prof {
        println!(
            "{l:16} {:9.2} ms {:7.2} GFLOP/s",
            t * 1e3,
            2.0 * *m as f64 / t / 1e9
        );
    }
    println!("total {:.1} ms", total * 1e3);
    Ok(())
}
