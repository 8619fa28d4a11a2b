//! The registry of kernels: every WGSL source, the key of each pipeline variant ([`KernelKey`]) and
//! what it compiles to (source, entry point, binding access, text substitutions).

use super::preprocess::preprocess;
use super::tensor::TRef;
use super::{ccvnorm, OCB};

/// WGSL sources, one per kernel family.
pub mod source {
    pub const CONV2D: &str = include_str!("../../shaders/conv2d.wgsl");
    pub const CONV3D: &str = include_str!("../../shaders/conv3d.wgsl");
    pub const DECONV3D: &str = include_str!("../../shaders/deconv3d.wgsl");
    pub const LIDAR: &str = include_str!("../../shaders/lidar.wgsl");
    pub const CCVNORM: &str = include_str!("../../shaders/ccvnorm.wgsl");
    /// The two soft-argmin kernels end with the confidence functions of `confidence.wgsl`.
    pub const SOFT_ARGMIN: &str = concat!(
        include_str!("../../shaders/soft_argmin.wgsl"),
        include_str!("../../shaders/confidence.wgsl")
    );
    pub const DECONV_SOFT_ARGMIN: &str = concat!(
        include_str!("../../shaders/deconv_soft_argmin.wgsl"),
        include_str!("../../shaders/confidence.wgsl")
    );
    pub const DECONV3D_C1: &str = include_str!("../../shaders/deconv3d_c1.wgsl");
    pub const CCV_EPILOGUE: &str = include_str!("../../shaders/ccv_epilogue.wgsl");
    pub const CCV_HIER_EPILOGUE: &str = include_str!("../../shaders/ccv_hier_epilogue.wgsl");
    pub const CCV_HIER_PREP: &str = include_str!("../../shaders/ccv_hier_prep.wgsl");
    pub const PEAK: &str = include_str!("../../shaders/peak.wgsl");
    pub const COST_PREP: &str = include_str!("../../shaders/cost_prep.wgsl");
    pub const COST_COMBINE: &str = include_str!("../../shaders/cost_combine.wgsl");
    pub const WINOGRAD3D: &str = include_str!("../../shaders/winograd3d.wgsl");
    pub const WINO_IN: &str = include_str!("../../shaders/wino_in.wgsl");
    pub const WINO_GEMM: &str = include_str!("../../shaders/wino_gemm.wgsl");
    pub const WINO_OUT: &str = include_str!("../../shaders/wino_out.wgsl");
    pub const WINO4_IN: &str = include_str!("../../shaders/wino4_in.wgsl");
    pub const WINO4_OUT: &str = include_str!("../../shaders/wino4_out.wgsl");
    /// Every source with its file name, for validation.
    pub const ALL: &[(&str, &str)] = &[
        ("conv2d.wgsl", CONV2D),
        ("conv3d.wgsl", CONV3D),
        ("deconv3d.wgsl", DECONV3D),
        ("lidar.wgsl", LIDAR),
        ("ccvnorm.wgsl", CCVNORM),
        ("soft_argmin.wgsl", SOFT_ARGMIN),
        ("deconv_soft_argmin.wgsl", DECONV_SOFT_ARGMIN),
        ("deconv3d_c1.wgsl", DECONV3D_C1),
        ("ccv_hier_prep.wgsl", CCV_HIER_PREP),
        ("peak.wgsl", PEAK),
        ("cost_prep.wgsl", COST_PREP),
        ("cost_combine.wgsl", COST_COMBINE),
        ("winograd3d.wgsl", WINOGRAD3D),
        ("wino_in.wgsl", WINO_IN),
        ("wino_gemm.wgsl", WINO_GEMM),
        ("wino_out.wgsl", WINO_OUT),
        ("wino4_in.wgsl", WINO4_IN),
        ("wino4_out.wgsl", WINO4_OUT),
    ];
}

