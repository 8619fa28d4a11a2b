//! Conv3d 3x3x3 stride 1 (pad 1) by Winograd F(m x m x m, 3x3x3) in three passes, the form of a
//! batched matrix product, for two tile sizes ([`Tile`]): F(2,3) (m = 2, 4x4x4 transformed tiles) and
//! F(4,3) (m = 4, 6x6x6). The passes: the input transform of every tile (`shaders/wino_in.wgsl`,
//! `wino4_in.wgsl`), n^3 (n = m + 2) independent products of the transformed input by the transformed
//! weights summed over input channels (`shaders/wino_gemm.wgsl`, register-blocked over tiles and
//! output channels, so each loaded weight serves several tiles), and the output transform with the
//! conv3d epilogue: bias, CCVNorm, ReLU, skip add (`shaders/wino_out.wgsl`, `wino4_out.wgsl`). F(2,3)
//! takes the one-pass form's weights, F(4,3) its own (both from [`Tile::upload`]); both
//! compute the function of [`super::conv3d`] up to rounding (F(4,3)'s transforms have coefficients up
//! to 8 and 16/15, so it rounds a few times more than F(2,3)'s 0, ±1, ±1/2).
//!
//! Multiplies per output, input and output channel: 27 direct, 64 / 8 = 8 for F(2,3), 216 / 64 = 3.375
//! for F(4,3). The transformed input and the products of a slab live in a scratch buffer (a plan's
//! layers share one: `model::plan::scratch_need`), 4 bytes per value: n^3 * cin and n^3 * cout
//! (padded) values per tile, 8 (F(2,3)) or 3.375 (F(4,3)) times the layer's input activation and
//! that times cout / cin. Slabs are runs of tile rows (D tile, H tile) sized so that each of the two
//! stays under [`SCRATCH_BUDGET`] and the storage-binding limit, and the input and output windows
//! under the binding limit.
//!
//! Which form a layer runs is its row block in the tuner's table: [`FORM`] selects F(2,3) in this
//! form, [`FORM4`] F(4,3).

use super::conv3d::Conv3dShape;
use super::pack::epilogue_flags;
use super::{KernelKey, Kernels, PackedConv, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

mod rows;
use rows::{gemm_wg, padded, ranges, scratch_bytes, slab_plan};

/// The row block values that select this form of a stride-1 conv3d with F(2,3) and F(4,3) tiles (the
/// tuner's side: [`super::tune`]).
pub use super::tune::{WINOGRAD_SPLIT4_FORM as FORM4, WINOGRAD_SPLIT_FORM as FORM};

/// The tile of the three-pass form: F(2x2x2, 3x3x3) or F(4x4x4, 3x3x3); or F(4x4, 3x3) over the one
/// D slice of a volume whose kernel has only its middle D tap row: the 3x3 conv2d that
/// [`super::conv2d`] runs as a one-slice conv3d (36 products per 16 outputs, against 9 multiplies per
/// output direct).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tile {
    F2,
    F4,
    F4Plane,
}

