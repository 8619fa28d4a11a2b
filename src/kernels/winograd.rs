//! Conv3d 3x3x3 stride 1 (pad 1) by Winograd's minimal filtering F(2x2x2, 3x3x3)
//! (`shaders/winograd3d.wgsl`): the weights are transformed once at load ([`transform_weights`]), and one
//! kernel does the input transform, the element-wise products summed over input channels, the output
//! transform and the conv3d epilogue (bias, CCVNorm, ReLU, skip add). 64 multiplies per 2x2x2 output
//! tile, input channel and output channel instead of 216 ([`super::winograd_split::Tile::macs`] against [`Conv3dShape::macs`]).
//! Tiled along D (in pairs of output slices) so that every binding stays under the storage-binding
//! limit, like the direct kernel. The same function as [`super::conv3d`] up to rounding (the sums run
//! in another order; F(2,3)'s transforms only use 0, ±1 and ±1/2).
//!
//! Which form a layer runs is its row block in the tuner's table ([`super::Kernels::row_block`]):
//! [`FORM`] (0) selects this kernel, so the tuner and its cache file choose between the two forms per
//! layer and device exactly as between row blocks; untuned layers follow [`default_form`].

use super::conv3d::Conv3dShape;
use super::pack::{epilogue_flags, ConvSlab};
use super::{binding_error, slabs, window_bytes, KernelKey, Kernels, PackedConv, Step, TRef};
use crate::error::Result;
use crate::gpu::Gpu;

/// The row block value that selects the Winograd form of a stride-1 conv3d, and whether an untuned
/// layer takes it (the tuner's side: [`super::tune`]).
pub use super::tune::{winograd_default as default_form, WINOGRAD_FORM as FORM};

/// Output channels per invocation.
pub const OCB: u32 = 16;

/// Whether a conv3d has a Winograd form here: 3x3x3, stride 1, a stored (not gathered) input.
pub fn applies(s: &Conv3dShape) -> bool {
    s.stride == 1 && s.cost.is_none()
}

/// Puts every conv3d of `shapes` that has a Winograd form on it for this device, as a tuned choice
/// would (plans recorded afterwards use it): for benches and tests that run a whole model in either
/// form. `shapes` as the plan holds them (e.g. the `Op::Conv3d` shapes of `model::graph::Graph::build`),
/// `io` their storage types, `form` [`FORM`] (this one-pass kernel) or
/// [`super::winograd_split::FORM`] (the three passes).
pub fn select(
    gpu: &Kernels,
    shapes: impl IntoIterator<Item = Conv3dShape>,
    io: super::Io,
    form: u32,
) -> usize {
    assert!(
        super::tune::is_winograd_form(form),
        "{form} is no Winograd form"
    );
    let mut n = 0;
    for s in shapes {
        let key = super::conv3d::tune_key(&s, super::ocb_for(s.cout), io);
        if applies(&s) && key.candidates().contains(&form) {
            gpu.set_row_block(key, Some(form));
            n += 1;
        }
    }
    n
}

/// G of F(2,3): the 4 transformed taps of a 3-tap filter.
const G: [[f64; 3]; 4] = [
    [1.0, 0.0, 0.0],
    [0.5, 0.5, 0.5],
    [0.5, -0.5, 0.5],
    [0.0, 0.0, 1.0],
];

