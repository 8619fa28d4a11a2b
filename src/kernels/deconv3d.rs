//! ConvTranspose3d (k 3, stride 2, pad 1, output_padding 1) in gather form, with bias and fused ReLU /
//! skip add. Tiled along the output D so that every binding fits the storage-binding limit.

use super::conv3d::Epilogue;
use super::pack::{fits_uniform, upload_windowed, weight_window, ConvSlab, BLOCK_ALIGN};
use super::{binding_error, slabs, window_bytes, KernelKey, Kernels, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

/// Input `[din][cin][hin][win]` → output `[2 din][cout][2 hin][2 win]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Deconv3dShape {
    pub cin: u32,
    pub cout: u32,
    pub din: u32,
    pub hin: u32,
    pub win: u32,
}

impl Deconv3dShape {
    pub fn out_dims(&self) -> (u32, u32, u32) {
        (2 * self.din, 2 * self.hin, 2 * self.win)
    }
    pub fn out_len(&self) -> u64 {
        8 * self.din as u64 * self.cout as u64 * self.hin as u64 * self.win as u64
    }
    pub fn in_len(&self) -> u64 {
        self.din as u64 * self.cin as u64 * self.hin as u64 * self.win as u64
    }
    /// Multiply-accumulates actually performed (27 taps per input voxel, minus the clipped border).
    pub fn macs(&self) -> u64 {
        let taps = |n: u64| 3 * n - 1;
        taps(self.din as u64)
            * taps(self.hin as u64)
            * taps(self.win as u64)
            * self.cin as u64
            * self.cout as u64
    }
}

/// Transposed-conv weights on the device (packed like a conv after transposing in/out).
pub type DeconvWeights = super::PackedConv;

/// Uploads PyTorch ConvTranspose3d weights `[cin][cout][3][3][3]` and bias `[cout]`.
pub fn upload(
    gpu: &Kernels,
    label: &str,
    s: &Deconv3dShape,
    weight: &[f32],
    bias: &[f32],
) -> Result<DeconvWeights> {
    upload_blocked(gpu, label, s, weight, bias, None)
}

/// [`upload`] with the output-channel block of a layer of more than one output channel chosen by
/// the caller (8 or 16; `None`: the default below), for benches that compare the two.
pub fn upload_blocked(
    gpu: &Kernels,
    label: &str,
    s: &Deconv3dShape,
    weight: &[f32],
    bias: &[f32],
    block: Option<u32>,
) -> Result<DeconvWeights> {
    let (ci, co) = (s.cin as usize, s.cout as usize);
    assert_eq!(weight.len(), ci * co * 27, "{label}: weight size");
    if co == 1 && ci % 4 == 0 {
        // one output channel (l37): `[cin/4][27]` vec4s over four input channels (ocb 1 marks it)
        let mut t = vec![0.0f32; weight.len()];
        for i in 0..ci {
            for k in 0..27 {
                t[((i / 4) * 27 + k) * 4 + i % 4] = weight[i * 27 + k];
            }
        }
        return Ok(DeconvWeights {
            weight: upload_windowed(gpu, &format!("{label}.weight"), t, c1_uniform(gpu, s.cin))?,
            bias: gpu.upload(&format!("{label}.bias"), bias)?,
            ocb: 1,
        });
    }
    // transpose to [cout][cin][27] and reuse the conv packing
    let mut t = vec![0.0f32; weight.len()];
    for i in 0..ci {
        for o in 0..co {
            for k in 0..27 {
                t[(o * ci + i) * 27 + k] = weight[(i * co + o) * 27 + k];
            }
        }
    }
    // blocks of 16 output channels (8 where asked): with 8 x positions per invocation over >= 32
    // input columns (tune::deconv3d_row_block) that measured fastest on lavapipe for the halving l36
    // too (64->32 at 128x256, `cargo bench --bench kernels -- 128 256`, one run: 870 ms with 16
    // channels, 1,060 ms with 8; l35 64->64: 153 ms against 263 ms)
    let ocb = match block {
        Some(b) if s.cout > 4 => {
            assert!(b == 8 || b == 16, "{label}: output-channel block {b}");
            b
        }
        _ => super::ocb_for(s.cout),
    };
    let packed = pack_class_blocks(&t, s.cout as usize, s.cin as usize, ocb as usize);
    Ok(DeconvWeights {
        weight: upload_windowed(
            gpu,
            &format!("{label}.weight"),
            packed,
            uniform_weights(gpu, s.cin, ocb),
        )?,
        bias: gpu.upload(
            &format!("{label}.bias"),
            &super::pack::pad_bias(bias, ocb as usize),
        )?,
        ocb,
    })
}

