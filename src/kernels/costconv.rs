//! The two 3D convs that read the cost volume (l19: stride 1, l21: stride 2), factored by view.
//!
//! Every level of the cost volume (spec §4) is the left features, unshifted, stacked on the right
//! features shifted by the level. A 3x3x3 conv over it is therefore, for each tap row kd, a 2D conv of
//! the left features that is the same at every level, plus a 2D conv of the right features read at a
//! position shifted by the level. `cost_prep.wgsl` computes those 2D maps once (3 tap rows x 3 maps,
//! 27 x 2F x cout multiply-adds per map pixel, i.e. about 1/D of the dense conv), and
//! `cost_combine.wgsl` sums up to nine map values per output element. Same arithmetic as the dense conv
//! (the products are identical, only the order of the additions differs); l19 drops from
//! D x 27 x 2F to ~27 x 2F multiply-adds per output pixel and channel.

use super::conv3d::Conv3dShape;
use super::{ocb_for, pad_bias, window_bytes, KernelKey, Kernels, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

/// Maps per tap row: A (left view), B (right view) and Bp (right view, tap kx = 2 only).
pub const NSUB: u32 = 3;

/// Map columns per invocation of the prep kernel.
pub const XB: u32 = 4;

/// Prep weights, one block per (kd, sub-map, output-channel block) in that order, each
/// `[feat][9 taps][ocb]` ([`pack`]), and the bias (padded).
pub struct CostWeights {
    pub weight: wgpu::Buffer,
    pub bias: wgpu::Buffer,
    pub ocb: u32,
}

/// Map height and width of a cost-volume conv: the output height, the output width + 2 (the right-view
/// maps are indexed by x - d + 2, which is >= 0 wherever they can be nonzero).
pub fn map_dims(s: &Conv3dShape) -> (u32, u32) {
    let (_, h, w) = s.out_dims();
    (h, w + 2)
}

/// f32 elements of one tap row's maps.
pub fn maps_per_kd(s: &Conv3dShape) -> u64 {
    let (h, wm) = map_dims(s);
    NSUB as u64 * s.cout as u64 * h as u64 * wm as u64
}

/// f32 elements of the whole maps tensor `[3 kd][NSUB][cout][h][wm]`.
pub fn maps_len(s: &Conv3dShape) -> u64 {
    3 * maps_per_kd(s)
}

/// Multiply-adds the prep kernel does (zero taps included), the factored conv's arithmetic.
pub fn macs(s: &Conv3dShape) -> u64 {
    maps_len(s) * s.cost.unwrap_or(0) as u64 * 9
}

/// Packs a cost-volume conv's weights (PyTorch `[cout][2 feat][3][3][3]`, batch norm folded) for
/// `cost_prep.wgsl`: for each tap row kd and sub-map m, the sub-map's 2D taps `[cout][feat][9]`
/// (sub-map 0 the left-view channels, 1 the right-view channels, 2 their kx = 2 taps only, zero
/// elsewhere) in output-channel blocks ([`super::pack::pack_blocks`]); one dispatch binds one block.
pub fn pack(cout: u32, feat: u32, weight: &[f32]) -> (Vec<f32>, u32) {
    let (co, f) = (cout as usize, feat as usize);
    assert_eq!(weight.len(), co * 2 * f * 27, "cost conv weight size");
    let ocb = ocb_for(cout) as usize;
    let mut out = Vec::new();
    for kd in 0..3 {
        for m in 0..NSUB as usize {
            let mut sub = vec![0.0f32; co * f * 9];
            for o in 0..co {
                for c in 0..f {
                    let ch = if m == 0 { c } else { f + c };
                    for t in 0..9 {
                        if m < 2 || t % 3 == 2 {
                            sub[(o * f + c) * 9 + t] = weight[(o * 2 * f + ch) * 27 + kd * 9 + t];
                        }
                    }
                }
            }
            out.extend(super::pack::pack_blocks(&sub, co, f, 9, ocb));
        }
    }
    (out, ocb as u32)
}

impl CostWeights {
    pub fn upload(
        gpu: &Kernels,
        label: &str,
        cout: u32,
        feat: u32,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<Self> {
        let (w, ocb) = pack(cout, feat, weight);
        let uniform = uniform_blocks(gpu, feat, ocb);
        Ok(CostWeights {
            weight: super::pack::upload_windowed(gpu, &format!("{label}.prep"), w, uniform)?,
            bias: gpu.upload(&format!("{label}.bias"), &pad_bias(bias, ocb as usize))?,
            ocb,
        })
    }

    /// The binding of block (kd, sub-map m, output-channel block ob) for `feat` channels per view:
    /// a uniform window from its start where blocks fit one ([`uniform_blocks`]), else the block.
    fn block(&self, gpu: &Kernels, feat: u32, kd: u32, m: u32, ob: u32, nob: u32) -> BufRange<'_> {
        let len = feat as u64 * 9 * self.ocb as u64 * 4;
        let stride = super::pack::block_stride(feat as usize, 9, self.ocb as usize) as u64 * 4;
        super::pack::weight_window(
            &self.weight,
            ((kd * NSUB + m) * nob + ob) as u64 * stride,
            len,
            uniform_blocks(gpu, feat, self.ocb),
        )
    }
}

/// Whether the prep kernel's weight blocks (`feat * 9 * ocb` f32s) are bound as uniform buffers
/// ([`super::pack::fits_uniform`]), else as storage.
pub fn uniform_blocks(gpu: &crate::gpu::Gpu, feat: u32, ocb: u32) -> bool {
    super::pack::fits_uniform(gpu, feat as u64 * 9 * ocb as u64 * 4)
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct PrepParams {
    feat: u32,
    cout: u32,
    hin: u32,
    win: u32,
    hm: u32,
    wm: u32,
    kd: u32,
    m: u32,
    out_off: u32,
    ob: u32,
    _p: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CombineParams {
    cout: u32,
    dsrc: u32,
    win: u32,
    hout: u32,
    wout: u32,
    wm: u32,
    z0: u32,
    nz: u32,
    stride: u32,
    flags: u32,
    out_off: u32,
    total: u32,
    m0_off: u32,
    m1_off: u32,
    m2_off: u32,
    nw: u32,
}

/// Whether the factored form can run under the device's binding limit: the features and one tap
/// row's maps must each fit one binding, and so must one output slice next to them.
pub fn fits(gpu: &Kernels, s: &Conv3dShape) -> bool {
    let (_, h, w) = s.out_dims();
    let per = maps_per_kd(s);
    // maps and features are f32; the output slice is sized as f32 too (an f16 output only needs less)
    window_bytes(gpu, 0, per, 4) <= gpu.max_binding
        && window_bytes(gpu, 0, s.in_len(), 4) <= gpu.max_binding
        && window_bytes(gpu, 0, s.cout as u64 * h as u64 * w as u64, 4) <= gpu.max_binding
}

/// Records `out = relu?(ccv?(conv3d(cost volume of feat) + bias))` in the factored form, with `maps` (of
/// [`maps_len`] elements) as scratch, the epilogue's ReLU and CCVNorm as `ep` says (no skip). The
/// caller checks [`fits`] first.
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    w: &CostWeights,
    feat: TRef<'_>,
    maps: TRef<'_>,
    out: TRef<'_>,
    ep: super::conv3d::Epilogue<'_>,
) -> Result<Vec<Step>> {
    assert!(!ep.relu_after && !ep.in_place_skip, "{label}: no skip");
    let (relu, ccv) = (ep.relu, ep.ccv);
    let f = s.cost.expect("cost-volume conv");
    assert_eq!(s.cin, 2 * f, "{label}: cin = 2 feat");
    let (dout, hout, wout) = s.out_dims();
    let (hm, wm) = map_dims(s);
    let per = maps_per_kd(s);
    let nob = s.cout.div_ceil(w.ocb);
    let fw = feat.window(gpu, 0, s.in_len());
    let mut steps = Vec::new();
    let mwin: Vec<_> = (0..3u64)
        .map(|kd| maps.window(gpu, kd * per, (kd + 1) * per))
        .collect();
    let key = KernelKey::CostPrep {
        ocb: w.ocb,
        xb: XB,
        stride: s.stride,
        uniform: uniform_blocks(gpu, f, w.ocb),
    };
    for (kd, mw) in mwin.iter().enumerate() {
        for m in 0..NSUB {
            for ob in 0..nob {
                let p = PrepParams {
                    feat: f,
                    cout: s.cout,
                    hin: s.hin,
                    win: s.win,
                    hm,
                    wm,
                    kd: kd as u32,
                    m,
                    out_off: mw.elem_off.wrapping_sub((kd as u64 * per) as u32),
                    ob,
                    _p: [0; 2],
                };
                steps.push(gpu.step_grid(
                    key,
                    &format!("{label}.prep[{kd}]"),
                    bytemuck::bytes_of(&p),
                    &[feat.bind(fw), w.block(gpu, f, kd as u32, m, ob, nob)],
                    &[maps.bind(*mw)],
                    [(hm * wm.div_ceil(XB)).div_ceil(super::WG), 1, 1],
                )?);
            }
        }
    }
    let plane = s.cout as u64 * hout as u64 * wout as u64;
    let fits_slab = |z0: u32, nz: u32| {
        window_bytes(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane, out.elem) <= gpu.max_binding
    };
    let tiles = super::slabs(dout, fits_slab)
        .ok_or_else(|| super::binding_error(gpu, label, window_bytes(gpu, 0, plane, out.elem)))?;
    for (t, &(z0, nz)) in tiles.iter().enumerate() {
        let ow = out.window(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane);
        let total = plane;
        let m_off =
            [0u64, 1, 2].map(|kd| mwin[kd as usize].elem_off.wrapping_sub((kd * per) as u32));
        let p = CombineParams {
            cout: s.cout,
            dsrc: s.din,
            win: s.win,
            hout,
            wout,
            wm,
            z0,
            nz,
            stride: s.stride,
            flags: relu as u32,
            out_off: ow.elem_off,
            total: total as u32,
            m0_off: m_off[0],
            m1_off: m_off[1],
            m2_off: m_off[2],
            nw: super::ccvnorm::Fused::words(ccv),
        };
        steps.push(gpu.step(
            KernelKey::CostCombine {
                ccv: super::ccvnorm::Fused::key(ccv),
                io: super::Io::of(&maps, &out),
            },
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &[
                maps.bind(mwin[0]),
                maps.bind(mwin[1]),
                maps.bind(mwin[2]),
                BufRange::whole(&w.bias),
            ],
            &[&[out.bind(ow)][..], &super::ccvnorm::Fused::bindings(ccv)].concat(),
            total,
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
        let prep = crate::uniform_layout!(PrepParams {
            feat,
            cout,
            hin,
            win,
            hm,
            wm,
            kd,
            m,
            out_off,
            ob,
            _p
        });
        for uniform in [false, true] {
            check_uniform(
                KernelKey::CostPrep {
                    ocb: 16,
                    xb: 2,
                    stride: 1,
                    uniform,
                },
                prep.clone(),
            );
        }
        let comb = crate::uniform_layout!(CombineParams {
            cout,
            dsrc,
            win,
            hout,
            wout,
            wm,
            z0,
            nz,
            stride,
            flags,
            out_off,
            total,
            m0_off,
            m1_off,
            m2_off,
            nw
        });
        check_uniform(
            KernelKey::CostCombine {
                ccv: 0,
                io: Io::default(),
            },
            comb,
        );
    }
}
