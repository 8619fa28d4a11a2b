//! Soft-argmin over the disparity axis (spec §6) as an online softmax over slabs of the cost volume,
//! writing the disparity cropped to the output size, and its confidence from the same softmax:
//! `erf(CONF_RADIUS / (sigma sqrt 2))`, the mass a Gaussian with the softmax's standard deviation `sigma`
//! (in levels = px) holds within ±[`CONF_RADIUS`] px of its mean (see `soft_argmin.wgsl`).

/// Levels (px of disparity) either side of the estimate whose Gaussian-equivalent mass is the confidence.
pub const CONF_RADIUS: usize = 2;

/// f32 words of running state per pixel: max, sum, weighted sum, mode, first and second moment about it.
const STATE_WORDS: u64 = 6;

use super::{binding_error, slabs, window_bytes, KernelKey, Kernels, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

/// Cost `[d][1][h][w]`, output `[ho][wo]` (ho <= h, wo <= w).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SoftArgminShape {
    pub d: u32,
    pub h: u32,
    pub w: u32,
    pub ho: u32,
    pub wo: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    h: u32,
    w: u32,
    d0: u32,
    nd: u32,
    first: u32,
    last: u32,
    in_off: u32,
    ho: u32,
    wo: u32,
    total: u32,
    _p: [u32; 2],
}

/// Bytes of the running state buffer.
pub fn state_bytes(s: &SoftArgminShape) -> u64 {
    s.h as u64 * s.w as u64 * STATE_WORDS * 4
}

/// Records the reduction. `state` holds [`state_bytes`]; `out` (disparity) and `conf` (confidence)
/// each receive `ho * wo` f32.
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &SoftArgminShape,
    cost: TRef<'_>,
    state: TRef<'_>,
    out: TRef<'_>,
    conf: TRef<'_>,
) -> Result<Vec<Step>> {
    let plane = s.h as u64 * s.w as u64;
    let fits = |z0: u32, nz: u32| {
        window_bytes(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane, cost.elem) <= gpu.max_binding
    };
    let tiles = slabs(s.d, fits)
        .ok_or_else(|| binding_error(gpu, label, window_bytes(gpu, 0, plane, cost.elem)))?;
    let n = tiles.len();
    let mut steps = Vec::new();
    for (t, &(d0, nd)) in tiles.iter().enumerate() {
        let cw = cost.window(gpu, d0 as u64 * plane, (d0 + nd) as u64 * plane);
        let p = Params {
            h: s.h,
            w: s.w,
            d0,
            nd,
            first: (t == 0) as u32,
            last: (t + 1 == n) as u32,
            in_off: cw.elem_off,
            ho: s.ho,
            wo: s.wo,
            total: plane as u32,
            _p: [0; 2],
        };
        steps.push(gpu.step(
            KernelKey::SoftArgmin(super::Io::of(&cost, &out)),
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &[cost.bind(cw)],
            &[
                state.whole(),
                out.first(s.ho as u64 * s.wo as u64 * 4),
                conf.first(s.ho as u64 * s.wo as u64 * 4),
            ],
            plane,
        )?);
    }
    Ok(steps)
}

/// The fused last layer: l37's input `[din][cin][hin][win]`, output levels `2 din` at `2 hin x 2 win`,
/// cropped to `ho x wo`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FusedShape {
    pub cin: u32,
    pub din: u32,
    pub hin: u32,
    pub win: u32,
    pub ho: u32,
    pub wo: u32,
}

impl FusedShape {
    pub fn state_bytes(&self) -> u64 {
        4 * self.hin as u64 * self.win as u64 * STATE_WORDS * 4
    }
    /// Multiply-accumulates of the transposed conv.
    pub fn macs(&self) -> u64 {
        let taps = |n: u64| 3 * n - 1;
        taps(self.din as u64) * taps(self.hin as u64) * taps(self.win as u64) * self.cin as u64
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct FusedParams {
    cin: u32,
    din: u32,
    hin: u32,
    win: u32,
    d0: u32,
    nd: u32,
    first: u32,
    last: u32,
    in_off: u32,
    ho: u32,
    wo: u32,
    _p: u32,
}

/// Records l37 + soft-argmin. `weight` is the ConvTranspose3d weight `[cin][1][3][3][3]` as `[cin][27]`,
/// `bias` `[1]`; `state` holds [`FusedShape::state_bytes`]; `out` and `conf` receive the disparity and
/// the confidence (`ho * wo` f32 each).
#[allow(clippy::too_many_arguments)]
pub fn record_fused(
    gpu: &Kernels,
    label: &str,
    s: &FusedShape,
    input: TRef<'_>,
    weight: &wgpu::Buffer,
    bias: &wgpu::Buffer,
    state: TRef<'_>,
    out: TRef<'_>,
    conf: TRef<'_>,
) -> Result<Vec<Step>> {
    let in_plane = s.cin as u64 * s.hin as u64 * s.win as u64;
    let in_range = |d0: u32, nd: u32| {
        let lo = (d0 / 2) as u64;
        let hi = (((d0 + nd - 1) / 2 + 2) as u64).min(s.din as u64);
        (lo * in_plane, hi * in_plane)
    };
    let fits = |d0: u32, nd: u32| {
        let (a, b) = in_range(d0, nd);
        window_bytes(gpu, a, b, input.elem) <= gpu.max_binding
    };
    let tiles = slabs(2 * s.din, fits)
        .ok_or_else(|| binding_error(gpu, label, window_bytes(gpu, 0, 2 * in_plane, input.elem)))?;
    let n = tiles.len();
    let mut steps = Vec::new();
    for (t, &(d0, nd)) in tiles.iter().enumerate() {
        let (a, b) = in_range(d0, nd);
        let iw = input.window(gpu, a, b);
        let p = FusedParams {
            cin: s.cin,
            din: s.din,
            hin: s.hin,
            win: s.win,
            d0,
            nd,
            first: (t == 0) as u32,
            last: (t + 1 == n) as u32,
            in_off: iw.elem_off,
            ho: s.ho,
            wo: s.wo,
            _p: 0,
        };
        steps.push(gpu.step_grid(
            KernelKey::DeconvSoftArgmin(super::Io::of(&input, &out)),
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &[
                input.bind(iw),
                BufRange::whole(weight),
                BufRange::whole(bias),
            ],
            &[
                state.whole(),
                out.first(s.ho as u64 * s.wo as u64 * 4),
                conf.first(s.ho as u64 * s.wo as u64 * 4),
            ],
            [(s.hin * s.win).div_ceil(super::WG), 1, 4],
        )?);
    }
    Ok(steps)
}

#[cfg(test)]
mod uniform_tests {
    use super::*;

    #[test]
    fn uniforms_match_the_shaders() {
        use crate::kernels::registry::check_uniform;
        use crate::kernels::{Io, KernelKey};
        let p = crate::uniform_layout!(Params {
            h,
            w,
            d0,
            nd,
            first,
            last,
            in_off,
            ho,
            wo,
            total,
            _p
        });
        check_uniform(KernelKey::SoftArgmin(Io::default()), p);
        let f = crate::uniform_layout!(FusedParams {
            cin,
            din,
            hin,
            win,
            d0,
            nd,
            first,
            last,
            in_off,
            ho,
            wo,
            _p
        });
        check_uniform(KernelKey::DeconvSoftArgmin(Io::default()), f);
    }
}