/// Whether the weight blocks of a layer with `cin` input channels and `ocb`-channel blocks are bound
/// as uniform buffers ([`fits_uniform`] of the largest block, odd in every axis: 8 taps); else as
/// storage.
pub fn uniform_weights(gpu: &crate::gpu::Gpu, cin: u32, ocb: u32) -> bool {
    fits_uniform(gpu, cin as u64 * 8 * ocb as u64 * 4)
}

/// Whether the one-output-channel kernel's weights (`cin / 4 * 27` vec4s) are bound as a uniform
/// buffer ([`uniform_weights`]).
pub fn c1_uniform(gpu: &crate::gpu::Gpu, cin: u32) -> bool {
    fits_uniform(gpu, (cin as u64).div_ceil(4) * 27 * 16)
}

/// The taps of one parity along an axis, in the kernel's order: tap 1 for an even output, taps 2
/// (input t) then 0 (input t + 1) for an odd one.
fn parity_taps(odd: usize) -> &'static [usize] {
    if odd == 1 {
        &[2, 0]
    } else {
        &[1]
    }
}

/// The weight blocks of a transposed conv, one per (output-channel block, z parity, y parity, x
/// parity) in that order: (first f32, f32s), each starting at a multiple of [`BLOCK_ALIGN`] bytes.
pub fn class_blocks(cin: usize, ocb: usize, nob: usize) -> Vec<(usize, usize)> {
    let align = BLOCK_ALIGN as usize / 4;
    let mut at = 0;
    let mut v = Vec::with_capacity(nob * 8);
    for _ in 0..nob {
        for b in 0..8 {
            let taps = (1 + (b >> 2)) * (1 + (b >> 1 & 1)) * (1 + (b & 1));
            let len = cin * taps * ocb;
            v.push((at, len));
            at = (at + len).div_ceil(align) * align;
        }
    }
    v
}

/// Packs weights `[cout][cin][27]` (taps kd, kh, kw) into [`class_blocks`]: block (ob, zpar, py, px)
/// holds `[cin][z taps][y taps][x taps][ocb]`, the output channels of block ob, zero past `cout`.
pub fn pack_class_blocks(t: &[f32], cout: usize, cin: usize, ocb: usize) -> Vec<f32> {
    assert_eq!(t.len(), cout * cin * 27, "weight size");
    let nob = cout.div_ceil(ocb);
    let blocks = class_blocks(cin, ocb, nob);
    let mut out = vec![0.0f32; blocks.last().map_or(0, |&(a, n)| a + n)];
    for (bi, &(start, _)) in blocks.iter().enumerate() {
        let (ob, b) = (bi / 8, bi % 8);
        let (tz, ty, tx) = (
            parity_taps(b >> 2),
            parity_taps(b >> 1 & 1),
            parity_taps(b & 1),
        );
        let mut at = start;
        for i in 0..cin {
            for &kz in tz {
                for &ky in ty {
                    for &kx in tx {
                        for j in 0..ocb {
                            let o = ob * ocb + j;
                            if o < cout {
                                out[at] = t[(o * cin + i) * 27 + kz * 9 + ky * 3 + kx];
                            }
                            at += 1;
                        }
                    }
                }
            }
        }
    }
    out
}