/// A kernel and variant: the cache key of one pipeline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum KernelKey {
    Conv2d,
    /// `cost`: the input is the pair of feature maps, gathered into the cost volume on the fly.
    /// `xb` x positions per invocation, `stride` 1 or 2 (compile-time for the unrolled row loads).
    /// `ccv`: 0, or 1 + the [`ccvnorm::Mode`] of a fused CCVNorm epilogue (two more bindings).
    Conv3d {
        cost: bool,
        ocb: u32,
        xb: u32,
        stride: u32,
        ccv: u32,
        io: Io,
        /// workgroup size ([`super::plane_wg`])
        wg: u32,
        /// the weight block is bound as a uniform buffer ([`super::pack::fits_uniform`]), else as
        /// storage
        uniform: bool,
    },
    /// Stride-1 conv3d in the Winograd form ([`super::winograd`]), `ccv` as for `Conv3d`.
    Winograd3d {
        ocb: u32,
        ccv: u32,
        io: Io,
    },
    /// The three passes of the split Winograd form ([`super::winograd_split`]) F(m, 3), `m` = 2 or 4
    /// outputs per tile and axis: input transform, the products (`ocb` output channels times `tb`
    /// tiles per invocation, a multiple of 4), output transform with the conv epilogue (`ccv` as for
    /// `Conv3d`). `plane`: the F(4x4, 3x3) form of a one-slice volume (`m` = 4 only; the products
    /// pass is the same).
    WinoIn {
        io: Io,
        m: u32,
        plane: bool,
    },
    WinoGemm {
        ocb: u32,
        tb: u32,
        m: u32,
        /// workgroup size (a power of two up to [`super::WG`]: smaller for slabs of few tiles)
        wg: u32,
    },
    WinoOut {
        ccv: u32,
        io: Io,
        m: u32,
        plane: bool,
    },
    Deconv3d {
        ocb: u32,
        xb: u32,
        ccv: u32,
        io: Io,
        /// workgroup size ([`super::plane_wg`])
        wg: u32,
        /// the weight block is bound as a uniform buffer ([`super::deconv3d::uniform_weights`]),
        /// else as storage
        uniform: bool,
    },
    /// Transposed conv to one output channel (l37), vec4s over input channels; `uniform` as for
    /// `Deconv3d`.
    Deconv3dC1 {
        xb: u32,
        io: Io,
        uniform: bool,
    },
    /// The 2D per-view maps of the factored cost-volume conv (l19, l21).
    CostPrep {
        ocb: u32,
        xb: u32,
        stride: u32,
        /// the weight block is bound as a uniform buffer, else as storage
        uniform: bool,
    },
    /// Per-(cell, channel) bin sums of a hierarchical CCVNorm layer.
    CcvHierPrep,
    /// Peak microbenchmarks (benches).
    PeakFma,
    PeakCopy,
    /// Sums the maps into the cost-volume conv's output.
    CostCombine {
        ccv: u32,
        io: Io,
    },
    LidarCategorical,
    LidarContinuous,
    CcvNorm(ccvnorm::Mode, Io),
    SoftArgmin(Io),
    /// The last transposed conv (to one channel) fused with the soft-argmin.
    DeconvSoftArgmin(Io),
}

/// Storage types of a kernel's activation bindings: its input (`TI` in the shader) and its output
/// and skip (`TO`), f32 or f16 (f16 storage: loaded into f32, computed in f32, rounded on store).
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize,
)]
pub struct Io {
    pub in_f16: bool,
    pub out_f16: bool,
}

impl Io {
    /// The storage types of tensors `input` and `out`.
    pub fn of(input: &TRef<'_>, out: &TRef<'_>) -> Io {
        Io {
            in_f16: input.elem == 2,
            out_f16: out.elem == 2,
        }
    }
    /// Bytes per element of the input and of the output.
    pub fn elems(self) -> (u64, u64) {
        let b = |f16: bool| if f16 { 2 } else { 4 };
        (b(self.in_f16), b(self.out_f16))
    }
    fn defines(self, k: &mut KernelDef) {
        let t = |h: bool| if h { "f16" } else { "f32" }.to_string();
        k.defines.push(("ENABLE", self.prelude()));
        k.defines.push(("TI", t(self.in_f16)));
        k.defines.push(("TO", t(self.out_f16)));
    }
    /// The shader's first lines: `enable f16;` where a binding is f16, and `to_out`, the conversion
    /// of a computed value to the output's storage (f16: saturated to ±65504, f16's largest finite
    /// value, so that an overflow stays finite instead of becoming inf and then NaN downstream).
    pub fn prelude(self) -> String {
        let mut s = String::new();
        if self.in_f16 || self.out_f16 {
            s.push_str("enable f16;\n");
        }
        s.push_str(if self.out_f16 {
            "fn to_out(v: f32) -> f16 { return f16(clamp(v, -65504.0, 65504.0)); }"
        } else {
            "fn to_out(v: f32) -> f32 { return v; }"
        });
        s
    }
}