impl Tile {
    /// Outputs per tile along each axis.
    pub fn m(self) -> u32 {
        match self {
            Tile::F2 => 2,
            Tile::F4 | Tile::F4Plane => 4,
        }
    }
    /// Whether the tile is the one-slice F(4x4, 3x3).
    pub fn plane(self) -> bool {
        self == Tile::F4Plane
    }
    /// Transformed values per tile (n^3, n = m + 2; n^2 for the plane tile): the number of products
    /// of the middle pass.
    pub fn positions(self) -> u32 {
        (self.m() + 2).pow(if self.plane() { 2 } else { 3 })
    }
    /// The row block value of the tuner's table that selects this tile ([`FORM`], [`FORM4`]; the
    /// plane tile is not tuned: [`super::conv2d::winograd_plane`] decides, and it reports as F(4,3)).
    pub fn form(self) -> u32 {
        match self {
            Tile::F2 => FORM,
            Tile::F4 | Tile::F4Plane => FORM4,
        }
    }
    /// The tile a row block value selects, if it selects this form.
    pub fn of_form(x: u32) -> Option<Tile> {
        [Tile::F2, Tile::F4].into_iter().find(|t| t.form() == x)
    }
    /// Multiplies of the Winograd form with this tile (the element-wise products; the transforms are
    /// additions and the host-side weight transform): `positions` per tile per input and output
    /// channel. F(2,3)'s count is also the one-pass form's.
    pub fn macs(self, s: &Conv3dShape) -> u64 {
        let t = |n: u32| n.div_ceil(self.m()) as u64;
        t(s.din) * t(s.hin) * t(s.win) * self.positions() as u64 * s.cin as u64 * s.cout as u64
    }
    /// Uploads conv3d weights `[cout][cin][27]` (batch norm folded) transformed for this tile
    /// ([`super::winograd::transform_weights`] / [`super::winograd::transform_weights4`]; the plane
    /// tile transforms the middle D tap row only, [`super::winograd::transform_weights4_plane`]), and
    /// the bias; `Tile::F2`'s weights also serve the one-pass form ([`super::winograd`]).
    pub fn upload(
        self,
        gpu: &crate::gpu::Gpu,
        label: &str,
        cout: u32,
        cin: u32,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<PackedConv> {
        let (cout, cin, ocb) = (cout as usize, cin as usize, super::winograd::OCB as usize);
        let (u, label) = match self {
            Tile::F2 => (
                super::winograd::transform_weights(weight, cout, cin, ocb),
                label.to_string(),
            ),
            Tile::F4 => (
                super::winograd::transform_weights4(weight, cout, cin, ocb),
                format!("{label}.f4"),
            ),
            Tile::F4Plane => (
                super::winograd::transform_weights4_plane(weight, cout, cin, ocb),
                format!("{label}.f4plane"),
            ),
        };
        super::winograd::upload_transformed(gpu, &label, &u, bias)
    }
}

/// Output channels per invocation of the product pass, and tiles per invocation (a multiple of 4: the
/// pass loads and stores vec4s of consecutive tiles).
pub const OCB: u32 = 16;
pub const TB: u32 = 8;

/// The most bytes of transformed input, and of products, one slab keeps (each; the binding limit
/// also applies).
pub const SCRATCH_BUDGET: u64 = 32 << 20;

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

/// Scratch bytes the layer needs (one buffer, reused by its slabs, and shareable by every layer of a
/// plan that runs one after the other): see [`record`].
pub fn scratch_need(
    gpu: &Kernels,
    s: &Conv3dShape,
    tile: Tile,
    ocb: u32,
    elems: (u64, u64),
) -> Result<u64> {
    let p = slab_plan(gpu, "winograd3", s, tile, ocb, elems)?;
    Ok(p.vbytes + p.mbytes)
}

/// Records the dispatches of one stride-1 conv3d in the three-pass Winograd form:
/// `out = relu?(ccv?(conv(input) + bias)) (+ skip)`, with `relu_after` as in
/// [`super::conv3d::record_with`]. `w` from [`Tile::upload`] for `tile`. `scratch`: at least
/// [`scratch_need`] bytes whose contents before and after are of no use (the layers of one plan share
/// one); without it the layer allocates its own.
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    w: &PackedConv,
    tile: Tile,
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
    assert!(
        !tile.plane() || s.din == 1,
        "{label}: the plane tile takes one D slice, not {}",
        s.din
    );
    // weights transformed for another tile would be read out of place: their sizes differ
    let coutp = s.cout.div_ceil(w.ocb) * w.ocb;
    assert_eq!(
        w.weight.size(),
        tile.positions() as u64 * s.cin as u64 * coutp as u64 * 4,
        "{label}: weights not transformed for {tile:?}"
    );
    let plan = slab_plan(gpu, label, s, tile, w.ocb, (input.elem, out.elem))?;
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
        tile,
        keys: [
            KernelKey::WinoIn {
                io,
                m: tile.m(),
                plane: tile.plane(),
            },
            KernelKey::WinoGemm {
                ocb: OCB,
                tb: TB,
                m: tile.m(),
                wg: gemm_wg(plan.most),
            },
            KernelKey::WinoOut {
                ccv: super::ccvnorm::Fused::key(ccv),
                io,
                m: tile.m(),
                plane: tile.plane(),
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
    tile: Tile,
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
        let m = self.tile.m();
        let (ntx, nty) = (s.win.div_ceil(m), s.hin.div_ceil(m));
        let cout4 = s.cout.div_ceil(self.w.ocb) * self.w.ocb / 4;
        let ntile = nr * ntx;
        let ntp = padded(ntile as u64) as u32;
        let (vb, mb) = scratch_bytes(gpu, s, self.tile, 4 * cout4, ntile as u64);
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
        let (in_range, out_range) = ranges(s, m);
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
        let KernelKey::WinoGemm { wg, .. } = kgemm else {
            unreachable!("the products pass")
        };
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
                [
                    ntile.div_ceil(wg * TB),
                    cout4 / (OCB / 4),
                    self.tile.positions(),
                ],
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
        for (m, plane) in [(2, false), (4, false), (4, true)] {
            check_uniform(
                KernelKey::WinoIn { io, m, plane },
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
                KernelKey::WinoGemm {
                    ocb: OCB,
                    tb: TB,
                    m,
                    wg: 8,
                },
                crate::uniform_layout!(GemmParams {
                    cin,
                    cout4,
                    ntile,
                    ntp
                }),
            );
            check_uniform(
                KernelKey::WinoOut {
                    ccv: 0,
                    io,
                    m,
                    plane,
                },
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
}
