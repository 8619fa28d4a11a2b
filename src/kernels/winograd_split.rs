//! Conv3d 3x3x3 stride 1 (pad 1) by Winograd F(2x2x2, 3x3x3) in three passes, the form of a batched
//! matrix product: the input transform of every tile (`shaders/wino_in.wgsl`), 64 independent products
//! of the transformed input by the transformed weights summed over input channels
//! (`shaders/wino_gemm.wgsl`, register-blocked over tiles and output channels, so each loaded weight
//! serves several tiles), and the output transform with the conv3d epilogue: bias, CCVNorm, ReLU, skip
//! add (`shaders/wino_out.wgsl`). Same weights as the one-pass form ([`super::winograd::upload`]), same
//! function as [`super::conv3d`] up to rounding.
//!
//! The transformed input and the products of a slab live in a scratch buffer (a plan's layers share
//! one: `model::plan::scratch_need`), 4 bytes per value: 64 * cin and 64 * cout (padded) values per
//! 2x2x2 tile, 8 and 8 * cout / cin times the layer's input activation. Slabs are runs of tile rows (D tile, H tile) sized so that each of the two stays
//! under [`SCRATCH_BUDGET`] and the storage-binding limit, and the input and output windows under the
//! binding limit.
//!
//! Which form a layer runs is its row block in the tuner's table: [`FORM`] selects this one.