/// The tuner's key of a transposed conv with weights blocked by `ocb` output channels (1: the
/// one-channel kernel).
pub fn tune_key(s: &Deconv3dShape, ocb: u32, io: super::Io) -> super::TuneKey {
    super::TuneKey::Deconv3d {
        cin: s.cin,
        cout: s.cout,
        din: s.din,
        hin: s.hin,
        win: s.win,
        ocb,
        io,
    }
}

pub use super::tune::{deconv3d_row_block as row_block, XB_C1};

/// The uniform of `shaders/deconv3d.wgsl` (one parity class of one channel block per dispatch) and of
/// `shaders/deconv3d_c1.wgsl` (which leaves `ob`, `skip_off`, `cls` and `nw` unused).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    cin: u32,
    cout: u32,
    din: u32,
    hin: u32,
    win: u32,
    dout: u32,
    hout: u32,
    wout: u32,
    z0: u32,
    ob: u32,
    flags: u32,
    in_off: u32,
    out_off: u32,
    skip_off: u32,
    cls: u32,
    nw: u32,
}

/// Records `out = relu?(ccv?(deconv(input) + bias)) (+ skip)`, the epilogue as `ep` says
/// ([`Epilogue`]; `in_place_skip` adds `out`'s own value, the skip being `out` itself).
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &Deconv3dShape,
    w: &DeconvWeights,
    input: TRef<'_>,
    skip: Option<TRef<'_>>,
    out: TRef<'_>,
    ep: Epilogue<'_>,
) -> Result<Vec<Step>> {
    assert!(
        !ep.relu_after,
        "{label}: the transposed conv has no ReLU after the add"
    );
    let Epilogue {
        ccv,
        relu,
        in_place_skip,
        ..
    } = ep;
    assert!(!(in_place_skip && skip.is_some()), "{label}: two skips");
    if w.ocb == 1 {
        assert!(
            skip.is_none() && !in_place_skip,
            "{label}: one-channel kernel has no skip"
        );
        return record_c1(gpu, label, s, w, input, out, relu);
    }
    let (dout, hout, wout) = s.out_dims();
    let Slabs {
        out_plane,
        in_range,
        tiles,
    } = slab_plan(gpu, label, s, s.cout, (input.elem, out.elem), false)?;
    let nob = s.cout.div_ceil(w.ocb);
    let blocks = class_blocks(s.cin as usize, w.ocb as usize, nob as usize);
    let uniform = uniform_weights(gpu, s.cin, w.ocb);
    // outputs per invocation along x (within one parity class): tuned, else row_block
    let io = super::Io::of(&input, &out);
    let xb = gpu.row_block(&tune_key(s, w.ocb, io));
    let nblk = s.hin * s.win.div_ceil(xb);
    let wg = super::plane_wg(nblk);
    let key = KernelKey::Deconv3d {
        ocb: w.ocb,
        xb,
        ccv: super::ccvnorm::Fused::key(ccv),
        io,
        wg,
        uniform,
    };
    let mut steps = Vec::new();
    for (t, &(z0, nz)) in tiles.iter().enumerate() {
        let outs = (z0 as u64 * out_plane, (z0 + nz) as u64 * out_plane);
        let slab = ConvSlab::new(gpu, input, in_range(z0, nz), out, outs, skip);
        let mut reads = slab.reads(w);
        for (bi, &(start, len)) in blocks.iter().enumerate() {
            let (ob, b) = (bi as u32 / 8, bi as u32 % 8);
            // the slab's output slices of this parity: zf, zf + 2, ... below z0 + nz
            let zf = z0 + ((b >> 2) + z0) % 2;
            if zf >= z0 + nz {
                continue;
            }
            reads[1] = weight_window(&w.weight, start as u64 * 4, len as u64 * 4, uniform);
            let p = Params {
                cin: s.cin,
                cout: s.cout,
                din: s.din,
                hin: s.hin,
                win: s.win,
                dout,
                hout,
                wout,
                z0: zf,
                ob,
                flags: relu as u32 | (skip.is_some() as u32) << 1 | (in_place_skip as u32) << 2,
                in_off: slab.iw.elem_off,
                out_off: slab.ow.elem_off,
                skip_off: slab.sw.elem_off,
                cls: b & 3,
                nw: super::ccvnorm::Fused::words(ccv),
            };
            steps.push(gpu.step_grid(
                key,
                &format!("{label}[{t}]"),
                bytemuck::bytes_of(&p),
                &reads,
                &slab.writes(ccv),
                [nblk.div_ceil(wg), (z0 + nz - zf).div_ceil(2), 1],
            )?);
        }
    }
    Ok(steps)
}

