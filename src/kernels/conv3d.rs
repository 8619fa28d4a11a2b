//! Conv3d 3x3x3 (stride 1 or 2, pad 1) with bias and fused ReLU / skip add, optionally gathering its
//! input from the left/right feature pair as the cost volume of spec §4. Tiled along D so that every
//! binding stays under the device's storage-binding limit.

use super::pack::{epilogue_flags, ConvSlab};
use super::{binding_error, slabs, window_bytes, KernelKey, Kernels, Step, TRef};
use crate::error::Result;

/// Shape of one conv3d. Input `[din][cin][hin][win]`, output `[dout][cout][hout][wout]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv3dShape {
    pub cin: u32,
    pub cout: u32,
    pub din: u32,
    pub hin: u32,
    pub win: u32,
    pub stride: u32,
    /// `Some(feat)`: the input is the feature pair `[2][feat][hin][win]`, cin = 2*feat, din = disparities.
    pub cost: Option<u32>,
}

impl Conv3dShape {
    /// Output (D, H, W): n for stride 1, ceil(n/2) for stride 2.
    pub fn out_dims(&self) -> (u32, u32, u32) {
        let f = |n: u32| (n + 2 - 3) / self.stride + 1;
        (f(self.din), f(self.hin), f(self.win))
    }
    pub fn out_len(&self) -> u64 {
        let (d, h, w) = self.out_dims();
        d as u64 * self.cout as u64 * h as u64 * w as u64
    }
    pub fn in_len(&self) -> u64 {
        match self.cost {
            Some(f) => 2 * f as u64 * self.hin as u64 * self.win as u64,
            None => self.din as u64 * self.cin as u64 * self.hin as u64 * self.win as u64,
        }
    }
    /// Multiply-accumulates, one per weight tap inside the volume is not subtracted (dense count).
    pub fn macs(&self) -> u64 {
        self.out_len() * self.cin as u64 * 27
    }
}

pub use super::tune::{conv3d_row_block as row_block, XB, XB_WIDE};

/// The tuner's key of a conv3d with weights blocked by `ocb` output channels.
pub fn tune_key(s: &Conv3dShape, ocb: u32, io: super::Io) -> super::TuneKey {
    super::TuneKey::Conv3d {
        cin: s.cin,
        cout: s.cout,
        din: s.din,
        hin: s.hin,
        win: s.win,
        stride: s.stride,
        cost: s.cost.is_some(),
        ocb,
        io,
    }
}

/// Conv3d weights on the device.
pub type Conv3dWeights = super::PackedConv;

impl super::ConvShape for Conv3dShape {
    fn conv_dims(&self) -> (u32, u32, u32) {
        (self.cout, self.cin, 27)
    }
    /// One dispatch per output-channel block, its weights bound as that block's window.
    fn blocked(&self) -> bool {
        true
    }
}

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
    stride: u32,
    z0: u32,
    nz: u32,
    flags: u32,
    in_off: u32,
    out_off: u32,
    skip_off: u32,
    feat: u32,
    ob: u32,
    nw: u32,
    _p: [u32; 2],
}

/// What a 3D conv does after its sum and bias, in this order: the CCVNorm of `ccv` (else the folded
/// BN is already in the weights), the ReLU, the skip add; with `relu_after` the ReLU comes after the
/// add instead (the residual block tail of the 2D feature extractor, which runs on the conv3d kernel).
/// `in_place_skip` (transposed conv only) adds the output's own previous value.
#[derive(Clone, Copy, Default)]
pub struct Epilogue<'a> {
    pub ccv: Option<&'a super::ccvnorm::Fused<'a>>,
    pub relu: bool,
    pub relu_after: bool,
    pub in_place_skip: bool,
}

impl<'a> Epilogue<'a> {
    /// The ReLU or not, and a fused CCVNorm or not.
    pub fn new(relu: bool, ccv: Option<&'a super::ccvnorm::Fused<'a>>) -> Self {
        Epilogue {
            ccv,
            relu,
            ..Default::default()
        }
    }
}