use super::conv3d::Conv3dShape;
use super::pack::epilogue_flags;
use super::{binding_error, slabs, window_bytes, KernelKey, Kernels, PackedConv, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

/// The row block value that selects this form of a stride-1 conv3d (the tuner's side: [`super::tune`]).
pub use super::tune::WINOGRAD_SPLIT_FORM as FORM;

/// Output channels per invocation of the product pass, and tiles per invocation (a multiple of 4: the
/// pass loads and stores vec4s of consecutive tiles).
pub const OCB: u32 = 16;
pub const TB: u32 = 8;

/// The most bytes of transformed input, and of products, one slab keeps (each; the binding limit
/// also applies).
pub const SCRATCH_BUDGET: u64 = 16 << 20;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct InParams {
    cin: u32,
    d: u32,
    h: u32,
    w: u32,
    r0: u32,
    nr: u32,
    ntx: u32,
    nty: u32,
    in_off: u32,
    ntp: u32,
    _p: [u32; 2],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GemmParams {
    cin: u32,
    cout4: u32,
    ntile: u32,
    ntp: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct OutParams {
    cout: u32,
    coutp: u32,
    d: u32,
    h: u32,
    w: u32,
    r0: u32,
    nr: u32,
    ntx: u32,
    nty: u32,
    flags: u32,
    out_off: u32,
    skip_off: u32,
    nw: u32,
    ntp: u32,
    _p: [u32; 2],
}

/// The tile stride of the scratch arrays for `ntile` tiles: whole vec4s.
fn padded(ntile: u64) -> u64 {
    ntile.div_ceil(4) * 4
}

/// Bytes of transformed input and of products for `ntile` tiles (each padded to the binding alignment).
fn scratch_bytes(gpu: &Kernels, s: &Conv3dShape, coutp: u32, ntile: u64) -> (u64, u64) {
    let a = gpu.limits.min_storage_buffer_offset_alignment as u64;
    let v = (64 * s.cin as u64 * padded(ntile) * 4).div_ceil(a) * a;
    let m = (64 * coutp as u64 * padded(ntile) * 4).div_ceil(a) * a;
    (v, m)
}

/// The slabs of a layer (tile rows `(r0, nr)`) and the scratch bytes of the largest: transformed
/// input, products. `ocb`: the output-channel padding of the weights; `elems`: bytes per element of
/// the input and the output.
struct SlabPlan {
    rows: Vec<(u32, u32)>,
    vbytes: u64,
    mbytes: u64,
}

fn slab_plan(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    ocb: u32,
    (in_elem, out_elem): (u64, u64),
) -> Result<SlabPlan> {
    let (ntx, nty, ntz) = (s.win.div_ceil(2), s.hin.div_ceil(2), s.din.div_ceil(2));
    let coutp = s.cout.div_ceil(ocb) * ocb;
    let (in_range, out_range) = ranges(s);
    let budget = SCRATCH_BUDGET.min(gpu.max_binding);
    let fits = |r0: u32, nr: u32| {
        let (a, b) = out_range(r0, nr);
        let (c, d) = in_range(r0, nr);
        let (v, m) = scratch_bytes(gpu, s, coutp, nr as u64 * ntx as u64);
        window_bytes(gpu, a, b, out_elem) <= gpu.max_binding
            && window_bytes(gpu, c, d, in_elem) <= gpu.max_binding
            && v <= budget
            && m <= budget
    };
    let rows = slabs(ntz * nty, fits).ok_or_else(|| {
        let (v, m) = scratch_bytes(gpu, s, coutp, ntx as u64);
        binding_error(gpu, label, v.max(m))
    })?;
    let most = rows.iter().map(|&(_, nr)| nr).max().unwrap_or(1) as u64 * ntx as u64;
    let (vbytes, mbytes) = scratch_bytes(gpu, s, coutp, most);
    Ok(SlabPlan {
        rows,
        vbytes,
        mbytes,
    })
}

/// The element ranges of the input and of the output that the tile rows `r0 .. r0 + nr` read and
/// write (whole D slices: a slab's rows may start and end inside a D tile).
#[allow(clippy::type_complexity)]
fn ranges(
    s: &Conv3dShape,
) -> (
    impl Fn(u32, u32) -> (u64, u64) + '_,
    impl Fn(u32, u32) -> (u64, u64) + '_,
) {
    let nty = s.hin.div_ceil(2);
    let plane = s.cout as u64 * s.hin as u64 * s.win as u64;
    let in_plane = s.cin as u64 * s.hin as u64 * s.win as u64;
    let tz = move |r0: u32, nr: u32| (r0 / nty, (r0 + nr - 1) / nty + 1);
    let in_range = move |r0: u32, nr: u32| {
        let (z0, z1) = tz(r0, nr);
        let lo = (2 * z0 as i64 - 1).max(0) as u64;
        let hi = (2 * z1 as u64 + 1).min(s.din as u64);
        (lo * in_plane, hi * in_plane)
    };
    let out_range = move |r0: u32, nr: u32| {
        let (z0, z1) = tz(r0, nr);
        (2 * z0 as u64 * plane, (2 * z1).min(s.din) as u64 * plane)
    };
    (in_range, out_range)
}

/// Scratch bytes the layer needs (one buffer, reused by its slabs, and shareable by every layer of a
/// plan that runs one after the other): see [`record`].
pub fn scratch_need(gpu: &Kernels, s: &Conv3dShape, ocb: u32, elems: (u64, u64)) -> Result<u64> {
    let p = slab_plan(gpu, "winograd3", s, ocb, elems)?;
    Ok(p.vbytes + p.mbytes)
}

/// Records the dispatches of one stride-1 conv3d in the three-pass Winograd form:
/// `out = relu?(ccv?(conv(input) + bias)) (+ skip)`, with `relu_after` as in
/// [`super::conv3d::record_with`]. `w` from [`super::winograd::upload`]. `scratch`: at least
/// [`scratch_need`] bytes whose contents before and after are of no use (the layers of one plan share
/// one); without it the layer allocates its own.
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    w: &PackedConv,
    input: TRef<'_>,
    skip: Option<TRef<'_>>,
    out: TRef<'_>,
    relu: bool,
    ccv: Option<&super::ccvnorm::Fused<'_>>,
    relu_after: bool,
    scratch: Option<&wgpu::Buffer>,
) -> Result<Vec<Step>> {
    assert!(
        super::winograd::applies(s),
        "{label}: no Winograd form for {s:?}"
    );
    let plan = slab_plan(gpu, label, s, w.ocb, (input.elem, out.elem))?;
    let need = plan.vbytes + plan.mbytes;
    let own;
    let scratch = match scratch {
        Some(b) => {
            assert!(
                b.size() >= need,
                "{label}: scratch of {} B, {need} needed",
                b.size()
            );
            b
        }
        None => {
            own = gpu.storage(&format!("{label}.winograd.scratch"), need)?;
            &own
        }
    };
    let io = super::Io::of(&input, &out);
    let layer = Layer {
        gpu,
        label,
        s,
        w,
        input,
        skip,
        out,
        ccv,
        flags: epilogue_flags(relu, relu_after, skip.is_some()),
        keys: [
            KernelKey::WinoIn { io },
            KernelKey::WinoGemm { ocb: OCB, tb: TB },
            KernelKey::WinoOut {
                ccv: super::ccvnorm::Fused::key(ccv),
                io,
            },
        ],
        scratch,
        mbase: plan.vbytes,
    };
    let mut steps = Vec::with_capacity(3 * plan.rows.len());
    for (t, &(r0, nr)) in plan.rows.iter().enumerate() {
        steps.extend(layer.slab(t, r0, nr)?);
    }
    Ok(steps)
}

/// What the slabs of one layer share.
struct Layer<'a> {
    gpu: &'a Kernels,
    label: &'a str,
    s: &'a Conv3dShape,
    w: &'a PackedConv,
    input: TRef<'a>,
    skip: Option<TRef<'a>>,
    out: TRef<'a>,
    ccv: Option<&'a super::ccvnorm::Fused<'a>>,
    flags: u32,
    /// input transform, products, output transform
    keys: [KernelKey; 3],
    scratch: &'a wgpu::Buffer,
    /// byte offset of the products in the scratch buffer
    mbase: u64,
}

impl Layer<'_> {
    /// The three dispatches of slab `t`: tile rows `r0 .. r0 + nr`.
    fn slab(&self, t: usize, r0: u32, nr: u32) -> Result<[Step; 3]> {
        let (gpu, s, label) = (self.gpu, self.s, self.label);
        let (ntx, nty) = (s.win.div_ceil(2), s.hin.div_ceil(2));
        let cout4 = s.cout.div_ceil(self.w.ocb) * self.w.ocb / 4;
        let ntile = nr * ntx;
        let ntp = padded(ntile as u64) as u32;
        let (vb, mb) = scratch_bytes(gpu, s, 4 * cout4, ntile as u64);
        let vr = BufRange {
            buffer: self.scratch,
            offset: 0,
            size: vb,
        };
        let mr = BufRange {
            buffer: self.scratch,
            offset: self.mbase,
            size: mb,
        };
        let (in_range, out_range) = ranges(s);
        let slab = super::pack::ConvSlab::new(
            gpu,
            self.input,
            in_range(r0, nr),
            self.out,
            out_range(r0, nr),
            self.skip,
        );
        let pin = InParams {
            cin: s.cin,
            d: s.din,
            h: s.hin,
            w: s.win,
            r0,
            nr,
            ntx,
            nty,
            in_off: slab.iw.elem_off,
            ntp,
            _p: [0; 2],
        };
        let pgemm = GemmParams {
            cin: s.cin,
            cout4,
            ntile,
            ntp,
        };
        let pout = OutParams {
            cout: s.cout,
            coutp: 4 * cout4,
            d: s.din,
            h: s.hin,
            w: s.win,
            r0,
            nr,
            ntx,
            nty,
            flags: self.flags,
            out_off: slab.ow.elem_off,
            skip_off: slab.sw.elem_off,
            nw: super::ccvnorm::Fused::words(self.ccv),
            ntp,
            _p: [0; 2],
        };
        let reads = slab.reads(self.w);
        let [kin, kgemm, kout] = self.keys;
        Ok([
            gpu.step_grid(
                kin,
                &format!("{label}.in[{t}]"),
                bytemuck::bytes_of(&pin),
                &reads[..1],
                &[vr],
                [ntile.div_ceil(super::WG), s.cin, 1],
            )?,
            gpu.step_grid(
                kgemm,
                &format!("{label}.gemm[{t}]"),
                bytemuck::bytes_of(&pgemm),
                &[vr, reads[1]],
                &[mr],
                [ntile.div_ceil(super::WG * TB), cout4 / (OCB / 4), 64],
            )?,
            gpu.step_grid(
                kout,
                &format!("{label}.out[{t}]"),
                bytemuck::bytes_of(&pout),
                &[mr, reads[2], reads[3]],
                &slab.writes(self.ccv),
                [ntile.div_ceil(super::WG), s.cout, 1],
            )?,
        ])
    }
}

#[cfg(test)]
mod uniform_tests {
    use super::*;

    #[test]
    fn uniforms_match_the_shaders() {
        use crate::kernels::registry::check_uniform;
        use crate::kernels::Io;
        let io = Io::default();
        check_uniform(
            KernelKey::WinoIn { io },
            crate::uniform_layout!(InParams {
                cin,
                d,
                h,
                w,
                r0,
                nr,
                ntx,
                nty,
                in_off,
                ntp,
                _p
            }),
        );
        check_uniform(
            KernelKey::WinoGemm { ocb: OCB, tb: TB },
            crate::uniform_layout!(GemmParams {
                cin,
                cout4,
                ntile,
                ntp
            }),
        );
        check_uniform(
            KernelKey::WinoOut { ccv: 0, io },
            crate::uniform_layout!(OutParams {
                cout,
                coutp,
                d,
                h,
                w,
                r0,
                nr,
                ntx,
                nty,
                flags,
                out_off,
                skip_off,
                nw,
                ntp,
                _p
            }),
        );
    }
}
