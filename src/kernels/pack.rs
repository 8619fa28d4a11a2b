//! Conv weights packed for the register-blocked kernels: `[cin][taps][cout padded to ocb]` as vec4s.

use super::ccvnorm::Fused;
use super::{TRef, Window};
use crate::error::Result;
use crate::gpu::{BufRange, Gpu};

/// Output channels per invocation of the register-blocked conv kernels (a multiple of 4).
pub const OCB: u32 = 16;

/// Bytes of the uniform window through which a dispatch binds its weights (the shaders'
/// `array<vec4<f32>, 4096>`; 64 KiB, WebGPU's default uniform-binding limit). llvmpipe loads a uniform
/// buffer's element with one scalar load and a broadcast where a storage-buffer load takes a
/// bounds-checked branch per component: the transposed conv at l36 ran 1.5-1.9x as fast with its
/// weights bound as uniform buffers (`examples/profile`, authors' widths, 128x256).
pub const UNIFORM_WINDOW: u64 = 65536;

/// Byte alignment of every weight block (the largest binding-offset alignment WebGPU allows).
pub const BLOCK_ALIGN: u64 = 256;

/// Whether weights of `bytes` (one dispatch's block) are bound as one uniform window: where the device
/// takes a 64 KiB uniform binding at [`BLOCK_ALIGN`]ed offsets and the block fits it; else they are
/// bound as storage.
pub fn fits_uniform(gpu: &Gpu, bytes: u64) -> bool {
    gpu.limits.max_uniform_buffer_binding_size >= UNIFORM_WINDOW
        && gpu.limits.min_uniform_buffer_offset_alignment as u64 <= BLOCK_ALIGN
        && bytes <= UNIFORM_WINDOW
}

/// Uploads packed weights that kernels bind in windows ([`weight_window`]); where the windows are
/// uniform, one window's worth of zeros is appended, so that the window from the last block's start
/// stays inside the buffer.
pub fn upload_windowed(
    gpu: &Gpu,
    label: &str,
    mut w: Vec<f32>,
    uniform: bool,
) -> Result<wgpu::Buffer> {
    if uniform {
        w.resize(w.len() + UNIFORM_WINDOW as usize / 4, 0.0);
    }
    gpu.upload_weights(label, &w)
}

/// The binding of a weight block of `len` bytes at byte `offset` of a buffer from
/// [`upload_windowed`]: a 64 KiB uniform window from its start, or the block itself as storage.
pub fn weight_window(buffer: &wgpu::Buffer, offset: u64, len: u64, uniform: bool) -> BufRange<'_> {
    BufRange {
        buffer,
        offset,
        size: if uniform { UNIFORM_WINDOW } else { len },
    }
}

/// Output-channel block for a layer width: 4 for tiny layers (l37), else [`OCB`].
pub fn ocb_for(cout: u32) -> u32 {
    if cout <= 4 {
        4
    } else {
        OCB
    }
}

/// Conv weights on the device, packed for the register-blocked kernels: `[cin][taps][cout padded to
/// ocb]` as vec4s, and the bias padded the same way. Shared by conv2d, conv3d and the transposed conv.
pub struct PackedConv {
    pub weight: wgpu::Buffer,
    pub bias: wgpu::Buffer,
    pub ocb: u32,
}

/// A conv shape's (output channels, input channels, kernel taps), and whether its kernel reads the
/// weights in output-channel blocks ([`pack_blocks`]) instead of [`pack_weights`]'s one array.
pub trait ConvShape {
    fn conv_dims(&self) -> (u32, u32, u32);
    fn blocked(&self) -> bool {
        false
    }
}