pub(crate) struct KernelDef {
    pub(crate) source: &'static str,
    pub(crate) entry: &'static str,
    /// Access of each buffer binding after the parameters, in order: `r` read-only storage
    /// (weights), `w` read-write storage, `u` a uniform buffer (weight blocks). Activations
    /// are bound read-write even when only read: the memory plan packs several tensors into one
    /// buffer, and wgpu tracks usage per buffer, so one dispatch may not mix read-only and
    /// read-write bindings of the same buffer.
    pub(crate) access: String,
    /// Text substitutions applied to the source (for array sizes that must be compile-time).
    pub(crate) defines: Vec<(&'static str, String)>,
}

/// The epilogue of kernels without CCVNorm (the functions of `ccv_epilogue.wgsl`, as the identity).
const CCV_IDENTITY: &str = "fn ccv(x: f32, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 { return x; }
fn ccv_q(c: u32, cell: u32, nc: u32, nw: u32) -> vec4<f32> { return vec4<f32>(0.0); }
fn ccv_qx(x: f32, q: vec4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 { return x; }
fn ccv_t(c: u32, d: u32, dc: u32) -> mat2x4<f32> { return mat2x4<f32>(); }
fn ccv_tx(x: f32, t: mat2x4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 { return x; }";

impl KernelDef {
    /// Pastes the CCVNorm epilogue function (`ccv != 0`: mode `ccv - 1`, its two bindings numbered
    /// from `binding`) or the identity into `{{CCV}}`. `hoisted`: the hierarchical mode reads the
    /// per-cell sums of `ccv_hier_prep.wgsl` instead of the conditioning map (fused conv epilogues).
    fn epilogue(&mut self, ccv: u32, binding: u32, hoisted: bool) {
        if ccv == 0 {
            self.defines.insert(0, ("CCV", CCV_IDENTITY.to_string()));
            self.defines.push(("CCVON", "0".into()));
            return;
        }
        // the snippet first, so that its own placeholders are substituted after it
        let hier = ccv == 1 + ccvnorm::Mode::Hierarchical as u32;
        let src = if hoisted && hier {
            source::CCV_HIER_EPILOGUE
        } else {
            source::CCV_EPILOGUE
        };
        self.defines.insert(0, ("CCV", src.to_string()));
        self.defines.push(("CCVON", "1".into()));
        self.defines.push(("CCVMODE", (ccv - 1).to_string()));
        self.defines.push(("CCVB0", binding.to_string()));
        self.defines.push(("CCVB1", (binding + 1).to_string()));
        self.access.push_str("wr");
    }
}

/// The access string (input, weights, bias, skip, output) and the declaration of the weights at
/// binding 2 of a kernel whose weights are bound as a uniform window of 64 KiB or as storage.
fn weight_binding(uniform: bool) -> (&'static str, &'static str) {
    if uniform {
        (
            "wurww",
            "@group(0) @binding(2) var<uniform> wt: array<vec4<f32>, 4096>;",
        )
    } else {
        (
            "wrrww",
            "@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;",
        )
    }
}

/// A kernel of `source`'s entry point `entry` with the access of its storage bindings (see
/// [`KernelDef::access`]); every shader's workgroup size and index arithmetic take WG from here.
fn kernel_def(source: &'static str, entry: &'static str, access: &str) -> KernelDef {
    KernelDef {
        source,
        entry,
        access: access.to_string(),
        defines: vec![("WG", super::WG.to_string())],
    }
}

impl KernelKey {
    /// The WGSL text of this variant, substitutions applied.
    pub fn wgsl(self) -> String {
        let d = self.def();
        preprocess(d.source, &d.defines)
    }

    /// Whether the kernel's loops keep naga's loop guard ([`crate::gpu::Gpu::prepare`]): all but the
    /// three passes of the split Winograd form, which measured faster without it on lavapipe at the
    /// same JIT time (the direct and transposed convs did not, and compiled twice as long).
    pub fn loop_guard(self) -> bool {
        !matches!(
            self,
            KernelKey::WinoIn { .. } | KernelKey::WinoGemm { .. } | KernelKey::WinoOut { .. }
        )
    }

    /// [`Self::def`] of the three passes of the split Winograd form.
    fn wino_def(self) -> KernelDef {
        let d = kernel_def;
        match self {
            KernelKey::WinoIn { io, m, plane } => {
                assert!(m == 4 || !plane, "the plane form has F(4,3) tiles");
                let src = if m == 4 {
                    source::WINO4_IN
                } else {
                    source::WINO_IN
                };
                let mut k = d(src, "main", "ww");
                io.defines(&mut k);
                if m == 4 {
                    k.defines
                        .push(("NZ", if plane { "1" } else { "6" }.to_string()));
                }
                k
            }
            KernelKey::WinoGemm { ocb, tb, m, wg } => {
                let mut k = d(source::WINO_GEMM, "main", "wrw");
                k.defines[0].1 = wg.to_string();
                k.defines.push(("QA", ((m + 2) * (m + 2)).to_string()));
                k.defines.push(("OCB4", (ocb / 4).to_string()));
                k.defines.push(("OCB", ocb.to_string()));
                k.defines.push(("TB4", (tb / 4).to_string()));
                k
            }
            KernelKey::WinoOut { ccv, io, m, plane } => {
                assert!(m == 4 || !plane, "the plane form has F(4,3) tiles");
                let src = if m == 4 {
                    source::WINO4_OUT
                } else {
                    source::WINO_OUT
                };
                let mut k = d(src, "main", "wrww");
                k.epilogue(ccv, 5, true);
                io.defines(&mut k);
                if m == 4 {
                    let (nz, mz) = if plane { ("1", "1") } else { ("6", "4") };
                    k.defines.push(("NZ", nz.to_string()));
                    k.defines.push(("MZ", mz.to_string()));
                }
                k
            }
            _ => unreachable!("not a Winograd pass"),
        }
    }

    pub(crate) fn def(self) -> KernelDef {
        let d = kernel_def;
        match self {
            KernelKey::Conv2d => {
                let mut k = d(source::CONV2D, "main", "wrrww");
                k.defines.push(("OCB4", (OCB / 4).to_string()));
                k
            }
            KernelKey::Conv3d {
                cost,
                ocb,
                xb,
                stride,
                ccv,
                io,
                wg,
                uniform,
            } => {
                let (access, wdecl) = weight_binding(uniform);
                let mut k = d(source::CONV3D, "main", access);
                k.defines.push(("WDECL", wdecl.to_string()));
                k.defines[0].1 = wg.to_string();
                k.epilogue(ccv, 6, true);
                io.defines(&mut k);
                k.defines.push(("COST", (cost as u32).to_string()));
                k.defines.push(("OCB4", (ocb / 4).to_string()));
                k.defines.push(("XB", xb.to_string()));
                k.defines.push(("S", stride.to_string()));
                k.defines.push(("NL", ((xb - 1) * stride + 3).to_string()));
                k
            }
            KernelKey::Winograd3d { ocb, ccv, io } => {
                let mut k = d(source::WINOGRAD3D, "main", "wrrww");
                k.epilogue(ccv, 6, true);
                io.defines(&mut k);
                k.defines.push(("OCB4", (ocb / 4).to_string()));
                k
            }
            KernelKey::WinoIn { .. } | KernelKey::WinoGemm { .. } | KernelKey::WinoOut { .. } => {
                self.wino_def()
            }
            KernelKey::Deconv3d {
                ocb,
                xb,
                ccv,
                io,
                wg,
                uniform,
            } => {
                let (access, wdecl) = weight_binding(uniform);
                let mut k = d(source::DECONV3D, "main", access);
                k.defines.push(("WDECL", wdecl.to_string()));
                k.defines[0].1 = wg.to_string();
                k.epilogue(ccv, 6, true);
                io.defines(&mut k);
                k.defines.push(("OCB4", (ocb / 4).to_string()));
                k.defines.push(("XB", xb.to_string()));
                k.defines.push(("NL", (xb + 1).to_string()));
                k
            }
            KernelKey::Deconv3dC1 { xb, io, uniform } => {
                let (access, wdecl) = weight_binding(uniform);
                let mut k = d(source::DECONV3D_C1, "main", &access[..4]);
                k.defines.push(("WDECL", wdecl.to_string()));
                io.defines(&mut k);
                k.defines.push(("XB", xb.to_string()));
                k.defines.push(("NL", (xb + 1).to_string()));
                k
            }
            KernelKey::CostPrep {
                ocb,
                xb,
                stride,
                uniform,
            } => {
                let (access, wdecl) = weight_binding(uniform);
                let mut k = d(source::COST_PREP, "main", &format!("{}w", &access[..2]));
                k.defines.push(("WDECL", wdecl.to_string()));
                k.defines.push(("OCB4", (ocb / 4).to_string()));
                k.defines.push(("XB", xb.to_string()));
                k.defines.push(("S", stride.to_string()));
                k.defines.push(("NL", ((xb - 1) * stride + 3).to_string()));
                k
            }
            KernelKey::CostCombine { ccv, io } => {
                let mut k = d(source::COST_COMBINE, "main", "wwwrw");
                k.epilogue(ccv, 6, true);
                io.defines(&mut k);
                k
            }
            KernelKey::CcvHierPrep => d(source::CCV_HIER_PREP, "main", "wrw"),
            KernelKey::PeakFma => d(source::PEAK, "fma", "ww"),
            KernelKey::PeakCopy => d(source::PEAK, "copy", "ww"),
            KernelKey::LidarCategorical => d(source::LIDAR, "categorical", "ww"),
            KernelKey::LidarContinuous => d(source::LIDAR, "continuous", "ww"),
            KernelKey::CcvNorm(mode, io) => {
                let mut k = d(source::CCVNORM, "main", "");
                k.epilogue(1 + mode as u32, 1, false);
                k.access.push_str("ww");
                io.defines(&mut k);
                k
            }
            KernelKey::SoftArgmin(io) => {
                let mut k = d(source::SOFT_ARGMIN, "main", "wwww");
                io.defines(&mut k);
                k
            }
            KernelKey::DeconvSoftArgmin(io) => {
                let mut k = d(source::DECONV_SOFT_ARGMIN, "main", "wrrwww");
                io.defines(&mut k);
                k
            }
        }
    }
}

/// The layout of a `#[repr(C)]` uniform struct: its size and its fields' names and byte offsets.
/// [`uniform_layout!`](crate::uniform_layout) builds it and fails to compile when a field is left out.
#[cfg(test)]
pub(crate) type RustLayout = (usize, Vec<(&'static str, usize)>);

/// Checks the Rust side of the Rust↔WGSL uniform contract: lays out the struct of `key`'s shader at
/// `@group(0) @binding(0)` with naga's layouter and compares its size and its members (name and
/// offset, in order; members whose name starts with `_` are padding) with `rust`.
#[cfg(test)]
#[track_caller]
pub(crate) fn check_uniform(key: KernelKey, rust: RustLayout) {
    use wgpu::naga;
    let src = key.wgsl();
    let module = naga::front::wgsl::parse_str(&src)
        .unwrap_or_else(|e| panic!("{key:?}: {}", e.emit_to_string(&src)));
    let (_, var) = module
        .global_variables
        .iter()
        .find(|(_, v)| {
            v.space == naga::AddressSpace::Uniform
                && v.binding
                    .as_ref()
                    .is_some_and(|b| (b.group, b.binding) == (0, 0))
        })
        .unwrap_or_else(|| panic!("{key:?}: no uniform at @group(0) @binding(0)"));
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).expect("layout");
    let size = layouter[var.ty].size as usize;
    let naga::TypeInner::Struct { members, .. } = &module.types[var.ty].inner else {
        panic!("{key:?}: the uniform is not a struct");
    };
    let wgsl: Vec<(String, usize)> = members
        .iter()
        .map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize))
        .filter(|(n, _)| !n.starts_with('_'))
        .collect();
    let (rsize, rfields) = rust;
    let rust: Vec<(String, usize)> = rfields
        .into_iter()
        .filter(|(n, _)| !n.starts_with('_'))
        .map(|(n, o)| (n.to_string(), o))
        .collect();
    assert_eq!(
        rsize, size,
        "{key:?}: Rust params are {rsize} bytes, WGSL {size}"
    );
    assert_eq!(rust, wgsl, "{key:?}: members (name, offset)");
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every shader parses and validates with naga (with each variant's substitutions).
    #[test]
    fn shaders_validate() {
        use wgpu::naga;
        let id = CCV_IDENTITY;
        for (name, src) in source::ALL {
            // the identity epilogue and the CCVNorm one in each mode (ccvnorm.wgsl: always CCVNorm)
            let b0 = match *name {
                "ccvnorm.wgsl" => 1,
                "wino_out.wgsl" | "wino4_out.wgsl" => 5,
                _ => 6,
            };
            let epis: Vec<(String, u32)> = (0..3)
                .map(|m| (source::CCV_EPILOGUE.to_string(), m))
                .chain((b0 != 1).then(|| (id.to_string(), 0)))
                .chain((b0 != 1).then(|| (source::CCV_HIER_EPILOGUE.to_string(), 1)))
                .collect();
            for (((ocb4, xb, st), (epi, mode)), (ti, to)) in
                [(1, 1, 1), (2, 4, 2), (4, 4, 1), (2, 3, 1)]
                    .into_iter()
                    .flat_map(|t| epis.iter().cloned().map(move |e| (t, e)))
                    .flat_map(|t| {
                        [("f32", "f32"), ("f16", "f16"), ("f32", "f16")].map(|io| (t.clone(), io))
                    })
            {
                let epi_is_ccv = epi != id;
                let defs = [
                    ("WG", super::super::WG.to_string()),
                    ("CCV", epi),
                    ("CCVMODE", format!("{mode}")),
                    ("CCVON", format!("{}", epi_is_ccv as u32)),
                    ("CCVB0", format!("{b0}")),
                    ("CCVB1", format!("{}", b0 + 1)),
                    ("OCB4", format!("{ocb4}")),
                    ("XB", format!("{xb}")),
                    ("S", format!("{st}")),
                    ("TB4", format!("{xb}")),
                    // positions per D index of the products pass: F(2,3) or F(4,3)
                    ("QA", format!("{}", if xb % 2 == 0 { 16 } else { 36 })),
                    ("OCB", format!("{}", 4 * ocb4)),
                    // the weights as a uniform window (odd xb) or as storage
                    ("WDECL", weight_binding(xb % 2 == 1).1.to_string()),
                    ("NL", format!("{}", (xb - 1) * st + 3)),
                    ("COST", format!("{}", xb % 2)),
                    // F(4,3)'s transformed positions and outputs along D: 6 and 4, or 1 and 1 for
                    // the plane form (once)
                    ("NZ", format!("{}", if st == 2 { 1 } else { 6 })),
                    ("MZ", format!("{}", if st == 2 { 1 } else { 4 })),
                    (
                        "ENABLE",
                        Io {
                            in_f16: ti == "f16",
                            out_f16: to == "f16",
                        }
                        .prelude(),
                    ),
                    ("TI", ti.into()),
                    ("TO", to.into()),
                ];
                let s = preprocess(src, &defs);
                let module = naga::front::wgsl::parse_str(&s)
                    .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&s)));
                // the workgroup size is the one the dispatch grid assumes
                for e in &module.entry_points {
                    assert_eq!(
                        e.workgroup_size,
                        [super::super::WG, 1, 1],
                        "{name}: {}",
                        e.name
                    );
                }
                naga::valid::Validator::new(
                    naga::valid::ValidationFlags::all(),
                    naga::valid::Capabilities::SHADER_FLOAT16,
                )
                .validate(&module)
                .unwrap_or_else(|e| panic!("{name}: {e:?}"));
            }
        }
    }
}