/// How a transposed conv is split into D slabs: the output plane (elements per output slice), the
/// input window of a slab, and the slabs whose windows fit one binding.
struct Slabs {
    out_plane: u64,
    in_range: Box<dyn Fn(u32, u32) -> (u64, u64)>,
    tiles: Vec<(u32, u32)>,
}

/// `elems`: bytes per element of the input and of the output. `pairs`: slabs of whole output slice
/// pairs (2t, 2t + 1), as the one-channel kernel computes them.
fn slab_plan(
    gpu: &Kernels,
    label: &str,
    s: &Deconv3dShape,
    cout: u32,
    elems: (u64, u64),
    pairs: bool,
) -> Result<Slabs> {
    let (ie, oe) = elems;
    let (dout, hout, wout) = s.out_dims();
    let out_plane = cout as u64 * hout as u64 * wout as u64;
    let in_plane = s.cin as u64 * s.hin as u64 * s.win as u64;
    let din = s.din as u64;
    // output slice z reads input slices z/2 and z/2 + 1
    let in_range = move |z0: u32, nz: u32| {
        let lo = (z0 / 2) as u64;
        let hi = (((z0 + nz - 1) / 2 + 2) as u64).min(din);
        (lo * in_plane, hi * in_plane)
    };
    let fits = |z0: u32, nz: u32| {
        let (a, b) = in_range(z0, nz);
        window_bytes(gpu, z0 as u64 * out_plane, (z0 + nz) as u64 * out_plane, oe)
            <= gpu.max_binding
            && window_bytes(gpu, a, b, ie) <= gpu.max_binding
    };
    let err = || {
        binding_error(
            gpu,
            label,
            window_bytes(gpu, 0, (1 + pairs as u64) * out_plane, oe)
                + window_bytes(gpu, 0, 2 * in_plane, ie),
        )
    };
    let tiles = if pairs {
        // dout = 2 din: slabs of input slices, each the output pair it feeds
        slabs(s.din, |t0, nt| fits(2 * t0, 2 * nt))
            .ok_or_else(err)?
            .into_iter()
            .map(|(t0, nt)| (2 * t0, 2 * nt))
            .collect()
    } else {
        slabs(dout, fits).ok_or_else(err)?
    };
    Ok(Slabs {
        out_plane,
        in_range: Box::new(in_range),
        tiles,
    })
}

