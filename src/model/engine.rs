//! The per-frame API for a perception stack: load the weights once, then one call per frame. Frames of
//! one size reuse the plan, the pipelines and the buffers; `submit` returns at once so the caller can
//! prepare (and upload) the next frame while the device works on this one.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use super::fold::HostModel;
use super::graph::{Graph, GraphOptions};
use super::plan::{DeviceWeights, MemoryPlan, Plan, StepProfile};
use super::weights::{self, ModelSpec, SafetensorsFile, StateDict, WeightSource};
use crate::error::{GpuError, ModelError};
use crate::gpu::Gpu;
use crate::kernels::{IntoKernels, Kernels};

mod frame;
mod tune;
mod upload;

use frame::dumps;
pub use frame::{Dump, Frame, MIN_SIDE};
pub use tune::{tune_from_env, TuneRow};

/// A frame's result: the disparity and its confidence, both `[h][w]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    /// Disparity in pixels (the soft-argmin, spec §6).
    pub disparity: Vec<f32>,
    /// Confidence in [0, 1]: the probability mass of the soft-argmin's own softmax within ±2 levels
    /// (one level = one pixel of disparity) of its mode, computed in the same pass.
    pub confidence: Vec<f32>,
}

/// A submitted frame; pass it to [`Engine::collect`] or [`Engine::collect_output`]. It owns what
/// collecting needs (the staging
/// buffer its disparity is copied into, and its submission), so nothing the engine does to its plans
/// in the meantime (tuning, a storage switch, a debug run) can take it away.
#[must_use]
pub struct Ticket {
    plan: PlanKey,
    height: u32,
    width: u32,
    staging: wgpu::Buffer,
    submission: wgpu::SubmissionIndex,
}

/// Plans are per frame size and activation storage.
type PlanKey = (u32, u32, Storage);

/// Frames of one plan in flight at a time: they share the plan's activation buffers (the queue runs
/// them in order), each with its own staging buffer.
const MAX_IN_FLIGHT: usize = 2;

struct Prepared {
    plan: Plan,
    /// Tickets of this plan not yet collected. A plan is only dropped while this is 0.
    in_flight: usize,
    /// To be dropped once idle (it was recorded before tuning, or for another storage); frames
    /// submitted meanwhile still run on it (tuning changes the time, not the numbers).
    stale: bool,
    /// Staging buffers returned by collected tickets, for the next frames.
    spare: Vec<wgpu::Buffer>,
}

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
    /// The kernel library (pipelines, tuned row blocks) of the device; derefs to the device.
    gpu: Arc<Kernels>,
    pub spec: ModelSpec,
    weights: DeviceWeights,
    plans: HashMap<PlanKey, Prepared>,
    storage: Storage,
    /// Tune the row blocks on the first frame of each size ([`Engine::tune`]).
    auto_tune: bool,
    /// Frame sizes (and storage) already tuned, with what tuning found.
    tuned: HashMap<(u32, u32, Storage), Vec<TuneRow>>,
}

/// One op of a frame as [`Engine::profile`] timed it.
#[derive(Clone, Debug)]
pub struct OpProfile {
    /// The op's label (`l22`, `conv2d.3`, `l21.prep`, ...).
    pub label: String,
    /// Wall-clock seconds of its dispatches, waited for.
    pub seconds: f64,
    /// Multiply-accumulates of the op as a dense computation (Winograd or cost-volume forms do fewer).
    pub macs: u64,
    /// Bytes of the op's output tensors.
    pub bytes: u64,
    /// Workgroups dispatched. It matters on CPU adapters: lavapipe pays a fixed cost per workgroup
    /// (about 2.3 µs measured on a 2.0 GHz Xeon), so an op of many small workgroups is slower than its
    /// bytes say.
    pub workgroups: u64,
}

impl Engine {
    /// Loads, validates and uploads a safetensors file of the authors' state_dict names.
    pub fn from_file(gpu: impl IntoKernels, path: &Path) -> Result<Engine, ModelError> {
        let src = SafetensorsFile::open(path)?;
        Self::from_source(gpu, &src)
    }

    pub fn from_source(
        gpu: impl IntoKernels,
        src: &dyn WeightSource,
    ) -> Result<Engine, ModelError> {
        let sd = weights::load(src, 192)?;
        Ok(Self::new(gpu, &sd)?)
    }

