//! The per-frame API for a perception stack: load the weights once, then one call per frame. Frames of
//! one size reuse the plan, the pipelines and the buffers; `submit` returns at once so the caller can
//! prepare (and upload) the next frame while the device works on this one.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use super::fold::HostModel;
use super::graph::Op;
use super::graph::{Graph, Layout};
use super::plan::{DeviceWeights, MemoryPlan, Plan};
use super::weights::{self, ModelSpec, SafetensorsFile, StateDict, WeightSource};
use crate::error::{GpuError, ModelError};
use crate::gpu::Gpu;
use crate::kernels::{conv2d, conv3d, costconv, deconv3d};

/// One stereo frame: planar RGB in [0, 1] (`[3][h][w]`), and sparse disparity maps in pixels
/// (`[h][w]`, 0 = invalid) for the LiDAR variants.
pub struct Frame<'a> {
    pub width: u32,
    pub height: u32,
    pub left_rgb: &'a [f32],
    pub right_rgb: &'a [f32],
    pub left_sd: Option<&'a [f32]>,
    pub right_sd: Option<&'a [f32]>,
}

/// A frame's result: the disparity and its confidence, both `[h][w]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    /// Disparity in pixels (the soft-argmin, spec §6).
    pub disparity: Vec<f32>,
    /// Confidence in [0, 1]: the probability mass of the soft-argmin's own softmax within ±2 levels
    /// (one level = one pixel of disparity) of its mode, computed in the same pass.
    pub confidence: Vec<f32>,
}

/// A submitted frame; pass it to [`Engine::collect`] or [`Engine::collect_output`].
#[must_use]
pub struct Ticket {
    key: (u32, u32),
    slot: usize,
}

/// An intermediate tensor from a debug run, in PyTorch NCDHW order.
pub struct Dump {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

struct Slot {
    staging: wgpu::Buffer,
    busy: bool,
    submission: Option<wgpu::SubmissionIndex>,
}

struct Prepared {
    plan: Plan,
    slots: Vec<Slot>,
}

/// The smallest input side the network accepts.
pub const MIN_SIDE: u32 = 32;

/// How the activations of the cost-volume network (l19 to l37, the 3D tensors that hold almost all
/// of a frame's memory and traffic) are stored. Arithmetic is f32 either way; the 2D features, the
/// LiDAR maps and the disparity are always f32.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Storage {
    /// Exact to the f32 reference.
    #[default]
    F32,
    /// Half the activation memory and traffic; each stored activation is rounded to f16 (needs the
    /// adapter's SHADER_F16).
    F16,
}

impl Storage {
    pub fn name(self) -> &'static str {
        match self {
            Storage::F32 => "f32",
            Storage::F16 => "f16",
        }
    }

    /// `CCVNORM_STORAGE` (`f32` or `f16`), default f32.
    pub fn from_env() -> Result<Storage, GpuError> {
        match std::env::var("CCVNORM_STORAGE") {
            Ok(v) => v.parse(),
            Err(_) => Ok(Storage::F32),
        }
    }
}

/// `CCVNORM_TUNE` is set to anything but empty or `0`: tune on the first frame ([`Engine::tune`]).
pub fn tune_from_env() -> bool {
    std::env::var("CCVNORM_TUNE").is_ok_and(|v| !v.is_empty() && v != "0")
}

impl std::str::FromStr for Storage {
    type Err = GpuError;
    fn from_str(s: &str) -> Result<Storage, GpuError> {
        match s.trim().to_ascii_lowercase().as_str() {
            "f32" => Ok(Storage::F32),
            "f16" => Ok(Storage::F16),
            other => Err(GpuError::BadStorage(other.to_string())),
        }
    }
}

/// A loaded model on a device.
pub struct Engine {
    gpu: Arc<Gpu>,
    pub spec: ModelSpec,
    weights: DeviceWeights,
    plans: HashMap<(u32, u32), Prepared>,
    storage: Storage,
    /// Tune the row blocks on the first frame of each size ([`Engine::tune`]).
    auto_tune: bool,
    /// Frame sizes (and storage) already tuned, with what tuning found.
    tuned: HashMap<(u32, u32, Storage), Vec<TuneRow>>,
}

