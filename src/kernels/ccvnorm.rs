//! CCVNorm lookup-and-affine (spec §8) fused with the following ReLU and skip add, applied in place to
//! the output of the conv before it (which already carries the running-statistics normalisation).

use super::{binding_error, slabs, window_bytes, KernelKey, Kernels, Step, TRef};
use crate::error::Result;
use crate::gpu::BufRange;

/// The CCVNorm variant (the pipeline constant `MODE`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Mode {
    Categorical = 0,
    Hierarchical = 1,
    Continuous = 2,
}

/// A layer `[dc][c][h][w]` conditioned by a map of `h x w` cells with `nw` mask words.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CcvShape {
    pub c: u32,
    pub dc: u32,
    pub h: u32,
    pub w: u32,
    pub nw: u32,
}

impl CcvShape {
    pub fn len(&self) -> u64 {
        self.dc as u64 * self.c as u64 * self.h as u64 * self.w as u64
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A CCVNorm epilogue fused into a conv kernel: mode, mask words, the layer's conditioning and
/// tables. The conv kernels then compute `relu?(ccv(conv + bias)) (+ skip)`. `cond` is the
/// conditioning map, except in the hierarchical mode, where it is the layer's per-cell sums from
/// [`record_hier_prep`] and `nw` is the layer's number of cells.
#[derive(Clone, Copy)]
pub struct Fused<'a> {
    pub mode: Mode,
    pub nw: u32,
    pub cond: TRef<'a>,
    pub tables: &'a wgpu::Buffer,
}

impl<'a> Fused<'a> {
    /// The kernel-key field: 0 without, 1 + mode with a fused CCVNorm.
    pub fn key(f: Option<&Fused<'_>>) -> u32 {
        f.map_or(0, |f| 1 + f.mode as u32)
    }
    /// Mask words for the uniform (0 without).
    pub fn words(f: Option<&Fused<'_>>) -> u32 {
        f.map_or(0, |f| f.nw)
    }
    /// The two extra bindings (conditioning map, tables), after the kernel's own.
    pub fn bindings(f: Option<&Fused<'a>>) -> Vec<BufRange<'a>> {
        f.map_or(vec![], |f| vec![f.cond.whole(), BufRange::whole(f.tables)])
    }
}

impl Mode {
    /// The tensors of a CCVNorm layer's `bn_layer` in the authors' state_dict, in the order the kernel
    /// reads them (see shaders/ccv_epilogue.wgsl). The continuous mode's `weight` and `bias` are dead
    /// in the authors' code (spec §8.4) and not read.
    pub fn table_names(self) -> &'static [&'static str] {
        match self {
            Mode::Categorical => &["weight", "bias"],
            Mode::Hierarchical => &[
                "catcbn_weight_weight",
                "catcbn_weight_bias",
                "catcbn_bias_weight",
                "catcbn_bias_bias",
                "catcbn_weight",
                "catcbn_bias",
                "invalid_weight",
                "invalid_bias",
            ],
            Mode::Continuous => &[
                "gamma_conv.weight",
                "gamma_conv.bias",
                "beta_conv.weight",
                "beta_conv.bias",
            ],
        }
    }
}

/// Packs the tables of a layer for the kernel: `part(name)` is each tensor of
/// [`Mode::table_names`], flattened; they are concatenated in that order.
pub fn pack_tables<'a>(mode: Mode, part: impl Fn(&str) -> &'a [f32]) -> Vec<f32> {
    mode.table_names()
        .iter()
        .flat_map(|n| part(n).iter().copied())
        .collect()
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    c: u32,
    dc: u32,
    h: u32,
    w: u32,
    z0: u32,
    nz: u32,
    flags: u32,
    nw: u32,
    x_off: u32,
    skip_off: u32,
    total: u32,
    _p: u32,
}

