//! Conv2d (3x3 pad 1 or 5x5 pad 2, stride 1 or 2) with bias, folded batch norm, and fused ReLU /
//! residual add / ReLU-after-add, over a batch of images (both views at once).

use super::{KernelKey, Kernels, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

/// Input `[n][cin][hin][win]` → output `[n][cout][hout][wout]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dShape {
    pub n: u32,
    pub cin: u32,
    pub cout: u32,
    pub hin: u32,
    pub win: u32,
    pub k: u32,
    pub stride: u32,
    pub pad: u32,
}

impl Conv2dShape {
    pub fn out_dims(&self) -> (u32, u32) {
        let f = |n: u32| (n + 2 * self.pad - self.k) / self.stride + 1;
        (f(self.hin), f(self.win))
    }
    pub fn out_len(&self) -> u64 {
        let (h, w) = self.out_dims();
        self.n as u64 * self.cout as u64 * h as u64 * w as u64
    }
    pub fn macs(&self) -> u64 {
        self.out_len() * (self.cin * self.k * self.k) as u64
    }
}

/// What follows the conv.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Epilogue {
    pub relu: bool,
    pub residual: bool,
    pub relu_after: bool,
}

/// Conv2d weights on the device.
pub type Conv2dWeights = super::PackedConv;

/// Whether a conv runs on the conv3d kernel (3x3, stride 1, pad 1: a conv3d over one slice, whose
/// register-blocked rows are ~4x faster than this file's one-position kernel on llvmpipe).
pub fn via_conv3d(s: &Conv2dShape) -> bool {
    s.k == 3 && s.stride == 1 && s.pad == 1
}

/// Uploads PyTorch Conv2d weights `[cout][cin][k][k]` (batch norm folded) and bias; 3x3 stride-1 convs
/// are packed as conv3d weights with the 2D taps in the middle tap row (see [`via_conv3d`]).
pub fn upload(
    gpu: &Kernels,
    label: &str,
    s: &Conv2dShape,
    weight: &[f32],
    bias: &[f32],
) -> Result<Conv2dWeights> {
    let (co, ci) = (s.cout as usize, s.cin as usize);
    assert_eq!(
        weight.len(),
        co * ci * (s.k * s.k) as usize,
        "{label}: weight size"
    );
    if via_conv3d(s) {
        let mut w27 = vec![0.0f32; co * ci * 27];
        for oi in 0..co * ci {
            w27[oi * 27 + 9..oi * 27 + 18].copy_from_slice(&weight[oi * 9..oi * 9 + 9]);
        }
        Conv2dWeights::pack(gpu, label, s.cout, s.cin, 27, &w27, bias)
    } else {
        Conv2dWeights::upload(gpu, label, s, weight, bias)
    }
}

impl super::ConvShape for Conv2dShape {
    fn conv_dims(&self) -> (u32, u32, u32) {
        (self.cout, self.cin, self.k * self.k)
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    cin: u32,
    cout: u32,
    hin: u32,
    win: u32,
    hout: u32,
    wout: u32,
    k: u32,
    stride: u32,
    pad: u32,
    n: u32,
    flags: u32,
    _p3: u32,
    cout4: u32,
    _p: [u32; 3],
}

/// Records one conv2d. The 2D tensors are small (a few tens of MiB at KITTI size) and are bound whole.
/// Weights from [`upload`].
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    s: &Conv2dShape,
    w: &Conv2dWeights,
    input: TRef<'_>,
    residual: Option<TRef<'_>>,
    out: TRef<'_>,
    ep: Epilogue,
) -> Result<Vec<Step>> {
    assert_eq!(ep.residual, residual.is_some(), "{label}: residual flag");
    let (hout, wout) = s.out_dims();
    if via_conv3d(s) {
        // each image as a one-slice conv3d: only the middle tap row is inside the volume
        assert!(!(ep.relu && ep.relu_after), "{label}: two ReLUs");
        let s3 = super::conv3d::Conv3dShape {
            cin: s.cin,
            cout: s.cout,
            din: 1,
            hin: s.hin,
            win: s.win,
            stride: 1,
            cost: None,
        };
        let (ni, no) = (s3.in_len(), s3.out_len());
        let mut steps = Vec::new();
        for b in 0..s.n as u64 {
            let ep3 = super::conv3d::Epilogue {
                relu: ep.relu || ep.relu_after,
                relu_after: ep.relu_after,
                ..Default::default()
            };
            steps.extend(super::conv3d::record(
                gpu,
                &format!("{label}[{b}]"),
                &s3,
                w,
                input.view(b * ni, ni),
                residual.map(|r| r.view(b * no, no)),
                out.view(b * no, no),
                ep3,
            )?);
        }
        return Ok(steps);
    }
    let cout4 = s.cout.div_ceil(w.ocb) * w.ocb / 4;
    let p = Params {
        cin: s.cin,
        cout: s.cout,
        hin: s.hin,
        win: s.win,
        hout,
        wout,
        k: s.k,
        stride: s.stride,
        pad: s.pad,
        n: s.n,
        flags: ep.relu as u32 | (ep.residual as u32) << 1 | (ep.relu_after as u32) << 2,
        _p3: 0,
        cout4,
        _p: [0; 3],
    };
    let in_bytes = (s.n * s.cin * s.hin * s.win) as u64 * 4;
    let out_bytes = s.out_len() * 4;
    for (what, b) in [("input", in_bytes), ("output", out_bytes)] {
        if b > gpu.max_binding {
            return Err(crate::error::GpuError::TooLarge {
                what: format!("{label} {what}"),
                needed_mib: b as f64 / 1048576.0,
                available_mib: gpu.max_binding as f64 / 1048576.0,
                detail: "max storage binding".into(),
            });
        }
    }
    let res = residual.unwrap_or(out);
    Ok(vec![gpu.step_grid(
        KernelKey::Conv2d,
        label,
        bytemuck::bytes_of(&p),
        &[
            input.first(in_bytes),
            BufRange::whole(&w.weight),
            BufRange::whole(&w.bias),
            res.first(if residual.is_some() {
                out_bytes
            } else {
                res.bytes
            }),
        ],
        &[out.first(out_bytes)],
        [(hout * wout).div_ceil(super::WG), cout4 / (w.ocb / 4), s.n],
    )?])
}

#[cfg(test)]
mod uniform_tests {
    use super::*;

    #[test]
    fn uniforms_match_the_shaders() {
        use crate::kernels::registry::check_uniform;
        let p = crate::uniform_layout!(Params {
            cin,
            cout,
            hin,
            win,
            hout,
            wout,
            k,
            stride,
            pad,
            n,
            flags,
            _p3,
            cout4,
            _p
        });
        check_uniform(crate::kernels::KernelKey::Conv2d, p);
    }
}
