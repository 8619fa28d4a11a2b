//! The WGSL kernel library: one shader file per family (under `shaders/`), one cached pipeline per
//! (kernel, variant), explicit bind-group layouts, and the dispatch step type the executor records.
//!
//! Binding convention for every kernel: `@binding(0)` is the uniform of shapes and offsets, then the
//! read-only storage buffers, then the read-write ones. Work is spread over a 2D grid of workgroups of
//! [`WG`] invocations (see `linear_id` in the shaders) to stay under 65,535 workgroups per dimension.

pub mod ccvnorm;
pub mod conv2d;
pub mod conv3d;
pub mod costconv;
pub mod deconv3d;
pub mod lidar;
pub mod peak;
pub mod soft_argmin;
pub mod winograd;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::error::Result;
use crate::gpu::{BufRange, Gpu};

/// Invocations per workgroup, for every kernel.
pub const WG: u32 = 64;

/// WGSL sources, one per kernel family.
pub mod source {
    pub const CONV2D: &str = include_str!("../../shaders/conv2d.wgsl");
    pub const CONV3D: &str = include_str!("../../shaders/conv3d.wgsl");
    pub const DECONV3D: &str = include_str!("../../shaders/deconv3d.wgsl");
    pub const LIDAR: &str = include_str!("../../shaders/lidar.wgsl");
    pub const CCVNORM: &str = include_str!("../../shaders/ccvnorm.wgsl");
    pub const SOFT_ARGMIN: &str = include_str!("../../shaders/soft_argmin.wgsl");
    pub const DECONV_SOFT_ARGMIN: &str = include_str!("../../shaders/deconv_soft_argmin.wgsl");
    pub const DECONV3D_C1: &str = include_str!("../../shaders/deconv3d_c1.wgsl");
    pub const CCV_EPILOGUE: &str = include_str!("../../shaders/ccv_epilogue.wgsl");
    pub const CCV_HIER_EPILOGUE: &str = include_str!("../../shaders/ccv_hier_epilogue.wgsl");
    pub const CCV_HIER_PREP: &str = include_str!("../../shaders/ccv_hier_prep.wgsl");
    pub const PEAK: &str = include_str!("../../shaders/peak.wgsl");
    pub const COST_PREP: &str = include_str!("../../shaders/cost_prep.wgsl");
    pub const COST_COMBINE: &str = include_str!("../../shaders/cost_combine.wgsl");
    pub const WINOGRAD3D: &str = include_str!("../../shaders/winograd3d.wgsl");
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
    ];
}