/// What [`Engine::tune`] measured for one layer shape: the default row block's time and the best
/// one's (device time where the device has timestamp queries, else wall clock; median of 3).
#[derive(Clone, Debug)]
pub struct TuneRow {
    /// The ops with this shape (`l20`, `l23+l26`...).
    pub layers: String,
    pub default_xb: u32,
    pub default_ms: f64,
    pub best_xb: u32,
    pub best_ms: f64,
    /// Every row block tried, with its time.
    pub tried: Vec<(u32, f64)>,
}

impl Engine {
    /// Loads, validates and uploads a safetensors file of the authors' state_dict names.
    pub fn from_file(gpu: Arc<Gpu>, path: &Path) -> Result<Engine, ModelError> {
        let src = SafetensorsFile::open(path)?;
        Self::from_source(gpu, &src)
    }

    pub fn from_source(gpu: Arc<Gpu>, src: &dyn WeightSource) -> Result<Engine, ModelError> {
        let sd = weights::load(src, 192)?;
        Ok(Self::new(gpu, &sd)?)
    }

    pub fn new(gpu: Arc<Gpu>, sd: &StateDict) -> Result<Engine, GpuError> {
        let host = HostModel::from_state_dict(sd);
        let spec = host.spec;
        let f = spec.f as u32;
        let mut c2d = Vec::new();
        let s1 = conv2d::Conv2dShape {
            n: 2,
            cin: spec.cin as u32,
            cout: f,
            hin: 1,
            win: 1,
            k: 5,
            stride: 2,
            pad: 2,
        };
        c2d.push(conv2d::upload(
            &gpu,
            "conv1",
            &s1,
            &host.conv1.weight,
            &host.conv1.bias,
        )?);
        let s3 = conv2d::Conv2dShape {
            cin: f,
            k: 3,
            stride: 1,
            pad: 1,
            ..s1
        };
        for (i, (a, b)) in host.blocks.iter().enumerate() {
            c2d.push(conv2d::upload(
                &gpu,
                &format!("block{i}.conv1"),
                &s3,
                &a.weight,
                &a.bias,
            )?);
            c2d.push(conv2d::upload(
                &gpu,
                &format!("block{i}.conv2"),
                &s3,
                &b.weight,
                &b.bias,
            )?);
        }
        c2d.push(conv2d::upload(
            &gpu,
            "conv2",
            &s3,
            &host.conv2.weight,
            &host.conv2.bias,
        )?);
        let mut c3d = Vec::new();
        let mut wino = Vec::new();
        for l in 19..=37u32 {
            let (ci, co) = spec.io(l);
            let fw = &host.l3d[(l - 19) as usize];
            let label = format!("l{l}");
            if ModelSpec::is_deconv(l) {
                let s = deconv3d::Deconv3dShape {
                    cin: ci as u32,
                    cout: co as u32,
                    din: 1,
                    hin: 1,
                    win: 1,
                };
                c3d.push(deconv3d::upload(&gpu, &label, &s, &fw.weight, &fw.bias)?);
                wino.push(None);
            } else {
                let s = conv3d::Conv3dShape {
                    cin: ci as u32,
                    cout: co as u32,
                    din: 1,
                    hin: 1,
                    win: 1,
                    stride: 1,
                    cost: None,
                };
                c3d.push(conv3d::Conv3dWeights::upload(
                    &gpu, &label, &s, &fw.weight, &fw.bias,
                )?);
                // (also for the stride-2 layers, which never use them: a few MiB at most)
                wino.push(if l == 19 || l == 21 {
                    None
                } else {
                    Some(crate::kernels::winograd::upload(
                        &gpu, &label, s.cout, s.cin, &fw.weight, &fw.bias,
                    )?)
                });
            }
        }
        let tables = host
            .ccv
            .iter()
            .map(|(l, t)| Ok((*l, gpu.upload(&format!("l{l}.tables"), t)?)))
            .collect::<Result<Vec<_>, GpuError>>()?;
        let hoisted = if host.ccv_mode() == Some(crate::kernels::ccvnorm::Mode::Hierarchical) {
            host.ccv
                .iter()
                .map(|(l, t)| {
                    let h = crate::kernels::ccvnorm::hoist_hier_tables(t);
                    Ok((*l, gpu.upload(&format!("l{l}.tables.hoisted"), &h)?))
                })
                .collect::<Result<Vec<_>, GpuError>>()?
        } else {
            vec![]
        };
        let cost = [19u32, 21].map(|l| {
            let fw = &host.l3d[(l - 19) as usize];
            costconv::CostWeights::upload(
                &gpu,
                &format!("l{l}"),
                spec.io(l).1 as u32,
                f,
                &fw.weight,
                &fw.bias,
            )
        });
        let [c19, c21] = cost;
        let cost = [c19?, c21?];
        let l37 = &host.l3d[37 - 19];
        let l37 = (
            gpu.upload("l37.weight", &l37.weight)?,
            gpu.upload("l37.bias", &l37.bias)?,
        );
        Ok(Engine {
            gpu,
            spec,
            weights: DeviceWeights {
                conv2d: c2d,
                conv3d: c3d,
                winograd: wino,
                cost,
                tables,
                hoisted,
                l37,
            },
            plans: HashMap::new(),
            storage: Storage::F32,
            auto_tune: false,
            tuned: HashMap::new(),
        })
    }