/// Records `x = relu?(x * gamma + beta) (+ skip)` in place.
#[allow(clippy::too_many_arguments)]
pub fn record(
    gpu: &Kernels,
    label: &str,
    mode: Mode,
    s: &CcvShape,
    cond: TRef<'_>,
    tables: &wgpu::Buffer,
    skip: Option<TRef<'_>>,
    x: TRef<'_>,
    relu: bool,
) -> Result<Vec<Step>> {
    let plane = s.c as u64 * s.h as u64 * s.w as u64;
    let fits = |z0: u32, nz: u32| {
        window_bytes(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane, x.elem) <= gpu.max_binding
    };
    let tiles = slabs(s.dc, fits)
        .ok_or_else(|| binding_error(gpu, label, window_bytes(gpu, 0, plane, x.elem)))?;
    let mut steps = Vec::new();
    for (t, &(z0, nz)) in tiles.iter().enumerate() {
        let xw = x.window(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane);
        let sk = skip.unwrap_or(x);
        let sw = if skip.is_some() {
            sk.window(gpu, z0 as u64 * plane, (z0 + nz) as u64 * plane)
        } else {
            sk.window(gpu, 0, 1)
        };
        let total = nz as u64 * plane;
        let p = Params {
            c: s.c,
            dc: s.dc,
            h: s.h,
            w: s.w,
            z0,
            nz,
            flags: relu as u32 | (skip.is_some() as u32) << 1,
            nw: s.nw,
            x_off: xw.elem_off,
            skip_off: sw.elem_off,
            total: total as u32,
            _p: 0,
        };
        steps.push(gpu.step(
            KernelKey::CcvNorm(mode, super::Io::of(&x, &x)),
            &format!("{label}[{t}]"),
            bytemuck::bytes_of(&p),
            &[cond.whole(), BufRange::whole(tables), sk.bind(sw)],
            &[x.bind(xw)],
            total,
        )?);
    }
    Ok(steps)
}

/// The hierarchical tables (packed by [`pack_tables`]: 8 parts of `c*dc`) re-laid out for the hoisted
/// epilogue: per (c, d) two vec4s, (phi_g, psi_g, phi_h, psi_h) and (inv_w, inv_b, 0, 0).
pub fn hoist_hier_tables(tab: &[f32]) -> Vec<f32> {
    assert_eq!(tab.len() % 8, 0, "hierarchical tables: 8 parts");
    let n = tab.len() / 8;
    let mut out = vec![0.0f32; 8 * n];
    for cd in 0..n {
        for (j, part) in [0, 1, 2, 3, 6, 7].into_iter().enumerate() {
            out[cd * 8 + j] = tab[part * n + cd];
        }
    }
    out
}

/// Bytes of a hierarchical layer's per-(cell, channel) sums: `[c][cells]` vec4.
pub fn hier_sums_bytes(c: u32, cells: u64) -> u64 {
    cells * c as u64 * 16
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct HierParams {
    c: u32,
    dc: u32,
    cells: u32,
    nw: u32,
}

/// Records the per-(cell, channel) bin sums of a hierarchical layer (`shaders/ccv_hier_prep.wgsl`)
/// into `sums` ([`hier_sums_bytes`]), for the fused epilogue.
#[allow(clippy::too_many_arguments)]
pub fn record_hier_prep(
    gpu: &Kernels,
    label: &str,
    c: u32,
    dc: u32,
    cells: u32,
    nw: u32,
    cond: TRef<'_>,
    tables: &wgpu::Buffer,
    sums: TRef<'_>,
) -> Result<Step> {
    let need = hier_sums_bytes(c, cells as u64);
    if need > gpu.max_binding {
        return Err(binding_error(gpu, label, need));
    }
    let p = HierParams { c, dc, cells, nw };
    gpu.step(
        KernelKey::CcvHierPrep,
        label,
        bytemuck::bytes_of(&p),
        &[cond.whole(), BufRange::whole(tables)],
        &[sums.whole()],
        cells as u64 * c as u64,
    )
}

#[cfg(test)]
mod uniform_tests {
    use super::*;

    #[test]
    fn uniforms_match_the_shaders() {
        use crate::kernels::registry::check_uniform;
        use crate::kernels::{Io, KernelKey};
        let p = crate::uniform_layout!(Params {
            c,
            dc,
            h,
            w,
            z0,
            nz,
            flags,
            nw,
            x_off,
            skip_off,
            total,
            _p
        });
        for m in [Mode::Categorical, Mode::Hierarchical, Mode::Continuous] {
            check_uniform(KernelKey::CcvNorm(m, Io::default()), p.clone());
        }
        check_uniform(
            KernelKey::CcvHierPrep,
            crate::uniform_layout!(HierParams { c, dc, cells, nw }),
        );
    }
}