impl PackedConv {
    /// `weight` in PyTorch conv layout `[cout][cin][kernel...]` (batch norm already folded in),
    /// `bias` `[cout]`.
    pub fn upload(
        gpu: &Gpu,
        label: &str,
        s: &impl ConvShape,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<Self> {
        let (cout, cin, taps) = s.conv_dims();
        if s.blocked() {
            return Self::pack_blocked(gpu, label, cout, cin, taps, weight, bias, ocb_for(cout));
        }
        Self::pack(gpu, label, cout, cin, taps, weight, bias)
    }

    /// `weight` `[cout][cin][taps]` in output-channel blocks of `ocb` ([`pack_blocks`]), uploaded so
    /// that each block binds as a uniform window where it fits one ([`PackedConv::block`]).
    #[allow(clippy::too_many_arguments)]
    pub fn pack_blocked(
        gpu: &Gpu,
        label: &str,
        cout: u32,
        cin: u32,
        taps: u32,
        weight: &[f32],
        bias: &[f32],
        ocb: u32,
    ) -> Result<Self> {
        assert!(ocb.is_multiple_of(4) && ocb > 0, "{label}: ocb {ocb}");
        let (co, ci, t, ob) = (cout as usize, cin as usize, taps as usize, ocb as usize);
        let w = pack_blocks(weight, co, ci, t, ob);
        let uniform = fits_uniform(gpu, (ci * t * ob * 4) as u64);
        Ok(PackedConv {
            weight: upload_windowed(gpu, &format!("{label}.weight"), w, uniform)?,
            bias: gpu.upload(&format!("{label}.bias"), &pad_bias(bias, ob))?,
            ocb,
        })
    }

    /// The binding of output-channel block `ob` of weights packed by [`PackedConv::pack_blocked`]
    /// for `cin` input channels and `taps` taps: a 64 KiB uniform window from its start where the
    /// block fits one ([`fits_uniform`]; the returned flag), else a storage window of the block.
    pub fn block(&self, gpu: &Gpu, cin: u32, taps: u32, ob: u32) -> (BufRange<'_>, bool) {
        let len = (cin * taps * self.ocb) as u64 * 4;
        let uniform = fits_uniform(gpu, len);
        let stride = block_stride(cin as usize, taps as usize, self.ocb as usize) as u64 * 4;
        (
            weight_window(&self.weight, ob as u64 * stride, len, uniform),
            uniform,
        )
    }

    /// `weight` in PyTorch conv layout `[cout][cin][taps]`, `bias` `[cout]`.
    pub fn pack(
        gpu: &Gpu,
        label: &str,
        cout: u32,
        cin: u32,
        taps: u32,
        weight: &[f32],
        bias: &[f32],
    ) -> Result<Self> {
        Self::pack_with(gpu, label, cout, cin, taps, weight, bias, ocb_for(cout))
    }

    /// As [`PackedConv::pack`] with an explicit output-channel block (a multiple of 4).
    #[allow(clippy::too_many_arguments)]
    pub fn pack_with(
        gpu: &Gpu,
        label: &str,
        cout: u32,
        cin: u32,
        taps: u32,
        weight: &[f32],
        bias: &[f32],
        ocb: u32,
    ) -> Result<Self> {
        assert!(ocb.is_multiple_of(4) && ocb > 0, "{label}: ocb {ocb}");
        let w = pack_weights(
            weight,
            cout as usize,
            cin as usize,
            taps as usize,
            ocb as usize,
        );
        Ok(PackedConv {
            weight: gpu.upload(&format!("{label}.weight"), &w)?,
            bias: gpu.upload(&format!("{label}.bias"), &pad_bias(bias, ocb as usize))?,
            ocb,
        })
    }
}

/// Repacks conv weights `[Cout][Cin][taps]` into `[Cin][taps][Cout padded to ocb]` for vec4 loads.
pub fn pack_weights(w: &[f32], cout: usize, cin: usize, taps: usize, ocb: usize) -> Vec<f32> {
    assert_eq!(w.len(), cout * cin * taps, "weight size");
    let cp = cout.div_ceil(ocb) * ocb;
    let mut out = vec![0.0f32; cin * taps * cp];
    for o in 0..cout {
        for i in 0..cin {
            for t in 0..taps {
                out[(i * taps + t) * cp + o] = w[(o * cin + i) * taps + t];
            }
        }
    }
    out
}

/// f32s between the starts of consecutive blocks of [`pack_blocks`]: one block's, rounded up to
/// [`BLOCK_ALIGN`] bytes.
pub fn block_stride(cin: usize, taps: usize, ocb: usize) -> usize {
    let align = BLOCK_ALIGN as usize / 4;
    (cin * taps * ocb).div_ceil(align) * align
}

/// Repacks conv weights `[Cout][Cin][taps]` into blocks of `ocb` output channels, block `b` holding
/// `[Cin][taps][ocb]` (channels `b * ocb ..`, zero past `cout`) from f32 `b * block_stride`.
pub fn pack_blocks(w: &[f32], cout: usize, cin: usize, taps: usize, ocb: usize) -> Vec<f32> {
    assert_eq!(w.len(), cout * cin * taps, "weight size");
    let stride = block_stride(cin, taps, ocb);
    let mut out = vec![0.0f32; cout.div_ceil(ocb) * stride];
    for o in 0..cout {
        let base = (o / ocb) * stride + o % ocb;
        for i in 0..cin {
            for t in 0..taps {
                out[base + (i * taps + t) * ocb] = w[(o * cin + i) * taps + t];
            }
        }
    }
    out
}

/// One slab (a range of output slices) of a layer run by a conv-family kernel with the conv epilogue
/// (conv3d, the transposed conv, Winograd): the windows of its input, output and skip, and the bindings
/// those kernels share: read `(input, weights, bias, skip)`, write `(output, then a fused CCVNorm's)`.
pub struct ConvSlab<'a> {
    pub iw: Window,
    pub ow: Window,
    /// The skip window; without a skip add, one element of the output (bound, never read).
    pub sw: Window,
    input: TRef<'a>,
    out: TRef<'a>,
    skip: TRef<'a>,
}

