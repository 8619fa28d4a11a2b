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

/// Conv2d weights on the device: in the direct kernels' packing, and for the 3x3 stride-1 convs also
/// transformed for the F(4x4, 3x3) Winograd form ([`Form::Plane`]).
pub struct Conv2dWeights {
    pub direct: super::PackedConv,
    pub plane: Option<super::PackedConv>,
}

/// Which form a 3x3 stride-1 conv runs in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Form {
    /// the Winograd form where [`winograd_plane`] holds and [`Kernels::winograd_2d`] is on
    Auto,
    /// the conv3d kernel over one slice (or this file's kernel for the other convs)
    Direct,
    /// the three-pass Winograd form with F(4x4, 3x3) tiles
    /// ([`super::winograd_split::Tile::F4Plane`])
    Plane,
}

/// Whether a conv can take the F(4x4, 3x3) Winograd form with gain: 3x3 stride-1 convs of at least
/// 16 input channels and 16 tiles of 4x4 outputs (the rule of the 3D F(4,3) form,
/// [`super::tune::winograd_default`]). [`Form::Auto`] takes it where this holds and the library has
/// the form switched on ([`Kernels::winograd_2d`]).
pub fn winograd_plane(s: &Conv2dShape) -> bool {
    via_conv3d(s)
        && super::tune::winograd_default(s.cin, 1, s.hin, s.win)
            == Some(super::winograd_split::FORM4)
}

/// Whether a conv runs on the conv3d kernel (3x3, stride 1, pad 1: a conv3d over one slice, whose
/// register-blocked rows are ~4x faster than this file's one-position kernel on llvmpipe), or on the
/// three-pass Winograd form of one.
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
        Ok(Conv2dWeights {
            direct: super::PackedConv::pack_blocked(
                gpu,
                label,
                s.cout,
                s.cin,
                27,
                &w27,
                bias,
                super::ocb_for(s.cout),
            )?,
            plane: Some(
                super::winograd_split::Tile::F4Plane
                    .upload(gpu, label, s.cout, s.cin, &w27, bias)?,
            ),
        })
    } else {
        Ok(Conv2dWeights {
            direct: super::PackedConv::upload(gpu, label, s, weight, bias)?,
            plane: None,
        })
    }
}

impl Conv2dShape {
    /// The one-slice conv3d that a 3x3 stride-1 conv2d runs as, per image ([`via_conv3d`]).
    pub fn as_conv3d(&self) -> super::conv3d::Conv3dShape {
        super::conv3d::Conv3dShape {
            cin: self.cin,
            cout: self.cout,
            din: 1,
            hin: self.hin,
            win: self.win,
            stride: 1,
            cost: None,
        }
    }
}

/// The Winograd weights `form` runs the conv with, or None for the direct form.
fn plane_weights<'w>(
    gpu: &Kernels,
    s: &Conv2dShape,
    w: &'w Conv2dWeights,
    form: Form,
) -> Option<&'w super::PackedConv> {
    let on = match form {
        Form::Auto => gpu.winograd_2d() && winograd_plane(s),
        Form::Direct => false,
        Form::Plane => {
            assert!(via_conv3d(s), "the Winograd form is for 3x3 stride-1 convs");
            true
        }
    };
    w.plane.as_ref().filter(|_| on)
}

/// The scratch bytes of the conv with Winograd weights `plane` (0 without).
fn plane_scratch(
    gpu: &Kernels,
    s: &Conv2dShape,
    plane: Option<&super::PackedConv>,
    io: super::Io,
) -> Result<u64> {
    plane.map_or(Ok(0), |p| {
        super::winograd_split::scratch_need(
            gpu,
            &s.as_conv3d(),
            super::winograd_split::Tile::F4Plane,
            p.ocb,
            io.elems(),
        )
    })
}

/// Scratch bytes the conv needs in `form` (0 for the direct form): see [`record_in`].
pub fn scratch_need(
    gpu: &Kernels,
    s: &Conv2dShape,
    w: &Conv2dWeights,
    form: Form,
    io: super::Io,
) -> Result<u64> {
    plane_scratch(gpu, s, plane_weights(gpu, s, w, form), io)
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

/// Records one conv2d in the form [`Form::Auto`] picks; a conv in the Winograd form allocates its
/// own scratch (the model's plan passes its shared one to [`record_in`]). Weights from [`upload`].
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
    record_in(gpu, label, s, w, input, residual, out, ep, Form::Auto, None)
}

/// Records one conv2d in `form`. The 2D tensors are small (a few tens of MiB at KITTI size) and are
/// bound whole. `scratch`: at least [`scratch_need`] bytes for the Winograd form, shared with the
/// plan's other layers (None: the conv allocates its own).
#[allow(clippy::too_many_arguments)]
pub fn record_in(
    gpu: &Kernels,
    label: &str,
    s: &Conv2dShape,
    w: &Conv2dWeights,
    input: TRef<'_>,
    residual: Option<TRef<'_>>,
    out: TRef<'_>,
    ep: Epilogue,
    form: Form,
    scratch: Option<&wgpu::Buffer>,
) -> Result<Vec<Step>> {
    assert_eq!(ep.residual, residual.is_some(), "{label}: residual flag");
    let (hout, wout) = s.out_dims();
    if via_conv3d(s) {
        // each image as a one-slice conv3d: only the middle tap row is inside the volume
        assert!(!(ep.relu && ep.relu_after), "{label}: two ReLUs");
        let s3 = s.as_conv3d();
        let plane = plane_weights(gpu, s, w, form);
        // one scratch for both images (they run one after the other)
        let need = plane_scratch(gpu, s, plane, super::Io::of(&input, &out))?;
        let own;
        let scratch = match scratch {
            None if need > 0 => {
                own = gpu.storage(&format!("{label}.winograd.scratch"), need)?;
                Some(&own)
            }
            sc => sc,
        };
        let (ni, no) = (s3.in_len(), s3.out_len());
        let relu = ep.relu || ep.relu_after;
        let mut steps = Vec::new();
        for b in 0..s.n as u64 {
            let (lb, ib, rb, ob) = (
                format!("{label}[{b}]"),
                input.view(b * ni, ni),
                residual.map(|r| r.view(b * no, no)),
                out.view(b * no, no),
            );
            if let Some(pw) = plane {
                steps.extend(super::winograd_split::record(
                    gpu,
                    &lb,
                    &s3,
                    pw,
                    super::winograd_split::Tile::F4Plane,
                    ib,
                    rb,
                    ob,
                    relu,
                    None,
                    ep.relu_after,
                    scratch,
                )?);
                continue;
            }
            let ep3 = super::conv3d::Epilogue {
                relu,
                relu_after: ep.relu_after,
                ..Default::default()
            };
            steps.extend(super::conv3d::record(
                gpu, &lb, &s3, &w.direct, ib, rb, ob, ep3,
            )?);
        }
        return Ok(steps);
    }
    let w = &w.direct;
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