    /// An engine on a device (`Arc<Gpu>`: with a kernel library of its own) or on a kernel library
    /// shared with other engines (`Arc<Kernels>`: pipelines compiled once, tuning shared).
    pub fn new(gpu: impl IntoKernels, sd: &StateDict) -> Result<Engine, GpuError> {
        let gpu = gpu.into_kernels();
        let host = HostModel::from_state_dict(sd);
        let spec = host.spec;
        let weights = upload::device_weights(&gpu, &host)?;
        Ok(Engine {
            gpu,
            spec,
            weights,
            plans: HashMap::new(),
            storage: Storage::F32,
            auto_tune: false,
            tuned: HashMap::new(),
        })
    }

    /// Selects the activation storage of the frames that follow (the other storage's plans are dropped
    /// once idle). f16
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
            self.storage = storage;
            self.retire(|k| k.2 != storage);
        }
        Ok(())
    }

    pub fn storage(&self) -> Storage {
        self.storage
    }

    /// Dispatches recorded for frames of `h x w` (after the first such frame), and the ops they came from.
    pub fn recorded(&self, h: u32, w: u32) -> Option<(usize, usize)> {
        self.plans
            .get(&(h, w, self.storage))
            .map(|p| (p.plan.steps.len(), p.plan.graph.ops.len()))
    }

    /// Per op of the plan for `h x w` frames (after the first such frame): its label, the dispatches
    /// recorded for it and the bytes of the largest tensor it reads or writes.
    pub fn recorded_ops(&self, h: u32, w: u32) -> Option<Vec<(String, usize, u64)>> {
        let p = &self.plans.get(&(h, w, self.storage))?.plan;
        let ops = p.graph.ops.iter().zip(&p.op_steps).enumerate();
        Some(
            ops.map(|(i, (op, r))| {
                let label = p.op_label(i);
                let tensors = op.reads().into_iter().chain(op.writes());
                let largest = tensors.map(|t| p.graph.tensors[t].bytes).max();
                (label.to_string(), r.len(), largest.unwrap_or(0))
            })
            .collect(),
        )
    }

    pub fn gpu(&self) -> &Arc<Gpu> {
        self.gpu.gpu()
    }

    /// The kernel library: compiled pipelines and the row blocks tuned on this device.
    pub fn kernels(&self) -> &Arc<Kernels> {
        &self.gpu
    }

    /// Bytes the plan for an `h x w` frame allocates (without allocating anything), with arenas of at
    /// most `cap` bytes (the device's `max_buffer_size`).
    pub fn planned_peak_bytes(spec: &ModelSpec, h: u32, w: u32, cap: u64, storage: Storage) -> u64 {
        super::plan::production(spec, h, w, cap, storage == Storage::F16)
            .1
            .peak_bytes()
    }

    /// Bytes of the scratch buffer that an `h x w` plan allocates besides its activations on this
    /// device: the layers in the three-pass Winograd form share one (0 if none takes that form).
    pub fn planned_scratch_bytes(&self, h: u32, w: u32) -> Result<u64, GpuError> {
        let cap = self.gpu.limits.max_buffer_size;
        let (graph, _) =
            super::plan::production(&self.spec, h, w, cap, self.storage == Storage::F16);
        super::plan::scratch_need(&self.gpu, &graph, &self.weights)
    }

    /// Whether an `h x w` frame's production plan can be allocated: every buffer within the adapter's
    /// `max_buffer_size`, and activations and scratch within the device memory budget
    /// ([`crate::gpu::GpuOptions::memory_budget`], unchecked when unknown).
    pub fn fits(&self, h: u32, w: u32) -> Result<bool, GpuError> {
        let cap = self.gpu.limits.max_buffer_size;
        let (graph, memory) =
            super::plan::production(&self.spec, h, w, cap, self.storage == Storage::F16);
        if memory.buffers.iter().any(|&b| b > cap) {
            return Ok(false);
        }
        let Some(avail) = self.gpu.memory_budget else {
            return Ok(true);
        };
        Ok(self.need_bytes(&graph, &memory)? <= avail)
    }

    /// Device bytes a plan of `graph` laid out by `memory` allocates: its activations and the
    /// three-pass Winograd scratch (what `record` checks against the memory budget).
    fn need_bytes(&self, graph: &Graph, memory: &MemoryPlan) -> Result<u64, GpuError> {
        Ok(memory.peak_bytes() + super::plan::scratch_need(&self.gpu, graph, &self.weights)?)
    }

    /// Multiply-accumulates of one `h x w` frame.
    pub fn macs(spec: &ModelSpec, h: u32, w: u32) -> u64 {
        super::plan::production(spec, h, w, u64::MAX, false)
            .0
            .macs()
    }

    /// Drops the idle plans `which` selects; the ones with a frame in flight are marked stale and
    /// dropped when their last ticket is collected.
    fn retire(&mut self, which: impl Fn(&PlanKey) -> bool) {
        self.plans.retain(|k, p| {
            if which(k) {
                p.stale = true;
            }
            !p.stale || p.in_flight > 0
        });
    }

    /// The production plan for `h x w` frames at the current storage, recorded if there is none (or
    /// only a stale idle one).
    fn prepare(&mut self, h: u32, w: u32) -> Result<PlanKey, GpuError> {
        let key = (h, w, self.storage);
        if self
            .plans
            .get(&key)
            .is_some_and(|p| p.stale && p.in_flight == 0)
        {
            self.plans.remove(&key);
        }
        if !self.plans.contains_key(&key) {
            let plan = self.record(h, w, true)?;
            let prep = Prepared {
                plan,
                in_flight: 0,
                stale: false,
                spare: Vec::new(),
            };
            self.plans.insert(key, prep);
        }
        Ok(key)
    }

    /// Records a plan for `h x w` frames: the production plan (memory reused, l36 in place, l37
    /// fused with the soft-argmin) or the debug plan that keeps every output to dump it.
    fn record(&self, h: u32, w: u32, production: bool) -> Result<Plan, GpuError> {
        let cap = self.gpu.limits.max_buffer_size;
        let half = self.storage == Storage::F16;
        let (graph, memory) = if production {
            super::plan::production(&self.spec, h, w, cap, half)
        } else {
            let g = Graph::build(&self.spec, h, w, GraphOptions::debug(half));
            let m = MemoryPlan::new(&g, false, cap);
            (g, m)
        };
        // refuse before allocating anything when the plan cannot fit
        let need = self.need_bytes(&graph, &memory)?;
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
        Plan::new(&self.gpu, graph, memory, &self.weights)
    }

    /// Pads and uploads a frame: RGB replicated at the bottom/right edges, LiDAR padded with 0 (invalid).
    fn upload(&self, p: &Plan, f: &Frame) -> Result<(), GpuError> {
        frame::upload(&self.gpu, &self.spec, p, f)
    }

    fn check_frame(&self, f: &Frame) -> Result<(), ModelError> {
        frame::check(&self.spec, f)
    }

    /// Uploads a frame and submits all its work in one submission; returns at once.
    pub fn submit(&mut self, f: &Frame) -> Result<Ticket, ModelError> {
        self.check_frame(f)?;
        let (h, w) = (f.height, f.width);
        if self.auto_tune && !self.tuned.contains_key(&(h, w, self.storage)) {
            let idle = self
                .plans
                .get(&(h, w, self.storage))
                .is_none_or(|p| p.in_flight == 0);
            if idle {
                self.tune(f)?;
            }
        }
        let key = self.prepare(h, w)?;
        let prep = self.plans.get_mut(&key).expect("prepared above");
        if prep.in_flight >= MAX_IN_FLIGHT {
            return Err(ModelError::Input(
                "two frames of this size are already in flight: collect one first".into(),
            ));
        }
        let staging = match prep.spare.pop() {
            Some(b) => b,
            None => frame::staging(&self.gpu, h, w)?,
        };
        match frame::run(&self.gpu, &self.spec, &prep.plan, f, &staging) {
            Ok(submission) => {
                prep.in_flight += 1;
                Ok(Ticket {
                    plan: key,
                    height: h,
                    width: w,
                    staging,
                    submission,
                })
            }
            Err(e) => {
                prep.spare.push(staging);
                Err(e.into())
            }
        }
    }

    /// Waits for a submitted frame and returns its disparity (`[h][w]`, pixels).
    pub fn collect(&mut self, t: Ticket) -> Result<Vec<f32>, ModelError> {
        Ok(self.collect_output(t)?.disparity)
    }

    /// Waits for a submitted frame and returns its disparity with its confidence.
    pub fn collect_output(&mut self, t: Ticket) -> Result<Output, ModelError> {
        let n = t.height as usize * t.width as usize;
        let bytes = self
            .gpu
            .map_read_after(&t.staging, 2 * n * 4, Some(t.submission));
        // the ticket's plan is never dropped while the ticket is out; it is idle after its last one
        if let Some(p) = self.plans.get_mut(&t.plan) {
            p.in_flight = p.in_flight.saturating_sub(1);
            if p.stale && p.in_flight == 0 {
                self.plans.remove(&t.plan);
            } else if bytes.is_ok() {
                p.spare.push(t.staging);
            }
        }
        let all: Vec<f32> = bytemuck::pod_collect_to_vec(&bytes?);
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

    /// The production plan of `f`'s size with `f` uploaded and the device idle, ready for timing
    /// ([`Engine::profile`], [`Engine::profile_steps`]): one frame through `infer` first compiles
    /// every pipeline and plans the size. Returns the device beside it, borrowed alike.
    fn plan_to_time(&mut self, f: &Frame) -> Result<(&Plan, &Kernels), ModelError> {
        let _ = self.infer(f)?;
        let p = &self.plans[&(f.height, f.width, self.storage)].plan;
        self.upload(p, f)?;
        self.gpu.wait()?;
        Ok((p, &self.gpu))
    }

    /// Runs a frame op by op, waiting after each, and returns each op's [`OpProfile`]. Wall-clock
    /// timing: for per-kernel benches and profiles.
    pub fn profile(&mut self, f: &Frame) -> Result<Vec<OpProfile>, ModelError> {
        let (p, gpu) = self.plan_to_time(f)?;
        let secs = p.time_ops(gpu)?;
        let out = (p.graph.ops.iter().zip(secs).enumerate())
            .map(|(i, (op, s))| {
                let bytes = op.writes().iter().map(|&t| p.graph.tensors[t].bytes).sum();
                let groups = p.steps[p.op_steps[i].clone()]
                    .iter()
                    .map(|st| st.groups.iter().map(|&g| g as u64).product::<u64>())
                    .sum();
                OpProfile {
                    label: p.op_label(i).to_string(),
                    seconds: s,
                    macs: op.macs(),
                    bytes,
                    workgroups: groups,
                }
            })
            .collect();
        Ok(out)
    }

    /// Like [`Engine::profile`], but each op's dispatches timed one by one and grouped by kernel, so
    /// that a multi-pass op (the Winograd forms' transforms and products) shows each pass.
    pub fn profile_steps(&mut self, f: &Frame) -> Result<Vec<StepProfile>, ModelError> {
        let (p, gpu) = self.plan_to_time(f)?;
        Ok(p.time_steps(gpu)?)
    }

    /// Where a cold start goes: records the frame's plan afresh (pipelines created, nothing dispatched
    /// yet) and runs it op by op twice, waiting after each op. Returns (op label, seconds of the first
    /// pass, seconds of the second): the difference is what the driver does at a pipeline's first
    /// dispatch (lavapipe JIT-compiles there) plus first-touch costs of the buffers.
    pub fn profile_first_use(&mut self, f: &Frame) -> Result<Vec<(String, f64, f64)>, ModelError> {
        self.check_frame(f)?;
        let key = self.prepare(f.height, f.width)?;
        let p = &self.plans[&key].plan;
        self.upload(p, f)?;
        self.gpu.wait()?;
        let first = p.time_ops(&self.gpu)?;
        let second = p.time_ops(&self.gpu)?;
        let out = (first.into_iter().zip(second).enumerate())
            .map(|(i, (a, b))| (p.op_label(i).to_string(), a, b))
            .collect();
        Ok(out)
    }

    /// Runs a frame with a plan of its own that keeps every tensor, and returns the disparity and
    /// every intermediate in PyTorch's NCDHW order (feature maps split into `feat_left` and
    /// `feat_right`). Tuning is suspended here (it would re-record plans): a debug run never tunes,
    /// and the frame after it tunes as usual.
    pub fn debug_run(&mut self, f: &Frame) -> Result<(Vec<f32>, Vec<Dump>), ModelError> {
        self.check_frame(f)?;
        let (h, w) = (f.height, f.width);
        // the production plan of this size goes (once idle), so the two do not hold memory together;
        // the next frame records it again
        self.retire(|k| k.0 == h && k.1 == w);
        let p = &self.record(h, w, false)?;
        let staging = frame::staging(&self.gpu, h, w)?;
        let idx = frame::run(&self.gpu, &self.spec, p, f, &staging)?;
        let bytes = self
            .gpu
            .map_read_after(&staging, h as usize * w as usize * 4, Some(idx))?;
        let disp = bytemuck::pod_collect_to_vec(&bytes);
        let dumps = dumps(&self.gpu, p)?;
        Ok((disp, dumps))
    }
}