/// Output channels per invocation of the register-blocked conv kernels (a multiple of 4).
pub const OCB: u32 = 16;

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
    },
    Deconv3d {
        ocb: u32,
        xb: u32,
        ccv: u32,
        io: Io,
    },
    /// Stride-1 conv3d in the Winograd form ([`winograd`]), `ccv` as for `Conv3d`.
    Winograd3d {
        ocb: u32,
        ccv: u32,
        io: Io,
    },
    /// Transposed conv to one output channel (l37), vec4s over input channels.
    Deconv3dC1 {
        xb: u32,
        io: Io,
    },
    /// The 2D per-view maps of the factored cost-volume conv (l19, l21).
    CostPrep {
        ocb: u32,
        xb: u32,
        stride: u32,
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

struct KernelDef {
    source: &'static str,
    entry: &'static str,
    /// Access of each storage binding in order: `r` read-only (weights), `w` read-write. Activations
    /// are bound read-write even when only read: the memory plan packs several tensors into one
    /// buffer, and wgpu tracks usage per buffer, so one dispatch may not mix read-only and
    /// read-write bindings of the same buffer.
    access: String,
    constants: Vec<(&'static str, f64)>,
    /// Text substitutions applied to the source (for array sizes that must be compile-time).
    defines: Vec<(&'static str, String)>,
}

/// The epilogue of kernels without CCVNorm (the functions of `ccv_epilogue.wgsl`, as the identity).
const CCV_IDENTITY: &str = "fn ccv(x: f32, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 { return x; }
fn ccv_q(c: u32, cell: u32, nc: u32, nw: u32) -> vec4<f32> { return vec4<f32>(0.0); }
fn ccv_qx(x: f32, q: vec4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 { return x; }";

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
        let on = if hoisted && hier { "2" } else { "1" };
        self.defines.push(("CCVON", on.into()));
        self.defines.push(("CCVMODE", (ccv - 1).to_string()));
        self.defines.push(("CCVB0", binding.to_string()));
        self.defines.push(("CCVB1", (binding + 1).to_string()));
        self.access.push_str("wr");
    }
}

impl KernelKey {
    fn def(self) -> KernelDef {
        let d = |source, entry, access: &str| KernelDef {
            source,
            entry,
            access: access.to_string(),
            constants: vec![],
            defines: vec![],
        };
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
            } => {
                let mut k = d(source::CONV3D, "main", "wrrww");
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
            KernelKey::Deconv3d { ocb, xb, ccv, io } => {
                let mut k = d(source::DECONV3D, "main", "wrrww");
                k.epilogue(ccv, 6, true);
                io.defines(&mut k);
                k.defines.push(("OCB4", (ocb / 4).to_string()));
                k.defines.push(("XB", xb.to_string()));
                k.defines.push(("NL", (xb + 1).to_string()));
                k
            }
            KernelKey::Deconv3dC1 { xb, io } => {
                let mut k = d(source::DECONV3D_C1, "main", "wrrw");
                io.defines(&mut k);
                k.defines.push(("XB", xb.to_string()));
                k.defines.push(("NL", (xb + 1).to_string()));
                k
            }
            KernelKey::CostPrep { ocb, xb, stride } => {
                let mut k = d(source::COST_PREP, "main", "wrw");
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

/// A pipeline with its explicit bind-group layout. The layout exists at once (steps bind against
/// it); the pipeline is compiled later ([`Gpu::compile`]: the pipelines of a whole plan at once, on
/// several threads), or at the latest when a step using it is first submitted.
pub struct Kernel {
    pub key: KernelKey,
    pipeline: std::sync::OnceLock<wgpu::ComputePipeline>,
    pub layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    /// Storage bindings after the uniform.
    bindings: u32,
}

impl Kernel {
    /// The compiled pipeline (compiled by [`Gpu::compile`] or [`Gpu::run`] before any step is encoded).
    pub fn pipeline(&self) -> &wgpu::ComputePipeline {
        self.pipeline
            .get()
            .expect("pipeline compiled before its steps are encoded (Gpu::compile)")
    }
    /// Whether the pipeline is compiled.
    pub fn compiled(&self) -> bool {
        self.pipeline.get().is_some()
    }
}

/// The driver's pipeline cache (wgpu's `PipelineCache`, Vulkan only) persisted in a file:
/// `CCVNORM_PIPELINE_CACHE` (a file path; `0` switches it off), else
/// `$XDG_CACHE_HOME/ccvnorm/` or `~/.cache/ccvnorm/` with wgpu's per-adapter file name. A missing,
/// stale or foreign file is ignored (the driver validates it and starts empty); failing to write it
/// only costs the next cold start.
pub struct PipelineCacheFile {
    pub(crate) cache: wgpu::PipelineCache,
    path: std::path::PathBuf,
    saved: Mutex<usize>,
}

impl PipelineCacheFile {
    /// The cache file for an adapter, or None where it is switched off or the backend has no cache.
    pub fn path(info: &wgpu::AdapterInfo) -> Option<std::path::PathBuf> {
        let env = std::env::var_os("CCVNORM_PIPELINE_CACHE");
        if env.as_deref() == Some(std::ffi::OsStr::new("0")) {
            return None;
        }
        let name = wgpu::util::pipeline_cache_key(info)?;
        if let Some(p) = env.filter(|p| !p.is_empty()) {
            return Some(p.into());
        }
        let base = std::env::var_os("XDG_CACHE_HOME")
            .map(std::path::PathBuf::from)
            .or_else(|| {
                std::env::var_os("HOME").map(|h| std::path::Path::new(&h).join(".cache"))
            })?;
        Some(base.join("ccvnorm").join(name))
    }

    pub(crate) fn open(device: &wgpu::Device, path: std::path::PathBuf) -> Self {
        let data = std::fs::read(&path).ok();
        // SAFETY: the data is what `get_data` wrote to this per-adapter file (see `save`); wgpu
        // checks its header against the adapter and driver, and `fallback` starts an empty cache
        // when it does not match.
        let cache = unsafe {
            device.create_pipeline_cache(&wgpu::PipelineCacheDescriptor {
                label: Some("ccvnorm pipelines"),
                data: data.as_deref(),
                fallback: true,
            })
        };
        PipelineCacheFile {
            cache,
            path,
            saved: Mutex::new(data.map_or(0, |d| d.len())),
        }
    }

    /// Writes the cache to its file (atomically: a temporary file, then a rename) when it grew.
    fn save(&self) {
        let Some(data) = self.cache.get_data() else {
            return;
        };
        let mut saved = self.saved.lock().unwrap();
        if data.len() == *saved {
            return;
        }
        let tmp = self
            .path
            .with_extension(format!("tmp{}", std::process::id()));
        let ok = self
            .path
            .parent()
            .is_none_or(|d| std::fs::create_dir_all(d).is_ok())
            && std::fs::write(&tmp, &data).is_ok()
            && std::fs::rename(&tmp, &self.path).is_ok();
        if ok {
            *saved = data.len();
        } else {
            let _ = std::fs::remove_file(&tmp);
        }
    }
}

impl Gpu {
    fn save_pipeline_cache(&self) {
        if let Some(c) = &self.pipeline_cache {
            c.save();
        }
    }
}

/// The per-device pipeline cache.
#[derive(Default)]
pub struct KernelCache(Mutex<HashMap<KernelKey, Arc<Kernel>>>);

/// A register-blocked conv layer as the row-block tuner knows it: the kernel, its shape, its weight
/// blocking and its storage types. The row block (x positions per invocation) is a pipeline variant;
/// its best value depends on the device (registers, SIMD width, caches), so it is chosen per device by
/// measuring ([`crate::model::Engine::tune`]), with a heuristic measured on lavapipe as the default.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum TuneKey {
    Conv3d {
        cin: u32,
        cout: u32,
        din: u32,
        hin: u32,
        win: u32,
        stride: u32,
        cost: bool,
        ocb: u32,
        io: Io,
    },
    Deconv3d {
        cin: u32,
        cout: u32,
        din: u32,
        hin: u32,
        win: u32,
        ocb: u32,
        io: Io,
    },
}

impl TuneKey {
    /// The row width the row block divides: the output width of a conv3d, the input width of a
    /// transposed conv (whose row block counts outputs per parity class).
    fn width(&self) -> u32 {
        match *self {
            TuneKey::Conv3d { win, stride, .. } => (win + 2 - 3) / stride + 1,
            TuneKey::Deconv3d { win, .. } => win,
        }
    }
    /// The row blocks worth trying for this layer (output positions per invocation along x).
    /// For the stride-1 conv3d layers that have a Winograd form, [`winograd::FORM`] (0) is one of them.
    pub fn candidates(&self) -> Vec<u32> {
        let width = self.width();
        let wino = self.winograd_form().then_some(winograd::FORM);
        wino.into_iter()
            .chain(
                [1, 2, 4, 8]
                    .into_iter()
                    .filter(|&xb| xb == 1 || width >= 2 * xb),
            )
            .collect()
    }
    /// Whether the layer is a conv3d that can run in the Winograd form.
    fn winograd_form(&self) -> bool {
        matches!(*self, TuneKey::Conv3d { stride: 1, cost: false, din, hin, win, .. }
            if din >= 2 && hin >= 2 && win >= 2)
    }
    /// The row block the layer takes untuned: the heuristic measured on lavapipe.
    pub fn default_row_block(&self) -> u32 {
        match *self {
            TuneKey::Conv3d {
                cin, din, hin, win, ..
            } if self.winograd_form() && winograd::default_on(cin, din, hin, win) => winograd::FORM,
            _ => self.direct_row_block(),
        }
    }
    /// The direct form's untuned row block (the heuristic measured on lavapipe).
    pub fn direct_row_block(&self) -> u32 {
        match *self {
            TuneKey::Conv3d { stride, .. } => conv3d::row_block(stride, self.width()),
            TuneKey::Deconv3d { ocb, .. } => deconv3d::row_block(ocb, self.width()),
        }
    }
}

/// Row blocks chosen per layer for one device (empty: every layer takes the default heuristic).
#[derive(Default)]
pub struct Tuning(Mutex<HashMap<TuneKey, u32>>);

impl Gpu {
    /// The row block tuned for `key` on this device, or its default.
    pub fn row_block(&self, key: &TuneKey) -> u32 {
        self.tuning
            .0
            .lock()
            .unwrap()
            .get(key)
            .copied()
            .unwrap_or_else(|| key.default_row_block())
    }
    /// Every tuned row block of this device.
    pub fn tuned_row_blocks(&self) -> Vec<(TuneKey, u32)> {
        let mut v: Vec<_> = self
            .tuning
            .0
            .lock()
            .unwrap()
            .iter()
            .map(|(k, x)| (*k, *x))
            .collect();
        v.sort_by_key(|(k, _)| format!("{k:?}"));
        v
    }
    /// Sets (or with `None` clears) the row block of `key` on this device.
    pub fn set_row_block(&self, key: TuneKey, xb: Option<u32>) {
        let mut t = self.tuning.0.lock().unwrap();
        match xb {
            Some(x) => {
                assert!(key.candidates().contains(&x), "row block {x} for {key:?}");
                t.insert(key, x);
            }
            None => {
                t.remove(&key);
            }
        }
    }
}

/// Applies the `{{NAME}}` substitutions of a kernel variant, then expands `//@unroll N0 N1 ...`
/// lines: the line after one is repeated for every index tuple (i0 < N0, i1 < N1, ...), with `$0`,
/// `$1`, ... replaced by the indices and then every `[[a*b+c]]` replaced by its integer value. This is
/// register blocking without arrays, which some compilers (llvmpipe's among them) keep in memory.
pub fn preprocess(src: &str, defines: &[(&str, String)]) -> String {
    let mut s = src.to_string();
    for (k, v) in defines {
        s = s.replace(&format!("{{{{{k}}}}}"), v);
    }
    let mut out = String::with_capacity(s.len() * 2);
    let mut repeat: Option<Vec<usize>> = None;
    for line in s.lines() {
        if let Some(n) = line.trim().strip_prefix("//@unroll ") {
            let dims = n
                .split_whitespace()
                .map(|d| d.trim_end_matches('u').parse().expect("//@unroll count"))
                .collect();
            repeat = Some(dims);
            continue;
        }
        match repeat.take() {
            Some(dims) => {
                let total: usize = dims.iter().product();
                for flat in 0..total {
                    let mut l = line.to_string();
                    let mut rem = flat;
                    for (k, &d) in dims.iter().enumerate().rev() {
                        l = l.replace(&format!("${k}"), &(rem % d).to_string());
                        rem /= d;
                    }
                    out.push_str(&eval_brackets(&l));
                    out.push('\n');
                }
            }
            None => {
                out.push_str(line);
                out.push('\n');
            }
        }
    }
    out
}

/// Replaces `[[expr]]` (integers joined by `+` and `*`) by its value.
fn eval_brackets(line: &str) -> String {
    let mut out = String::new();
    let mut rest = line;
    while let Some(a) = rest.find("[[") {
        let b = rest[a..].find("]]").expect("unclosed [[") + a;
        out.push_str(&rest[..a]);
        let v: i64 = rest[a + 2..b]
            .split('+')
            .map(|t| {
                t.split('*')
                    .map(|f| f.trim().parse::<i64>().expect("[[int expr]]"))
                    .product::<i64>()
            })
            .sum();
        out.push_str(&v.to_string());
        rest = &rest[b + 2..];
    }
    out.push_str(rest);
    out
}

impl Gpu {
    /// The cached kernel for `key` (its layouts; the pipeline is compiled by [`Gpu::compile`]).
    pub fn kernel(&self, key: KernelKey) -> Result<Arc<Kernel>> {
        if let Some(k) = self.kernels.0.lock().unwrap().get(&key) {
            return Ok(k.clone());
        }
        let def = key.def();
        let label = format!("{key:?}");
        let k = self.scoped(&format!("layout {label}"), || {
            let mut entries = vec![wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }];
            for i in 0..def.access.len() as u32 {
                entries.push(wgpu::BindGroupLayoutEntry {
                    binding: 1 + i,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage {
                            read_only: def.access.as_bytes()[i as usize] == b'r',
                        },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                });
            }
            let layout = self
                .device
                .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some(&label),
                    entries: &entries,
                });
            let pl = self
                .device
                .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some(&label),
                    bind_group_layouts: &[Some(&layout)],
                    immediate_size: 0,
                });
            Arc::new(Kernel {
                key,
                pipeline: std::sync::OnceLock::new(),
                layout,
                pipeline_layout: pl,
                bindings: def.access.len() as u32,
            })
        })?;
        let mut cache = self.kernels.0.lock().unwrap();
        Ok(cache.entry(key).or_insert(k).clone())
    }

    /// Compiles the pipelines of `kernels` that are not compiled yet, each once, spread over the
    /// machine's cores (shader compilation is most of a cold first frame: every variant is unrolled
    /// WGSL that the driver compiles on its own), through the device's pipeline cache where it has
    /// one ([`Gpu::pipeline_cache`]). Errors name the kernel.
    pub fn compile<'k>(&self, kernels: impl IntoIterator<Item = &'k Arc<Kernel>>) -> Result<()> {
        let mut todo: Vec<&Arc<Kernel>> = Vec::new();
        for k in kernels {
            if !k.compiled() && !todo.iter().any(|t| t.key == k.key) {
                todo.push(k);
            }
        }
        if todo.is_empty() {
            return Ok(());
        }
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(todo.len());
        let next = std::sync::atomic::AtomicUsize::new(0);
        let results: Vec<Result<()>> = std::thread::scope(|sc| {
            let workers: Vec<_> = (0..threads)
                .map(|_| {
                    sc.spawn(|| -> Result<()> {
                        loop {
                            let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                            let Some(k) = todo.get(i) else {
                                return Ok(());
                            };
                            self.compile_one(k)?;
                        }
                    })
                })
                .collect();
            workers
                .into_iter()
                .map(|w| w.join().expect("pipeline compile thread"))
                .collect()
        });
        results.into_iter().collect::<Result<Vec<()>>>()?;
        self.save_pipeline_cache();
        Ok(())
    }

    /// The pipelines of `steps`, compiled ([`Gpu::compile`]).
    pub fn compile_steps(&self, steps: &[Step]) -> Result<()> {
        self.compile(steps.iter().map(|s| &s.kernel))
    }

    fn compile_one(&self, k: &Kernel) -> Result<()> {
        let def = k.key.def();
        let label = format!("{:?}", k.key);
        let src = preprocess(def.source, &def.defines);
        let pipeline = self.scoped(&format!("compile {label}"), || {
            let module = self
                .device
                .create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(&label),
                    source: wgpu::ShaderSource::Wgsl(src.into()),
                });
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(&label),
                    layout: Some(&k.pipeline_layout),
                    module: &module,
                    entry_point: Some(def.entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &def.constants,
                        zero_initialize_workgroup_memory: false,
                    },
                    cache: self.pipeline_cache.as_ref().map(|c| &c.cache),
                })
        })?;
        // another thread may have compiled the same kernel meanwhile: either pipeline will do
        let _ = k.pipeline.set(pipeline);
        Ok(())
    }

    /// Records one dispatch: uniform `params`, its storage buffers in binding order (`inputs`, then
    /// `outputs`; each binding's access comes from the kernel's layout), and `invocations` spread over
    /// the grid.
    pub fn step(
        &self,
        key: KernelKey,
        label: &str,
        params: &[u8],
        inputs: &[BufRange],
        outputs: &[BufRange],
        invocations: u64,
    ) -> Result<Step> {
        let groups = invocations.div_ceil(WG as u64).max(1);
        let gx = groups.min(self.limits.max_compute_workgroups_per_dimension as u64);
        let gy = groups.div_ceil(gx);
        self.step_grid(
            key,
            label,
            params,
            inputs,
            outputs,
            [gx as u32, gy as u32, 1],
        )
    }

    /// Records one dispatch over an explicit grid of workgroups.
    pub fn step_grid(
        &self,
        key: KernelKey,
        label: &str,
        params: &[u8],
        inputs: &[BufRange],
        outputs: &[BufRange],
        groups: [u32; 3],
    ) -> Result<Step> {
        let k = self.kernel(key)?;
        assert_eq!(
            (inputs.len() + outputs.len()) as u32,
            k.bindings,
            "{label}: storage buffer count"
        );
        let max = self.limits.max_compute_workgroups_per_dimension;
        assert!(
            groups.iter().all(|&g| g <= max),
            "{label}: grid {groups:?} exceeds {max} per dimension"
        );
        self.scoped(&format!("bind {label}"), || {
            let mut p = params.to_vec();
            p.resize(params.len().div_ceil(16).max(1) * 16, 0);
            let uniform = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: p.len() as u64,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: true,
            });
            uniform
                .slice(..)
                .get_mapped_range_mut()
                .expect("fresh mapped buffer")
                .copy_from_slice(&p);
            uniform.unmap();
            let mut entries = vec![wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform.as_entire_binding(),
            }];
            for (i, r) in inputs.iter().chain(outputs).enumerate() {
                entries.push(wgpu::BindGroupEntry {
                    binding: 1 + i as u32,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: r.buffer,
                        offset: r.offset,
                        size: std::num::NonZeroU64::new(r.size),
                    }),
                });
            }
            let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &k.layout,
                entries: &entries,
            });
            Step {
                label: label.to_string(),
                kernel: k.clone(),
                bind,
                groups,
                _uniform: uniform,
            }
        })
    }

    /// Encodes steps into one compute pass and submits them as one command buffer.
    pub fn run(&self, steps: &[Step]) -> Result<wgpu::SubmissionIndex> {
        self.compile_steps(steps)?;
        self.scoped("submit", || self.submit_pass(steps, None))
    }

    /// One compute pass over `steps` (with timestamp writes where given), submitted; with
    /// `timestamps` the query is resolved into its buffer and copied out after the pass.
    fn submit_pass(
        &self,
        steps: &[Step],
        timestamps: Option<(&wgpu::QuerySet, &wgpu::Buffer, &wgpu::Buffer)>,
    ) -> wgpu::SubmissionIndex {
        let mut enc = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("ccvnorm frame"),
            });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("ccvnorm"),
                timestamp_writes: timestamps.map(|(qs, _, _)| wgpu::ComputePassTimestampWrites {
                    query_set: qs,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                }),
            });
            for s in steps {
                s.encode(&mut pass);
            }
        }
        if let Some((qs, resolve, read)) = timestamps {
            enc.resolve_query_set(qs, 0..2, resolve, 0);
            enc.copy_buffer_to_buffer(resolve, 0, read, 0, 16);
        }
        self.queue.submit([enc.finish()])
    }
}