    /// With `on`, the first frame of each size first runs [`Engine::tune`] on itself.
    pub fn set_auto_tune(&mut self, on: bool) {
        self.auto_tune = on;
    }

    /// Frame sizes (with storage) this engine has tuned.
    pub fn tuned_sizes(&self) -> usize {
        self.tuned.len()
    }

    /// What tuning measured for frames of `h x w` at the current storage, if they were tuned.
    pub fn tune_report(&self, h: u32, w: u32) -> Option<&[TuneRow]> {
        self.tuned.get(&(h, w, self.storage)).map(|v| v.as_slice())
    }

    /// Tunes the register blocking of the 3D convs for this device: runs `f` once, then times every
    /// conv3d / transposed-conv layer shape of the frame's plan (on the frame's own activations) with
    /// the row blocks its kernel supports (a hill climb from the default: neighbours are tried while
    /// they are faster), keeps the fastest where it beats the default heuristic by more than 3%
    /// (noise), and records the choice on the device ([`Gpu::set_row_block`]), so every later
    /// plan of any engine on this device uses it. A stride-1 conv3d also tries its Winograd form
    /// ([`crate::kernels::winograd`], row block 0). The outputs are the same either way (each output's
    /// sum runs in the same order) except where the Winograd form is chosen, which rounds differently
    /// (well under the fixtures' 1e-3 px); only the time changes.
    pub fn tune(&mut self, f: &Frame) -> Result<Vec<TuneRow>, ModelError> {
        use crate::kernels::{Io, TuneKey};
        let key = (f.height, f.width, self.storage);
        self.tuned.insert(key, Vec::new()); // no recursion through the frame below
        self.infer(f)?;
        let gpu = self.gpu.clone();
        let prep = &self.plans[&(f.height, f.width)];
        let plan = &prep.plan;
        let buf = |t: usize| plan.tensor(t);
        let mut seen: Vec<(TuneKey, usize)> = Vec::new();
        let mut rows: Vec<TuneRow> = Vec::new();
        for op in &plan.graph.ops {
            let (l, input, out) = match op {
                Op::Conv3d { w, input, out, .. } | Op::Deconv3d { w, input, out, .. } => {
                    (*w, *input, *out)
                }
                _ => continue,
            };
            let ocb = self.weights.conv3d[(l - 19) as usize].ocb;
            let io = Io::of(&buf(input), &buf(out));
            let tk = match op {
                Op::Conv3d { s, .. } => conv3d::tune_key(s, ocb, io),
                Op::Deconv3d { s, .. } => deconv3d::tune_key(s, ocb, io),
                _ => unreachable!("matched above"),
            };
            let label = format!("l{l}");
            if let Some(&(_, i)) = seen.iter().find(|(k, _)| *k == tk) {
                rows[i].layers.push_str(&format!("+{label}"));
                continue;
            }
            let default_xb = tk.default_row_block();
            // hill climb from the default over the candidates (each compiles a pipeline, and the
            // small row blocks of the big layers take seconds): step to a neighbour while it is faster
            let cands = tk.candidates();
            let mut tried: Vec<(u32, f64)> = Vec::new();
            let time = |xb: u32, tried: &mut Vec<(u32, f64)>| -> Result<f64, ModelError> {
                if let Some(&(_, t)) = tried.iter().find(|(x, _)| *x == xb) {
                    return Ok(t);
                }
                gpu.set_row_block(tk, Some(xb));
                let steps = super::plan::record_op(&gpu, op, &buf, &self.weights)?;
                let t = gpu.median_run(&steps, 2)? * 1e3;
                tried.push((xb, t));
                Ok(t)
            };
            // the climb runs over the direct form's row blocks from its default; the Winograd form,
            // where the layer has one, is timed on its own
            let wino = cands.contains(&crate::kernels::winograd::FORM);
            let cands: Vec<u32> = cands
                .into_iter()
                .filter(|&x| x != crate::kernels::winograd::FORM)
                .collect();
            let direct_xb = tk.direct_row_block();
            let climb = |tried: &mut Vec<(u32, f64)>| -> Result<(), ModelError> {
                if wino {
                    time(crate::kernels::winograd::FORM, tried)?;
                }
                let mut at = cands.iter().position(|&x| x == direct_xb).unwrap_or(0);
                let mut t_at = time(cands[at], tried)?;
                for dir in [-1i64, 1] {
                    loop {
                        let next = at as i64 + dir;
                        if next < 0 || next >= cands.len() as i64 {
                            break;
                        }
                        let t = time(cands[next as usize], tried)?;
                        if t < t_at {
                            at = next as usize;
                            t_at = t;
                        } else {
                            break;
                        }
                    }
                }
                Ok(())
            };
            if let Err(e) = climb(&mut tried) {
                // leave this layer on its default, and the plans to be recorded again
                gpu.set_row_block(tk, None);
                self.plans.clear();
                return Err(e);
            }
            tried.sort_by_key(|t| t.0);
            let default_ms = tried
                .iter()
                .find(|(x, _)| *x == default_xb)
                .map_or(f64::INFINITY, |t| t.1);
            let (best_xb, best_ms) =
                tried
                    .iter()
                    .copied()
                    .fold((default_xb, default_ms), |b, t| {
                        if t.1 < 0.97 * b.1 {
                            t
                        } else {
                            b
                        }
                    });
            gpu.set_row_block(tk, (best_xb != default_xb).then_some(best_xb));
            seen.push((tk, rows.len()));
            rows.push(TuneRow {
                layers: label,
                default_xb,
                default_ms,
                best_xb,
                best_ms,
                tried,
            });
        }
        // later frames re-record with the tuned blocks
        self.plans.clear();
        self.tuned.insert(key, rows.clone());
        Ok(rows)
    }