/// The one-output-channel transposed conv (`shaders/deconv3d_c1.wgsl`).
fn record_c1(
    gpu: &Kernels,
    label: &str,
    s: &Deconv3dShape,
    w: &DeconvWeights,
    input: TRef<'_>,
    out: TRef<'_>,
    relu: bool,
) -> Result<Vec<Step>> {
    let (dout, hout, wout) = s.out_dims();
    let Slabs {
        out_plane,
        in_range,
        tiles,
    } = slab_plan(gpu, label, s, 1, (input.elem, out.elem), true)?;
    let io = super::Io::of(&input, &out);
    let xb = gpu.row_block(&tune_key(s, w.ocb, io));
    let uniform = c1_uniform(gpu, s.cin);
    let weights = weight_window(&w.weight, 0, w.weight.size(), uniform);
    let mut steps = Vec::new();
    for (t, &(z0, nz)) in tiles.iter().enumerate() {
        let ow = out.window(gpu, z0 as u64 * out_plane, (z0 + nz) as u64 * out_plane);
        let (a, b) = in_range(z0, nz);
        let iw = input.window(gpu, a, b);
        let p = Params {
            cin: s.cin,
            cout: 1,
            din: s.din,
            hin: s.hin,
            win: s.win,
            dout,
            hout,
            wout,
            z0,
            ob: 0,
            flags: relu as u32,
            in_off: iw.elem_off,
            out_off: ow.elem_off,
            skip_off: 0,
            cls: 0,
            nw: 0,
        };
        steps.push(gpu.step_grid(
            KernelKey::Deconv3dC1 { xb, io, uniform },
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &[input.bind(iw), weights, BufRange::whole(&w.bias)],
            &[out.bind(ow)],
            [(s.hin * s.win.div_ceil(xb)).div_ceil(super::WG), nz / 2, 1],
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
        let io = Io::default();
        let p = crate::uniform_layout!(Params {
            cin,
            cout,
            din,
            hin,
            win,
            dout,
            hout,
            wout,
            z0,
            ob,
            flags,
            in_off,
            out_off,
            skip_off,
            cls,
            nw
        });
        for uniform in [false, true] {
            let key = KernelKey::Deconv3d {
                ocb: 16,
                xb: 2,
                ccv: 0,
                io,
                wg: 64,
                uniform,
            };
            check_uniform(key, p.clone());
            check_uniform(KernelKey::Deconv3dC1 { xb: 2, io, uniform }, p.clone());
        }
    }

    #[test]
    fn class_blocks_hold_each_tap_of_each_parity_once() {
        // cout 5 in blocks of 4: every (o, i, tap) lands in exactly one block, the one whose parities
        // use the tap (tap 1 of an axis: even; taps 0 and 2: odd), each block 256-byte aligned
        let (cout, cin, ocb) = (5usize, 3usize, 4usize);
        let t: Vec<f32> = (0..cout * cin * 27).map(|v| v as f32 + 1.0).collect();
        let packed = pack_class_blocks(&t, cout, cin, ocb);
        let blocks = class_blocks(cin, ocb, 2);
        assert_eq!(blocks.len(), 16);
        assert!(blocks.iter().all(|&(a, _)| a % 64 == 0));
        let mut seen = vec![0u32; t.len()];
        for &v in &packed {
            if v != 0.0 {
                seen[v as usize - 1] += 1;
            }
        }
        for (idx, &n) in seen.iter().enumerate() {
            assert_eq!(n, 1, "weight {idx} placed {n} times");
        }
        // block (ob 0, z odd, y even, x odd): [cin][z taps 2, 0][y tap 1][x taps 2, 0][ocb]
        let (start, len) = blocks[0b101];
        assert_eq!(len, cin * 4 * ocb);
        let at = |i: usize, zt: usize, xt: usize, j: usize| {
            packed[start + ((i * 2 + zt) * 2 + xt) * ocb + j]
        };
        let want =
            |o: usize, i: usize, kz: usize, kx: usize| t[(o * cin + i) * 27 + kz * 9 + 3 + kx];
        assert_eq!(at(2, 0, 1, 3), want(3, 2, 2, 0));
        assert_eq!(at(1, 1, 0, 0), want(0, 1, 0, 2));
        // block of ob 1: channel 4, then zeros for 5..7
        let (s1, _) = blocks[8];
        assert_eq!(packed[s1], t[(4 * cin) * 27 + 13]);
        assert_eq!(packed[s1 + 1], 0.0);
    }
}