impl Gpu {
    /// One timed run of `steps`, in seconds: [`Gpu::time_steps`] where the device has timestamp
    /// queries, else the wall clock around submit + wait.
    pub fn time_run(&self, steps: &[Step]) -> Result<f64> {
        if let Some(t) = self.time_steps(steps)? {
            return Ok(t);
        }
        let t0 = std::time::Instant::now();
        self.run(steps)?;
        self.wait()?;
        Ok(t0.elapsed().as_secs_f64())
    }

    /// The median of `reps` timed runs of `steps` ([`Gpu::time_run`]), in seconds, after one untimed
    /// run (the first dispatch of a pipeline compiles it).
    pub fn median_run(&self, steps: &[Step], reps: usize) -> Result<f64> {
        self.time_run(steps)?;
        let mut v = (0..reps.max(1))
            .map(|_| self.time_run(steps))
            .collect::<Result<Vec<_>>>()?;
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        Ok(v[v.len() / 2])
    }

    /// Runs `steps` in one compute pass and returns the device time between the pass's beginning and
    /// end timestamps, in seconds; `None` where the device has no timestamp queries (then time it on
    /// the wall clock around [`Gpu::run`] + [`Gpu::wait`]).
    pub fn time_steps(&self, steps: &[Step]) -> Result<Option<f64>> {
        if !self.timestamps {
            return Ok(None);
        }
        self.compile_steps(steps)?;
        let (qs, resolve, read) = self.scoped("timestamp query", || {
            let qs = self.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("pass time"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            });
            let resolve = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps"),
                size: 16,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let read = self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps read"),
                size: 16,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            (qs, resolve, read)
        })?;
        self.scoped("timed submit", || {
            self.submit_pass(steps, Some((&qs, &resolve, &read)))
        })?;
        let bytes = self.map_read_after(&read, 16, None)?;
        let t: &[u64] = bytemuck::cast_slice(&bytes);
        let ticks = t[1].saturating_sub(t[0]);
        Ok(Some(
            ticks as f64 * self.queue.get_timestamp_period() as f64 * 1e-9,
        ))
    }
}