    /// Selects the activation storage of the frames that follow (recorded plans are dropped). f16
    /// needs the adapter's SHADER_F16; without it this is an error naming the adapter.
    pub fn set_storage(&mut self, storage: Storage) -> Result<(), GpuError> {
        if storage == Storage::F16 && !self.gpu.shader_f16 {
            return Err(GpuError::Unsupported {
                adapter: self.gpu.info.name.clone(),
                feature: "SHADER_F16".into(),
                what: "f16 activation storage".into(),
            });
        }
        if storage != self.storage {
            self.plans.clear();
            self.storage = storage;
        }
        Ok(())
    }

    pub fn storage(&self) -> Storage {
        self.storage
    }

    /// Dispatches recorded for frames of `h x w` (after the first such frame), and the ops they came from.
    pub fn recorded(&self, h: u32, w: u32) -> Option<(usize, usize)> {
        self.plans
            .get(&(h, w))
            .map(|p| (p.plan.steps.len(), p.plan.graph.ops.len()))
    }

    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// Bytes the plan for an `h x w` frame allocates (without allocating anything), with arenas of at
    /// most `cap` bytes (the device's `max_buffer_size`).
    pub fn planned_peak_bytes(spec: &ModelSpec, h: u32, w: u32, cap: u64, storage: Storage) -> u64 {
        super::plan::production(spec, h, w, cap, storage == Storage::F16)
            .1
            .peak_bytes()
    }

