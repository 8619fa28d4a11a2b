//! Shared test helpers: the device, seeded inputs and tolerance checks.
#![allow(dead_code)]

pub mod ccv;

use std::sync::Arc;

use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::kernels::Kernels;
use rand::{Rng, SeedableRng};

/// The test device (`CCVNORM_DEVICE`, default auto) with a fresh kernel library. Fails loudly when no
/// adapter exists.
pub fn gpu() -> Arc<Kernels> {
    gpu_with(None)
}

/// A device whose storage bindings are capped at `max_binding` bytes, to force tiling.
pub fn gpu_with(max_binding: Option<u64>) -> Arc<Kernels> {
    let choice = DeviceChoice::from_env().expect("CCVNORM_DEVICE");
    let gpu = Gpu::new(&GpuOptions {
        choice,
        max_binding_override: max_binding,
        ..Default::default()
    })
    .unwrap_or_else(|e| {
        panic!("no GPU adapter for the tests (set VK_DRIVER_FILES for lavapipe): {e}")
    });
    Kernels::new(gpu)
}

pub fn rng(seed: u64) -> rand::rngs::StdRng {
    rand::rngs::StdRng::seed_from_u64(seed)
}

pub fn randn(r: &mut impl Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n)
        .map(|_| (r.random::<f32>() * 2.0 - 1.0) * scale)
        .collect()
}

/// A buffer of `len` f32 filled with NaN, so unwritten outputs fail the comparison.
pub fn poisoned(g: &Gpu, label: &str, len: usize) -> wgpu::Buffer {
    let b = g.storage(label, (len * 4) as u64).unwrap();
    g.fill_f32(&b, f32::NAN).unwrap();
    b
}

/// |a-b| <= atol + rtol|b| everywhere and relative L2 <= rel_l2; names the first failing index.
#[track_caller]
pub fn assert_close(what: &str, got: &[f32], want: &[f32], atol: f32, rtol: f32, rel_l2: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let (mut num, mut den) = (0f64, 0f64);
    let mut max_abs = 0f32;
    for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
        let ok = (a - b).abs() <= atol + rtol * b.abs();
        assert!(
            ok && a.is_finite(),
            "{what}: first mismatch at index {i}: got {a}, want {b}"
        );
        num += ((a - b) as f64).powi(2);
        den += (b as f64).powi(2);
        max_abs = max_abs.max((a - b).abs());
    }
    let rel = (num / den.max(1e-30)).sqrt();
    assert!(
        rel <= rel_l2,
        "{what}: relative L2 {rel:e} > {rel_l2:e} (max abs {max_abs:e})"
    );
}

/// `v` rounded to the nearest f16 where `half` (the values f16 storage holds), else unchanged.
pub fn f16_round(half: bool, mut v: Vec<f32>) -> Vec<f32> {
    if half {
        v.iter_mut()
            .for_each(|x| *x = half::f16::from_f32(*x).to_f32());
    }
    v
}

/// Uploads `v` as f32, or as f16 where `half`.
pub fn upload_t(g: &Gpu, label: &str, v: &[f32], half: bool) -> wgpu::Buffer {
    if half {
        let h: Vec<half::f16> = v.iter().map(|&x| half::f16::from_f32(x)).collect();
        g.upload(label, &pad_f16(h)).unwrap()
    } else {
        g.upload(label, v).unwrap()
    }
}

fn pad_f16(mut h: Vec<half::f16>) -> Vec<half::f16> {
    h.resize(h.len().div_ceil(2).max(1) * 2, half::f16::ZERO);
    h
}

/// [`poisoned`] with f16 elements where `half`.
pub fn poisoned_t(g: &Gpu, label: &str, len: usize, half: bool) -> wgpu::Buffer {
    if !half {
        return poisoned(g, label, len);
    }
    upload_t(g, label, &vec![f32::NAN; len], true)
}

/// Reads `len` elements (f16 where `half`) as f32.
pub fn read_t(g: &Gpu, buf: &wgpu::Buffer, len: usize, half: bool) -> Vec<f32> {
    if !half {
        return g.read_f32(buf, 0, len).unwrap();
    }
    g.read_f16(buf, 0, len).unwrap()
}

/// The tensor of a whole buffer, f16 where `half`.
pub fn tref(buf: &wgpu::Buffer, half: bool) -> ccvnorm::kernels::TRef<'_> {
    if half {
        ccvnorm::kernels::TRef::f16(buf)
    } else {
        buf.into()
    }
}

/// The per-element relative tolerance of an output: `rtol`, or f16's rounding (half an ulp is
/// 2^-11 relative) plus the f32 accumulation's where the output is stored as f16.
pub fn rtol_t(half: bool, rtol: f32) -> f32 {
    if half {
        rtol + 1e-3
    } else {
        rtol
    }
}

/// A seeded conv2d case: input, weights, bias, residual, and the CPU reference output of `s` with the
/// epilogue `ep` (ReLU, residual add, ReLU after the add).
pub struct Conv2dCase {
    pub x: Vec<f32>,
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub res: Vec<f32>,
    pub want: Vec<f32>,
}

pub fn conv2d_case(
    seed: u64,
    s: &ccvnorm::kernels::conv2d::Conv2dShape,
    ep: ccvnorm::kernels::conv2d::Epilogue,
) -> Conv2dCase {
    let mut rg = rng(seed);
    let x = randn(&mut rg, (s.n * s.cin * s.hin * s.win) as usize, 1.0);
    let w = randn(&mut rg, (s.cout * s.cin * s.k * s.k) as usize, 0.3);
    let b = randn(&mut rg, s.cout as usize, 0.5);
    let (mut want, _, _) = ccvnorm::reference::conv2d(
        &x,
        s.n as usize,
        s.cin as usize,
        s.hin as usize,
        s.win as usize,
        &w,
        &b,
        s.cout as usize,
        s.k as usize,
        s.stride as usize,
        s.pad as usize,
    );
    let res = randn(&mut rg, want.len(), 1.0);
    for (i, v) in want.iter_mut().enumerate() {
        if ep.relu {
            *v = v.max(0.0);
        }
        if ep.residual {
            *v += res[i];
        }
        if ep.relu_after {
            *v = v.max(0.0);
        }
    }
    Conv2dCase { x, w, b, res, want }
}