/// One recorded dispatch.
pub struct Step {
    pub label: String,
    pub kernel: Arc<Kernel>,
    pub bind: wgpu::BindGroup,
    pub groups: [u32; 3],
    _uniform: wgpu::Buffer,
}

impl Step {
    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(self.kernel.pipeline());
        pass.set_bind_group(0, &self.bind, &[]);
        pass.dispatch_workgroups(self.groups[0], self.groups[1], self.groups[2]);
    }
}

/// A bound sub-range of a tensor: the binding starts at element `elem_off` of the tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    /// Byte offset of the binding (aligned).
    pub offset: u64,
    /// Byte size of the binding.
    pub size: u64,
    /// Element index (in the tensor's elements) of the tensor at the start of the binding.
    pub elem_off: u32,
}

/// A tensor: `bytes` bytes at offset `base` of a buffer, as the memory plan places it (aligned), or a
/// [`TRef::view`] into one.
#[derive(Clone, Copy, Debug)]
pub struct TRef<'a> {
    pub buf: &'a wgpu::Buffer,
    pub base: u64,
    pub bytes: u64,
    /// Bytes per element: 4 (f32) or 2 (f16 storage).
    pub elem: u64,
}

impl<'a> From<&'a wgpu::Buffer> for TRef<'a> {
    fn from(buf: &'a wgpu::Buffer) -> Self {
        TRef {
            buf,
            base: 0,
            bytes: buf.size(),
            elem: 4,
        }
    }
}