    /// Multiply-accumulates of one `h x w` frame.
    pub fn macs(spec: &ModelSpec, h: u32, w: u32) -> u64 {
        super::plan::production(spec, h, w, u64::MAX, false)
            .0
            .macs()
    }

    fn check_frame(&self, f: &Frame) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Input(m));
        if f.width < MIN_SIDE || f.height < MIN_SIDE {
            return bad(format!(
                "frame is {}x{}; the network needs at least {MIN_SIDE}x{MIN_SIDE}",
                f.width, f.height
            ));
        }
        let n = f.width as usize * f.height as usize;
        for (name, v) in [("left_rgb", f.left_rgb), ("right_rgb", f.right_rgb)] {
            if v.len() != 3 * n {
                return bad(format!(
                    "{name} holds {} values, expected 3x{}x{}",
                    v.len(),
                    f.height,
                    f.width
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return bad(format!("{name} has a non-finite value at index {i}"));
            }
        }
        if self.spec.variant.uses_lidar() {
            for (name, v) in [("left_sd", f.left_sd), ("right_sd", f.right_sd)] {
                let Some(v) = v else {
                    return bad(format!(
                        "the {} model needs {name}",
                        self.spec.variant.name()
                    ));
                };
                if v.len() != n {
                    return bad(format!(
                        "{name} holds {} values, expected {}x{}",
                        v.len(),
                        f.height,
                        f.width
                    ));
                }
                if let Some(i) = v.iter().position(|x| !x.is_finite() || *x < 0.0) {
                    return bad(format!(
                        "{name} has an invalid disparity {} at pixel {i} (must be finite and >= 0)",
                        v[i]
                    ));
                }
            }
        }
        Ok(())
    }

    fn prepare(&mut self, h: u32, w: u32, reuse: bool) -> Result<&mut Prepared, GpuError> {
        let key = (h, w);
        if !reuse {
            self.plans.remove(&key);
        }
        if !self.plans.contains_key(&key) {
            // the debug plan keeps every output (l36 not in place, l37 not fused) to dump it
            let cap = self.gpu.limits.max_buffer_size;
            let half = self.storage == Storage::F16;
            let (graph, memory) = if reuse {
                super::plan::production(&self.spec, h, w, cap, half)
            } else {
                let g = Graph::build(&self.spec, h, w, false, false, half);
                let m = MemoryPlan::new(&g, false, cap);
                (g, m)
            };
            // refuse before allocating anything when the plan cannot fit
            let need = memory.peak_bytes();
            if let Some(avail) = self.gpu.memory_budget {
                if need > avail {
                    return Err(GpuError::TooLarge {
                        what: format!("a {w}x{h} frame"),
                        needed_mib: need as f64 / 1048576.0,
                        available_mib: avail as f64 / 1048576.0,
                        detail: format!(
                            "planned activation memory of the {} model; try a smaller crop",
                            self.spec.variant.name()
                        ),
                    });
                }
            }
            let plan = Plan::new(&self.gpu, graph, memory, &self.weights)?;
            let slots = (0..2)
                .map(|i| {
                    let staging = self.gpu.scoped("staging", || {
                        self.gpu.device.create_buffer(&wgpu::BufferDescriptor {
                            label: Some(&format!("disparity+confidence staging {i}")),
                            size: (2 * h as u64 * w as u64 * 4).div_ceil(16) * 16,
                            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                            mapped_at_creation: false,
                        })
                    })?;
                    Ok(Slot {
                        staging,
                        busy: false,
                        submission: None,
                    })
                })
                .collect::<Result<Vec<_>, GpuError>>()?;
            self.plans.insert(key, Prepared { plan, slots });
        }
        Ok(self.plans.get_mut(&key).unwrap())
    }

    /// Pads and uploads a frame: RGB replicated at the bottom/right edges, LiDAR padded with 0 (invalid).
    fn upload(&self, p: &Plan, f: &Frame) -> Result<(), GpuError> {
        let g = &p.graph;
        let (hp, wp, h, w) = (
            g.hp as usize,
            g.wp as usize,
            f.height as usize,
            f.width as usize,
        );
        let cin = self.spec.cin;
        let mut img = vec![0f32; 2 * cin * hp * wp];
        for (v, (rgb, sd)) in [(f.left_rgb, f.left_sd), (f.right_rgb, f.right_sd)]
            .into_iter()
            .enumerate()
        {
            for c in 0..cin {
                let plane = &mut img[(v * cin + c) * hp * wp..][..hp * wp];
                for y in 0..hp {
                    for x in 0..wp {
                        plane[y * wp + x] = if c < 3 {
                            rgb[(c * h + y.min(h - 1)) * w + x.min(w - 1)]
                        } else if y < h && x < w {
                            sd.map_or(0.0, |s| s[y * w + x])
                        } else {
                            0.0
                        };
                    }
                }
            }
        }
        self.gpu.write(
            p.tensor(g.img).buf,
            p.tensor(g.img).base,
            bytemuck::cast_slice(&img),
        )?;
        if self.spec.variant.uses_lidar() {
            let sd = &img[3 * hp * wp..4 * hp * wp];
            self.gpu.write(
                p.tensor(g.sd).buf,
                p.tensor(g.sd).base,
                bytemuck::cast_slice(sd),
            )?;
        }
        Ok(())
    }

    /// Uploads a frame and submits all its work in one submission; returns at once.
    pub fn submit(&mut self, f: &Frame) -> Result<Ticket, ModelError> {
        self.check_frame(f)?;
        let key = (f.height, f.width);
        if self.auto_tune && !self.tuned.contains_key(&(f.height, f.width, self.storage)) {
            let idle = self
                .plans
                .get(&key)
                .is_none_or(|p| p.slots.iter().all(|s| !s.busy));
            if idle {
                self.tune(f)?;
            }
        }
        self.prepare(f.height, f.width, true)?;
        let prep = &self.plans[&key];
        let slot = prep.slots.iter().position(|s| !s.busy).ok_or_else(|| {
            ModelError::Input(
                "two frames of this size are already in flight: collect one first".into(),
            )
        })?;
        self.upload(&prep.plan, f)?;
        let gpu = &self.gpu;
        let out = prep.plan.tensor(prep.plan.graph.disparity);
        let conf = prep.plan.tensor(prep.plan.graph.confidence);
        let bytes = f.height as u64 * f.width as u64 * 4;
        let idx = gpu.scoped("frame", || {
            let mut enc = gpu
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("frame"),
                });
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("ccvnorm"),
                    timestamp_writes: None,
                });
                for s in &prep.plan.steps {
                    s.encode(&mut pass);
                }
            }
            enc.copy_buffer_to_buffer(out.buf, out.base, &prep.slots[slot].staging, 0, bytes);
            enc.copy_buffer_to_buffer(conf.buf, conf.base, &prep.slots[slot].staging, bytes, bytes);
            gpu.queue.submit([enc.finish()])
        })?;
        let s = &mut self.plans.get_mut(&key).unwrap().slots[slot];
        s.busy = true;
        s.submission = Some(idx);
        Ok(Ticket { key, slot })
    }

    /// Waits for a submitted frame and returns its disparity (`[h][w]`, pixels).
    pub fn collect(&mut self, t: Ticket) -> Result<Vec<f32>, ModelError> {
        Ok(self.collect_output(t)?.disparity)
    }

    /// Waits for a submitted frame and returns its disparity with its confidence.
    pub fn collect_output(&mut self, t: Ticket) -> Result<Output, ModelError> {
        let prep = self.plans.get_mut(&t.key).expect("ticket of a known plan");
        let n = t.key.0 as usize * t.key.1 as usize;
        let slot = &mut prep.slots[t.slot];
        slot.busy = false;
        let bytes = self
            .gpu
            .map_read_after(&slot.staging, 2 * n * 4, slot.submission.take())?;
        let all: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes);
        Ok(Output {
            disparity: all[..n].to_vec(),
            confidence: all[n..2 * n].to_vec(),
        })
    }

    /// Runs one frame to completion.
    pub fn infer(&mut self, f: &Frame) -> Result<Vec<f32>, ModelError> {
        let t = self.submit(f)?;
        self.collect(t)
    }

    /// Runs one frame to completion and returns the disparity with its confidence.
    pub fn infer_output(&mut self, f: &Frame) -> Result<Output, ModelError> {
        let t = self.submit(f)?;
        self.collect_output(t)
    }

    /// Runs a frame op by op, waiting after each, and returns (op label, seconds, multiply-accumulates,
    /// bytes of the op's output). Wall-clock timing: for per-kernel benches and profiles.
    pub fn profile(&mut self, f: &Frame) -> Result<Vec<(String, f64, u64, u64)>, ModelError> {
        let _ = self.infer(f)?; // compiles every pipeline and plans the size
        let prep = &self.plans[&(f.height, f.width)];
        let p = &prep.plan;
        self.upload(p, f)?;
        self.gpu.wait()?;
        let mut out = Vec::new();
        for (op, r) in p.graph.ops.iter().zip(&p.op_steps) {
            let t = std::time::Instant::now();
            self.gpu.run(&p.steps[r.clone()])?;
            self.gpu.wait()?;
            let label = p.steps[r.start]
                .label
                .split('[')
                .next()
                .unwrap_or("")
                .to_string();
            let bytes = op.writes().iter().map(|&t| p.graph.tensors[t].bytes).sum();
            out.push((label, t.elapsed().as_secs_f64(), op.macs(), bytes));
        }
        Ok(out)
    }

    /// Runs a frame with a plan that keeps every tensor, and returns the disparity and every
    /// intermediate in PyTorch's NCDHW order (feature maps split into `feat_left` and `feat_right`).
    pub fn debug_run(&mut self, f: &Frame) -> Result<(Vec<f32>, Vec<Dump>), ModelError> {
        self.check_frame(f)?;
        let disp = {
            self.prepare(f.height, f.width, false)?;
            self.infer(f)?
        };
        let prep = &self.plans[&(f.height, f.width)];
        let p = &prep.plan;
        let mut dumps = Vec::new();
        for (t, info) in p.graph.tensors.iter().enumerate() {
            let data = if info.elem == 2 {
                self.gpu
                    .read_f16(p.tensor(t).buf, p.tensor(t).base, (info.bytes / 2) as usize)?
            } else {
                self.gpu
                    .read_f32(p.tensor(t).buf, p.tensor(t).base, (info.bytes / 4) as usize)?
            };
            match info.layout {
                Layout::Nchw { n, c, h, w } => {
                    if info.name == "feat" {
                        for (v, side) in ["feat_left", "feat_right"].iter().enumerate() {
                            dumps.push(Dump {
                                name: side.to_string(),
                                shape: vec![1, c, h, w],
                                data: data[v * c * h * w..(v + 1) * c * h * w].to_vec(),
                            });
                        }
                    } else {
                        dumps.push(Dump {
                            name: info.name.clone(),
                            shape: vec![n, c, h, w],
                            data,
                        });
                    }
                }
                Layout::Dchw { d, c, h, w } => {
                    let mut o = vec![0f32; data.len()];
                    for z in 0..d {
                        for ch in 0..c {
                            let src = &data[(z * c + ch) * h * w..][..h * w];
                            o[(ch * d + z) * h * w..][..h * w].copy_from_slice(src);
                        }
                    }
                    dumps.push(Dump {
                        name: info.name.clone(),
                        shape: vec![1, c, d, h, w],
                        data: o,
                    });
                }
                Layout::Raw => {}
            }
        }
        // the next normal frame gets a reusing plan again
        self.plans.remove(&(f.height, f.width));
        Ok((disp, dumps))
    }
}