/// G of F(4,3) for the interpolation points 0, 1, -1, 1/2, -2 and infinity (`shaders/wino4_in.wgsl`
/// says why these): the 6 transformed taps.
const G4: [[f64; 3]; 6] = [
    [1.0, 0.0, 0.0],
    [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
    [-1.0 / 3.0, 1.0 / 3.0, -1.0 / 3.0],
    [-16.0 / 15.0, -8.0 / 15.0, -4.0 / 15.0],
    [1.0 / 15.0, -2.0 / 15.0, 4.0 / 15.0],
    [0.0, 0.0, 1.0],
];

/// Transforms PyTorch conv3d weights `[cout][cin][3][3][3]` into U = G g G^T along each axis for
/// F(2,3), laid out `[4 (D)][cin][16 (H*4+W)][cout padded to ocb]` (in f64, rounded once to f32).
pub fn transform_weights(w: &[f32], cout: usize, cin: usize, ocb: usize) -> Vec<f32> {
    transform_with(&G, w, cout, cin, ocb)
}

/// [`transform_weights`] for F(4,3): `[6 (D)][cin][36 (H*6+W)][cout padded to ocb]`.
pub fn transform_weights4(w: &[f32], cout: usize, cin: usize, ocb: usize) -> Vec<f32> {
    transform_with(&G4, w, cout, cin, ocb)
}

/// The F(4x4, 3x3) weights of [`super::winograd_split::Tile::F4Plane`]: of conv3d weights
/// `[cout][cin][27]` only the middle D tap row (taps 9..18, the 3x3 kernel of a conv2d run as a
/// one-slice conv3d) is transformed, `[1][cin][36][coutp]` in the layout of the others: along D the
/// "transform" is the one row that picks the middle tap.
pub fn transform_weights4_plane(w: &[f32], cout: usize, cin: usize, ocb: usize) -> Vec<f32> {
    transform_axes(&[[0.0, 1.0, 0.0]], &G4, w, cout, cin, ocb)
}

fn transform_with<const N: usize>(
    g3: &[[f64; 3]; N],
    w: &[f32],
    cout: usize,
    cin: usize,
    ocb: usize,
) -> Vec<f32> {
    transform_axes(g3, g3, w, cout, cin, ocb)
}

/// U = G_D (G g G^T) along D with `gd` and along H and W with `g3`, laid out
/// `[gd.len() (D)][cin][N * N (H*N+W)][cout padded to ocb]`, in f64 rounded once to f32.
fn transform_axes<const N: usize>(
    gd: &[[f64; 3]],
    g3: &[[f64; 3]; N],
    w: &[f32],
    cout: usize,
    cin: usize,
    ocb: usize,
) -> Vec<f32> {
    assert_eq!(w.len(), cout * cin * 27, "weight size");
    let cp = cout.div_ceil(ocb) * ocb;
    let mut out = vec![0.0f32; gd.len() * N * N * cin * cp];
    for o in 0..cout {
        for i in 0..cin {
            let g = &w[(o * cin + i) * 27..][..27];
            for (a, ga) in gd.iter().enumerate() {
                for b in 0..N {
                    for c in 0..N {
                        let mut u = 0.0f64;
                        for kd in 0..3 {
                            for kh in 0..3 {
                                for kw in 0..3 {
                                    u += ga[kd]
                                        * g3[b][kh]
                                        * g3[c][kw]
                                        * g[kd * 9 + kh * 3 + kw] as f64;
                                }
                            }
                        }
                        out[((a * cin + i) * N * N + b * N + c) * cp + o] = u as f32;
                    }
                }
            }
        }
    }
    out
}

/// Uploads weights transformed by [`transform_weights`] or [`transform_weights4`], and the bias
/// (padded to [`OCB`]); [`super::winograd_split::Tile::upload`] transforms and uploads in one step.
pub fn upload_transformed(gpu: &Gpu, label: &str, u: &[f32], bias: &[f32]) -> Result<PackedConv> {
    Ok(PackedConv {
        weight: gpu.upload(&format!("{label}.winograd"), u)?,
        bias: gpu.upload(
            &format!("{label}.winograd.bias"),
            &super::pad_bias(bias, OCB as usize),
        )?,
        ocb: OCB,
    })
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    cin: u32,
    cout: u32,
    d: u32,
    h: u32,
    w: u32,
    t0: u32,
    nt: u32,
    flags: u32,
    in_off: u32,
    out_off: u32,
    skip_off: u32,
    cout4: u32,
    nw: u32,
    ntx: u32,
    nty: u32,
    _p: u32,
}

/// Records the dispatches of one stride-1 conv3d in the Winograd form:
/// `out = relu?(ccv?(conv(input) + bias)) (+ skip)`, with `relu_after` as in
/// [`super::conv3d::record_with`]. `w` from [`super::winograd_split::Tile::upload`] with `Tile::F2`.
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
) -> Result<Vec<Step>> {
    assert!(applies(s), "{label}: no Winograd form for {s:?}");
    let plane = s.cout as u64 * s.hin as u64 * s.win as u64;
    let in_plane = s.cin as u64 * s.hin as u64 * s.win as u64;
    let ntz = s.din.div_ceil(2);
    // output slices of D tiles t0 .. t0+nt, and the input slices they read
    let out_range = |t0: u32, nt: u32| -> (u64, u64) {
        (
            2 * t0 as u64 * plane,
            (2 * (t0 + nt)).min(s.din) as u64 * plane,
        )
    };
    let in_range = |t0: u32, nt: u32| -> (u64, u64) {
        let lo = (2 * t0 as i64 - 1).max(0) as u64;
        let hi = (2 * (t0 + nt) as u64 + 1).min(s.din as u64);
        (lo * in_plane, hi * in_plane)
    };
    let fits = |t0: u32, nt: u32| {
        let (a, b) = out_range(t0, nt);
        let (c, d) = in_range(t0, nt);
        window_bytes(gpu, a, b, out.elem) <= gpu.max_binding
            && window_bytes(gpu, c, d, input.elem) <= gpu.max_binding
    };
    let tiles = slabs(ntz, fits).ok_or_else(|| {
        binding_error(
            gpu,
            label,
            window_bytes(gpu, 0, 2 * plane, out.elem)
                + window_bytes(gpu, 0, 4 * in_plane, input.elem),
        )
    })?;
    let cout4 = s.cout.div_ceil(w.ocb) * w.ocb / 4;
    let key = KernelKey::Winograd3d {
        ocb: w.ocb,
        ccv: super::ccvnorm::Fused::key(ccv),
        io: super::Io::of(&input, &out),
    };
    let (ntx, nty) = (s.win.div_ceil(2), s.hin.div_ceil(2));
    let mut steps = Vec::new();
    for (t, &(t0, nt)) in tiles.iter().enumerate() {
        let slab = ConvSlab::new(gpu, input, in_range(t0, nt), out, out_range(t0, nt), skip);
        let p = Params {
            cin: s.cin,
            cout: s.cout,
            d: s.din,
            h: s.hin,
            w: s.win,
            t0,
            nt,
            flags: epilogue_flags(relu, relu_after, skip.is_some()),
            in_off: slab.iw.elem_off,
            out_off: slab.ow.elem_off,
            skip_off: slab.sw.elem_off,
            cout4,
            nw: super::ccvnorm::Fused::words(ccv),
            ntx,
            nty,
            _p: 0,
        };
        steps.push(gpu.step_grid(
            key,
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &slab.reads(w),
            &slab.writes(ccv),
            [(ntx * nty).div_ceil(super::WG), nt, cout4 / (w.ocb / 4)],
        )?);
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The 1D identity behind the kernel: A^T [(G g) * (B^T d)] is the 2-output correlation of d by g.
    #[test]
    fn f23_identity() {
        let g = [0.3f64, -1.2, 0.7];
        let d = [1.5f64, -0.25, 2.0, 0.5];
        let u: Vec<f64> = G
            .iter()
            .map(|r| r.iter().zip(&g).map(|(a, b)| a * b).sum())
            .collect();
        let v = [d[0] - d[2], d[1] + d[2], d[2] - d[1], d[1] - d[3]];
        let m: Vec<f64> = u.iter().zip(&v).map(|(a, b)| a * b).collect();
        let y = [m[0] + m[1] + m[2], m[1] - m[2] - m[3]];
        for (i, yi) in y.iter().enumerate() {
            let want: f64 = (0..3).map(|k| g[k] * d[i + k]).sum();
            assert!((yi - want).abs() < 1e-12, "y{i} {yi} vs {want}");
        }
    }

    #[test]
    fn weight_layout() {
        // one filter that is 1 at the centre tap: U = (G e1)^3 = 0.5 * (0, 1, -1, 0)^3 per axis... i.e.
        // U[a][b][c] = h[a] h[b] h[c] with h = G [0, 1, 0] = (0, 0.5, -0.5, 0)
        let (cout, cin) = (3usize, 2usize);
        let mut w = vec![0.0f32; cout * cin * 27];
        w[(cout * cin - 1) * 27 + 13] = 1.0; // o = 2, i = 1
        let u = transform_weights(&w, cout, cin, 8);
        let h = [0.0, 0.5, -0.5, 0.0];
        for a in 0..4 {
            for b in 0..4 {
                for c in 0..4 {
                    let at = ((a * cin + 1) * 16 + b * 4 + c) * 8 + 2;
                    assert_eq!(u[at], (h[a] * h[b] * h[c]) as f32, "{a}{b}{c}");
                }
            }
        }
        assert_eq!(u.iter().filter(|v| **v != 0.0).count(), 8);
    }

    #[test]
    fn macs_against_direct() {
        let s = Conv3dShape {
            cin: 32,
            cout: 32,
            din: 96,
            hin: 64,
            win: 128,
            stride: 1,
            cost: None,
        };
        assert_eq!(
            s.macs() * 8,
            super::super::winograd_split::Tile::F2.macs(&s) * 27
        );
    }

    #[test]
    fn uniform_matches_the_shader() {
        use crate::kernels::registry::check_uniform;
        let p = crate::uniform_layout!(Params {
            cin,
            cout,
            d,
            h,
            w,
            t0,
            nt,
            flags,
            in_off,
            out_off,
            skip_off,
            cout4,
            nw,
            ntx,
            nty,
            _p
        });
        for ccv in [0, 1] {
            let key = KernelKey::Winograd3d {
                ocb: OCB,
                ccv,
                io: super::super::Io::default(),
            };
            check_uniform(key, p.clone());
        }
    }
}