impl<'a> TRef<'a> {
    /// A whole buffer holding f16 elements.
    pub fn f16(buf: &'a wgpu::Buffer) -> Self {
        TRef {
            elem: 2,
            ..TRef::from(buf)
        }
    }
    /// The aligned window that covers elements `[lo, hi)` of the tensor.
    /// For a [`TRef::view`] with an unaligned base the window may start before the view; `elem_off`
    /// is then negative, as a wrapping u32 (the shaders subtract it with wrapping u32 arithmetic).
    pub fn window(&self, gpu: &Gpu, lo: u64, hi: u64) -> Window {
        let align = gpu.limits.min_storage_buffer_offset_alignment as u64;
        let e = self.elem;
        let start = (self.base + lo * e) / align * align;
        let end = (self.base + hi * e)
            .min(self.base + self.bytes)
            .max(start + 4);
        Window {
            offset: start,
            size: (end - start).div_ceil(4) * 4,
            elem_off: ((start as i64 - self.base as i64) / e as i64) as i32 as u32,
        }
    }
    /// Elements `[lo, lo + len)` as a tensor of their own. Its base need not be aligned, so bind it
    /// through [`TRef::window`] only (not `whole` / `first`).
    pub fn view(&self, lo: u64, len: u64) -> TRef<'a> {
        let e = self.elem;
        assert!((lo + len) * e <= self.bytes, "view out of the tensor");
        TRef {
            buf: self.buf,
            base: self.base + lo * e,
            bytes: len * e,
            elem: e,
        }
    }
    /// The binding of a window.
    pub fn bind(&self, w: Window) -> BufRange<'a> {
        BufRange {
            buffer: self.buf,
            offset: w.offset,
            size: w.size,
        }
    }
    /// The whole tensor (or its first `bytes`).
    pub fn whole(&self) -> BufRange<'a> {
        BufRange {
            buffer: self.buf,
            offset: self.base,
            size: self.bytes,
        }
    }
    pub fn first(&self, bytes: u64) -> BufRange<'a> {
        BufRange {
            buffer: self.buf,
            offset: self.base,
            size: bytes.min(self.bytes).div_ceil(4) * 4,
        }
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

