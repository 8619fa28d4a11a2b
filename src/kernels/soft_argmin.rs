//! Soft-argmin over the disparity axis (spec §6) as an online softmax over slabs of the cost volume,
//! writing the disparity cropped to the output size.

use super::{binding_error, slabs, window, window_bytes, KernelKey, Step};
use crate::error::Result;
use crate::gpu::{BufRange, Gpu};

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
    s.h as u64 * s.w as u64 * 12
}

/// Records the reduction. `state` holds [`state_bytes`]; `out` receives `ho * wo` f32.
pub fn record(
    gpu: &Gpu,
    label: &str,
    s: &SoftArgminShape,
    cost: &wgpu::Buffer,
    state: &wgpu::Buffer,
    out: &wgpu::Buffer,
) -> Result<Vec<Step>> {
    let plane = s.h as u64 * s.w as u64;
    let fits = |z0: u32, nz: u32| {
        window_bytes(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane) <= gpu.max_binding
    };
    let tiles =
        slabs(s.d, fits).ok_or_else(|| binding_error(gpu, label, window_bytes(gpu, 0, plane)))?;
    let n = tiles.len();
    let mut steps = Vec::new();
    for (t, &(d0, nd)) in tiles.iter().enumerate() {
        let cw = window(
            gpu,
            cost.size(),
            d0 as u64 * plane,
            (d0 + nd) as u64 * plane,
        );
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
            KernelKey::SoftArgmin,
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &[BufRange {
                buffer: cost,
                offset: cw.offset,
                size: cw.size,
            }],
            &[
                BufRange::whole(state),
                BufRange {
                    buffer: out,
                    offset: 0,
                    size: s.ho as u64 * s.wo as u64 * 4,
                },
            ],
            plane,
        )?);
    }
    Ok(steps)
}