impl<'a> ConvSlab<'a> {
    /// `ins`, `outs`: the element ranges of the input and of the output (and skip) the slab covers.
    pub fn new(
        gpu: &Gpu,
        input: TRef<'a>,
        ins: (u64, u64),
        out: TRef<'a>,
        outs: (u64, u64),
        skip: Option<TRef<'a>>,
    ) -> Self {
        let sw = match skip {
            Some(sk) => sk.window(gpu, outs.0, outs.1),
            None => out.window(gpu, 0, 1),
        };
        ConvSlab {
            iw: input.window(gpu, ins.0, ins.1),
            ow: out.window(gpu, outs.0, outs.1),
            sw,
            input,
            out,
            skip: skip.unwrap_or(out),
        }
    }

    /// The read bindings: input window, weights, bias, skip window.
    pub fn reads(&self, w: &'a PackedConv) -> [BufRange<'a>; 4] {
        [
            self.input.bind(self.iw),
            BufRange::whole(&w.weight),
            BufRange::whole(&w.bias),
            self.skip.bind(self.sw),
        ]
    }

    /// The written bindings: the output window, then the fused CCVNorm's conditioning and tables.
    pub fn writes(&self, ccv: Option<&Fused<'a>>) -> Vec<BufRange<'a>> {
        [vec![self.out.bind(self.ow)], Fused::bindings(ccv)].concat()
    }
}

/// The conv epilogue's flags word: bit0 ReLU before the skip add, bit1 the skip add, bit2 ReLU after it.
pub fn epilogue_flags(relu: bool, relu_after: bool, skip: bool) -> u32 {
    (relu && !relu_after) as u32 | (skip as u32) << 1 | ((relu && relu_after) as u32) << 2
}

/// Pads a bias vector to a multiple of `ocb` entries.
pub fn pad_bias(b: &[f32], ocb: usize) -> Vec<f32> {
    let mut v = b.to_vec();
    v.resize(b.len().div_ceil(ocb) * ocb, 0.0);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_blocks_layout() {
        // cout 5 in blocks of 4, cin 2, taps 3: block 1 holds channel 4 and zeros, 256-byte aligned
        let w: Vec<f32> = (0..30).map(|x| x as f32 + 1.0).collect();
        let p = pack_blocks(&w, 5, 2, 3, 4);
        assert_eq!(block_stride(2, 3, 4), 64);
        assert_eq!(p.len(), 128);
        // w[o=2][i=1][t=0] at block 0, (1 * 3 + 0) * 4 + 2
        assert_eq!(p[14], w[2 * 6 + 3]);
        // w[o=4][i=0][t=2] at block 1, (0 * 3 + 2) * 4 + 0
        assert_eq!(p[64 + 8], w[4 * 6 + 2]);
        assert_eq!(p[64 + 9], 0.0);
        assert_eq!(p[24..64].iter().filter(|v| **v != 0.0).count(), 0);
        let mut all: Vec<f32> = p.iter().copied().filter(|v| *v != 0.0).collect();
        all.sort_by(f32::total_cmp);
        assert_eq!(all, w);
    }

    #[test]
    fn pack_weights_layout() {
        // cout 3, cin 2, taps 2 -> padded to 4 outputs
        let w: Vec<f32> = (0..12).map(|x| x as f32).collect();
        let p = pack_weights(&w, 3, 2, 2, 4);
        assert_eq!(p.len(), 2 * 2 * 4);
        // w[o=1][i=0][t=1] = 1*4 + 0*2 + 1 = 5 -> p[(0*2+1)*4 + 1]
        assert_eq!(p[5], 5.0);
        assert_eq!(p[3], 0.0);
    }
}