/// A conv shape's (output channels, input channels, kernel taps).
pub trait ConvShape {
    fn conv_dims(&self) -> (u32, u32, u32);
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
        Self::pack(gpu, label, cout, cin, taps, weight, bias)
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
        assert!(ocb % 4 == 0 && ocb > 0, "{label}: ocb {ocb}");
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

/// Pads a bias vector to a multiple of `ocb` entries.
pub fn pad_bias(b: &[f32], ocb: usize) -> Vec<f32> {
    let mut v = b.to_vec();
    v.resize(b.len().div_ceil(ocb) * ocb, 0.0);
    v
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
            let b0 = if *name == "ccvnorm.wgsl" { 1 } else { 6 };
            let epis: Vec<(String, u32)> = (0..3)
                .map(|m| (source::CCV_EPILOGUE.to_string(), m))
                .chain((b0 == 6).then(|| (id.to_string(), 0)))
                .chain((b0 == 6).then(|| (source::CCV_HIER_EPILOGUE.to_string(), 1)))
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
                let hoisted = epi.contains("hoisted");
                let defs = [
                    ("CCV", epi),
                    ("CCVMODE", format!("{mode}")),
                    ("CCVON", format!("{}", epi_is_ccv as u32 + hoisted as u32)),
                    ("CCVB0", format!("{b0}")),
                    ("CCVB1", format!("{}", b0 + 1)),
                    ("OCB4", format!("{ocb4}")),
                    ("XB", format!("{xb}")),
                    ("S", format!("{st}")),
                    ("NL", format!("{}", (xb - 1) * st + 3)),
                    ("COST", format!("{}", xb % 2)),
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
                naga::valid::Validator::new(
                    naga::valid::ValidationFlags::all(),
                    naga::valid::Capabilities::SHADER_FLOAT16,
                )
                .validate(&module)
                .unwrap_or_else(|e| panic!("{name}: {e:?}"));
            }
        }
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

/// Splits `n` output slices into equal slabs (the last may be shorter) so that `fits(z0, nz)` holds
/// for every slab; `None` if even single slices do not fit.
pub fn slabs(n: u32, fits: impl Fn(u32, u32) -> bool) -> Option<Vec<(u32, u32)>> {
    for parts in 1..=n.max(1) {
        let nz = n.div_ceil(parts);
        let v: Vec<(u32, u32)> = (0..n)
            .step_by(nz as usize)
            .map(|z0| (z0, nz.min(n - z0)))
            .collect();
        if v.iter().all(|&(z0, k)| fits(z0, k)) {
            return Some(v);
        }
        if nz == 1 {
            break;
        }
    }
    None
}

/// The error for an op whose single slice does not fit one binding.
pub(crate) fn binding_error(gpu: &Gpu, label: &str, need: u64) -> crate::error::GpuError {
    crate::error::GpuError::TooLarge {
        what: format!("{label}: one slice"),
        needed_mib: need as f64 / 1048576.0,
        available_mib: gpu.max_binding as f64 / 1048576.0,
        detail: "max storage binding".into(),
    }
}

/// Bytes of a window of elements `[lo, hi)` of `elem` bytes each, including the slack of aligning its
/// start down.
pub(crate) fn window_bytes(gpu: &Gpu, lo: u64, hi: u64, elem: u64) -> u64 {
    let align = gpu.limits.min_storage_buffer_offset_alignment as u64;
    (hi - lo) * elem + align
}
