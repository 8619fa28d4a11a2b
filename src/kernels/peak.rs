//! The device's measured peak: a multiply-add throughput kernel and a copy kernel
//! (`shaders/peak.wgsl`), for the benches' fraction-of-peak columns.

use super::{KernelKey, Kernels, Step};
use crate::error::Result;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    iters: u32,
    n: u32,
    _p: [u32; 2],
    m: f32,
    c: f32,
    _q: [f32; 2],
}

/// Multiplier and addend of the fma recurrence (a contraction towards c / (1 - m) = 1, so values stay
/// bounded for any number of rounds).
pub const FMA_M: f32 = 0.999;
pub const FMA_C: f32 = 0.001;

/// `n` invocations of `iters` rounds of 8 vec4 multiply-adds into `out` (`n` vec4s): 64 * n * iters
/// flops.
pub fn record_fma(gpu: &Kernels, n: u32, iters: u32, out: &wgpu::Buffer) -> Result<Step> {
    let p = Params {
        iters,
        n,
        _p: [0; 2],
        m: FMA_M,
        c: FMA_C,
        _q: [0.0; 2],
    };
    // binding 1 is unused by this entry point but part of the shared layout
    gpu.step(
        KernelKey::PeakFma,
        "peak fma",
        bytemuck::bytes_of(&p),
        &[crate::gpu::BufRange::whole(out)],
        &[crate::gpu::BufRange::whole(out)],
        n as u64,
    )
}

/// Copies `n` vec4s from `src` to `dst`.
pub fn record_copy(gpu: &Kernels, n: u32, src: &wgpu::Buffer, dst: &wgpu::Buffer) -> Result<Step> {
    let p = Params {
        iters: 0,
        n,
        _p: [0; 2],
        m: 0.0,
        c: 0.0,
        _q: [0.0; 2],
    };
    gpu.step(
        KernelKey::PeakCopy,
        "peak copy",
        bytemuck::bytes_of(&p),
        &[crate::gpu::BufRange::whole(src)],
        &[crate::gpu::BufRange::whole(dst)],
        n as u64,
    )
}

/// CPU reference of one fma invocation's output (f64 recurrence, rounded at the end).
pub fn fma_reference(gid: u32, iters: u32) -> [f32; 4] {
    let s = (gid % 1024) as f64 * 0.001f32 as f64;
    let mut sum = [0f64; 4];
    for k in 0..8 {
        let kf = k as f64;
        let mut a = [s + kf, s - kf, s * 0.5, -s];
        for _ in 0..iters {
            for v in a.iter_mut() {
                *v = *v * FMA_M as f64 + FMA_C as f64;
            }
        }
        for (t, v) in sum.iter_mut().zip(a) {
            *t += v;
        }
    }
    sum.map(|v| v as f32)
}

/// Measured peak of the device: multiply-add GFLOP/s and copy GB/s (read + write), and whether
/// they come from timestamp queries.
#[derive(Clone, Copy, Debug)]
pub struct Peak {
    pub gflops: f64,
    pub gbps: f64,
    pub timestamps: bool,
}

/// Runs both microbenchmarks (median of `reps` runs each).
pub fn measure(gpu: &Kernels, reps: usize) -> Result<Peak> {
    let n_fma = 64 * 512;
    let iters = 2048;
    let out = gpu.storage("peak out", n_fma as u64 * 16)?;
    let fma = record_fma(gpu, n_fma, iters, &out)?;
    let n_copy = (gpu.max_binding.min(64 << 20) / 16) as u32;
    let src = gpu.storage("peak src", n_copy as u64 * 16)?;
    let dst = gpu.storage("peak dst", n_copy as u64 * 16)?;
    let copy = record_copy(gpu, n_copy, &src, &dst)?;
    let time = |st: &Step| gpu.median_run(std::slice::from_ref(st), reps);
    let tf = time(&fma)?;
    let tc = time(&copy)?;
    Ok(Peak {
        gflops: 64.0 * n_fma as f64 * iters as f64 / tf / 1e9,
        gbps: 32.0 * n_copy as f64 / tc / 1e9,
        timestamps: gpu.timestamps,
    })
}

#[cfg(test)]
mod uniform_tests {
    use super::*;

    #[test]
    fn uniforms_match_the_shaders() {
        use crate::kernels::registry::check_uniform;
        use crate::kernels::KernelKey;
        let p = crate::uniform_layout!(Params {
            iters,
            n,
            _p,
            m,
            c,
            _q
        });
        check_uniform(KernelKey::PeakFma, p.clone());
        check_uniform(KernelKey::PeakCopy, p);
    }
}