/// Records the dispatches of one conv3d: `out = relu?(ccv?(conv(input) + bias)) (+ skip)`, the
/// epilogue as `ep` says.
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &Conv3dShape,
    w: &Conv3dWeights,
    input: TRef<'_>,
    skip: Option<TRef<'_>>,
    out: TRef<'_>,
    ep: Epilogue<'_>,
) -> Result<Vec<Step>> {
    assert!(!ep.in_place_skip, "{label}: conv3d has no in-place skip");
    let Epilogue {
        ccv,
        relu,
        relu_after,
        ..
    } = ep;
    let (dout, hout, wout) = s.out_dims();
    let out_plane = s.cout as u64 * hout as u64 * wout as u64;
    let in_plane = s.cin as u64 * s.hin as u64 * s.win as u64;
    let in_range = |z0: u32, nz: u32| -> (u64, u64) {
        if s.cost.is_some() {
            return (0, s.in_len());
        }
        let lo = (z0 as i64 * s.stride as i64 - 1).max(0) as u64;
        let hi = ((z0 + nz - 1) as u64 * s.stride as u64 + 2).min(s.din as u64);
        (lo * in_plane, hi * in_plane)
    };
    let fits = |z0: u32, nz: u32| {
        let o = window_bytes(
            gpu,
            z0 as u64 * out_plane,
            (z0 + nz) as u64 * out_plane,
            out.elem,
        );
        let (a, b) = in_range(z0, nz);
        o <= gpu.max_binding && window_bytes(gpu, a, b, input.elem) <= gpu.max_binding
    };
    let tiles = slabs(dout, fits).ok_or_else(|| {
        binding_error(
            gpu,
            label,
            window_bytes(gpu, 0, out_plane, out.elem)
                + window_bytes(gpu, 0, 3 * in_plane, input.elem),
        )
    })?;
    let io = super::Io::of(&input, &out);
    // tuned for the device, else row_block (narrow planes take 1)
    // (a layer tuned to the Winograd form that runs here anyway takes the default row block)
    let xb = match gpu.row_block(&tune_key(s, w.ocb, io)) {
        x if super::tune::is_winograd_form(x) => row_block(wout),
        x => x,
    };
    let nblk = hout * wout.div_ceil(xb);
    let wg = super::plane_wg(nblk);
    let uniform = w.block(gpu, s.cin, 27, 0).1;
    let key = KernelKey::Conv3d {
        cost: s.cost.is_some(),
        ocb: w.ocb,
        xb,
        stride: s.stride,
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
        for ob in 0..s.cout.div_ceil(w.ocb) {
            reads[1] = w.block(gpu, s.cin, 27, ob).0;
            let p = Params {
                cin: s.cin,
                cout: s.cout,
                din: s.din,
                hin: s.hin,
                win: s.win,
                dout,
                hout,
                wout,
                stride: s.stride,
                z0,
                nz,
                flags: epilogue_flags(relu, relu_after, skip.is_some()),
                in_off: slab.iw.elem_off,
                out_off: slab.ow.elem_off,
                skip_off: slab.sw.elem_off,
                feat: s.cost.unwrap_or(0),
                ob,
                nw: super::ccvnorm::Fused::words(ccv),
                _p: [0; 2],
            };
            steps.push(gpu.step_grid(
                key,
                &format!("{label}[{t}]"),
                bytemuck::bytes_of(&p),
                &reads,
                &slab.writes(ccv),
                [nblk.div_ceil(wg), nz, 1],
            )?);
        }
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
            cin,
            cout,
            din,
            hin,
            win,
            dout,
            hout,
            wout,
            stride,
            z0,
            nz,
            flags,
            in_off,
            out_off,
            skip_off,
            feat,
            ob,
            nw,
            _p
        });
        for (cost, uniform) in [(false, false), (true, false), (false, true), (true, true)] {
            let key = KernelKey::Conv3d {
                cost,
                ocb: 16,
                xb: 2,
                stride: 1,
                ccv: 0,
                io: Io::default(),
                wg: 64,
                uniform,
            };
            check_uniform(key, p.clone());
        }
    }
}
