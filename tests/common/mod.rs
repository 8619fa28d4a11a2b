//! Shared test helpers: the device, seeded inputs and tolerance checks.
#![allow(dead_code)]

use std::sync::Arc;

use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use rand::{Rng, SeedableRng};

/// The test device: `CCVNORM_DEVICE` (default auto). Fails loudly when no adapter exists.
pub fn gpu() -> Arc<Gpu> {
    gpu_with(None)
}

/// A device whose storage bindings are capped at `max_binding` bytes, to force tiling.
pub fn gpu_with(max_binding: Option<u64>) -> Arc<Gpu> {
    let choice = DeviceChoice::from_env().expect("CCVNORM_DEVICE");
    Gpu::new(&GpuOptions {
        choice,
        max_binding_override: max_binding,
        ..Default::default()
    })
    .unwrap_or_else(|e| {
        panic!("no GPU adapter for the tests (set VK_DRIVER_FILES for lavapipe): {e}")
    })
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
