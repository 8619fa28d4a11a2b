//! Memory planning by liveness and the recorded frame. Tensors whose lifetimes do not overlap share
//! memory: each gets an offset in one of a few arenas ("greedy by size for offset calculation",
//! arXiv 2001.03288: largest tensors first, each at the lowest offset that no live tensor occupies),
//! arenas capped at the device's largest buffer. Then every op becomes dispatches, recorded once and
//! replayed every frame in one submission.

mod record3d;

use super::graph::{Graph, GraphOptions, Op};
use crate::error::{GpuError, Result};
use crate::kernels::Kernels;
use crate::kernels::{ccvnorm, conv2d, conv3d, costconv, lidar, soft_argmin, Step, TRef};
use record3d::record_3d;
pub use record3d::scratch_need;

/// Offsets are aligned to this (a multiple of every adapter's storage offset alignment).
pub const ALIGN: u64 = 256;

/// Where each tensor lives (arena, byte offset), and the arena sizes.
#[derive(Clone, Debug)]
pub struct MemoryPlan {
    pub assign: Vec<(usize, u64)>,
    pub buffers: Vec<u64>,
}

impl MemoryPlan {
    pub fn peak_bytes(&self) -> u64 {
        self.buffers.iter().sum()
    }

    /// `reuse = false` gives every tensor its own buffer (debug dumps). `cap`: largest arena.
    pub fn new(g: &Graph, reuse: bool, cap: u64) -> MemoryPlan {
        let n = g.tensors.len();
        let (mut first, mut last) = (vec![usize::MAX; n], vec![0usize; n]);
        for (i, op) in g.ops.iter().enumerate() {
            for t in op.writes().into_iter().chain(op.reads()) {
                first[t] = first[t].min(i);
                last[t] = last[t].max(i);
            }
        }
        let size = |t: usize| g.tensors[t].bytes.div_ceil(ALIGN) * ALIGN;
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&t| (std::cmp::Reverse(size(t)), t));
        let mut assign = vec![(usize::MAX, 0u64); n];
        let mut buffers: Vec<u64> = Vec::new();
        // arena -> tensors placed in it; persistent tensors (inputs, outputs) get arenas of their own
        let mut users: Vec<Vec<usize>> = Vec::new();
        let mut shared: Vec<bool> = Vec::new();
        for t in order {
            let sz = size(t);
            let shareable = reuse && !g.tensors[t].persistent;
            let mut best: Option<(usize, u64)> = None;
            if shareable {
                for a in 0..buffers.len() {
                    if !shared[a] {
                        continue;
                    }
                    // occupied ranges of the tensors alive at the same time, by offset
                    let mut busy: Vec<(u64, u64)> = users[a]
                        .iter()
                        .filter(|&&u| !(last[u] < first[t] || last[t] < first[u]))
                        .map(|&u| (assign[u].1, assign[u].1 + size(u)))
                        .collect();
                    busy.sort();
                    let mut off = 0u64;
                    for (s0, s1) in busy {
                        if s0 >= off + sz {
                            break;
                        }
                        off = off.max(s1);
                    }
                    if off + sz <= cap {
                        let grow = (off + sz).saturating_sub(buffers[a]);
                        if best.is_none_or(|(b, o)| grow < (o + sz).saturating_sub(buffers[b])) {
                            best = Some((a, off));
                        }
                    }
                }
            }
            let (a, off) = best.unwrap_or_else(|| {
                buffers.push(0);
                users.push(vec![]);
                shared.push(shareable);
                (buffers.len() - 1, 0)
            });
            buffers[a] = buffers[a].max(off + sz);
            users[a].push(t);
            assign[t] = (a, off);
        }
        MemoryPlan { assign, buffers }
    }
}

/// The graph and memory plan a frame runs with: l36 in place, and l37 fused with the soft-argmin only
/// when that lowers the planned peak (the fused tail saves the cost volume's memory but, on lavapipe,
/// runs slower than the blocked transposed conv plus the reduction).
pub fn production(
    spec: &super::weights::ModelSpec,
    h: u32,
    w: u32,
    cap: u64,
    half: bool,
) -> (Graph, MemoryPlan) {
    let plain = Graph::build(spec, h, w, GraphOptions::production(false, half));
    let pm = MemoryPlan::new(&plain, true, cap);
    let fused = Graph::build(spec, h, w, GraphOptions::production(true, half));
    let fm = MemoryPlan::new(&fused, true, cap);
    if fm.peak_bytes() < pm.peak_bytes() {
        (fused, fm)
    } else {
        (plain, pm)
    }
}

/// Device-resident weights of a model.
pub struct DeviceWeights {
    pub conv2d: Vec<conv2d::Conv2dWeights>,
    /// In [`topology::LAYERS`] order.
    pub conv3d: Vec<conv3d::Conv3dWeights>,
    /// Indexed by layer - 19: the Winograd form's weights of the plain conv3d layers (None for the
    /// transposed convs and the cost-volume convs l19, l21).
    pub winograd: Vec<Option<crate::kernels::PackedConv>>,
    /// Indexed the same way: the F(4,3) weights of the three-pass form, for the stride-1 plain convs.
    pub winograd4: Vec<Option<crate::kernels::PackedConv>>,
    /// l19 and l21 packed for the factored cost-volume conv.
    pub cost: Vec<costconv::CostWeights>,
    pub tables: Vec<(u32, wgpu::Buffer)>,
    /// Hierarchical layers' tables re-laid out for the hoisted fused epilogue.
    pub hoisted: Vec<(u32, wgpu::Buffer)>,
    /// l37 weight `[cin][27]` and bias `[1]` unpacked, for the fused tail.
    pub l37: (wgpu::Buffer, wgpu::Buffer),
}

/// A graph with its buffers allocated and its dispatches recorded.
pub struct Plan {
    pub graph: Graph,
    pub memory: MemoryPlan,
    pub buffers: Vec<wgpu::Buffer>,
    pub steps: Vec<Step>,
    /// Index of the first step of each op, for per-op dumps and profiling.
    pub op_steps: Vec<std::ops::Range<usize>>,
    /// The scratch buffer that every layer in the three-pass Winograd form uses in turn (none if no
    /// layer takes that form): [`scratch_need`] bytes.
    pub scratch: Option<wgpu::Buffer>,
}

/// One kernel of one op as [`Plan::time_steps`] timed it: the dispatches of that op that run that
/// kernel (a Winograd op has three: its transforms and its products), summed.
#[derive(Clone, Debug, PartialEq)]
pub struct StepProfile {
    /// The op's label (`l22`, `conv2d.3`, ...), as in [`super::OpProfile`].
    pub op: String,
    /// The kernel's label (its `KernelKey` as text, e.g. `WinoGemm { ocb: 16, tb: 8, m: 4, wg: 64 }`).
    pub kernel: String,
    /// Wall-clock seconds of those dispatches, each waited for.
    pub seconds: f64,
    /// How many dispatches of the op ran the kernel (one per slab where the op is tiled).
    pub dispatches: usize,
}

impl Plan {
    /// The label of op `i` (its first step's label without the slab suffix `[..]`).
    pub fn op_label(&self, i: usize) -> &str {
        let label = &self.steps[self.op_steps[i].start].label;
        label.split('[').next().unwrap_or("")
    }

    /// Runs every op on its own, waiting after each, and returns the wall-clock seconds of each.
    pub fn time_ops(&self, gpu: &crate::gpu::Gpu) -> Result<Vec<f64>, GpuError> {
        let mut out = Vec::with_capacity(self.op_steps.len());
        for r in &self.op_steps {
            let t = std::time::Instant::now();
            gpu.run(&self.steps[r.clone()])?;
            gpu.wait()?;
            out.push(t.elapsed().as_secs_f64());
        }
        Ok(out)
    }

    /// Runs the plan once dispatch by dispatch, waiting after each, and returns for every op its
    /// steps grouped by kernel, in plan order. The waits add a little to each step; it is for seeing
    /// where an op's time goes (its passes).
    pub fn time_steps(&self, gpu: &crate::gpu::Gpu) -> Result<Vec<StepProfile>, GpuError> {
        let mut out: Vec<StepProfile> = Vec::new();
        for (i, r) in self.op_steps.iter().enumerate() {
            let first = out.len();
            for st in &self.steps[r.clone()] {
                let t = std::time::Instant::now();
                gpu.run(std::slice::from_ref(st))?;
                gpu.wait()?;
                let s = t.elapsed().as_secs_f64();
                match out[first..]
                    .iter_mut()
                    .find(|e| e.kernel == st.kernel.label)
                {
                    Some(e) => {
                        e.seconds += s;
                        e.dispatches += 1;
                    }
                    None => out.push(StepProfile {
                        op: self.op_label(i).to_string(),
                        kernel: st.kernel.label.clone(),
                        seconds: s,
                        dispatches: 1,
                    }),
                }
            }
        }
        Ok(out)
    }

    /// The buffer and byte offset of tensor `t`.
    pub fn tensor(&self, t: usize) -> TRef<'_> {
        let (a, base) = self.memory.assign[t];
        TRef {
            buf: &self.buffers[a],
            base,
            bytes: self.graph.tensors[t].bytes,
            elem: self.graph.tensors[t].elem,
        }
    }

    /// Allocates `memory` (from [`MemoryPlan::new`] over `graph`) and records every op.
    pub fn new(gpu: &Kernels, graph: Graph, memory: MemoryPlan, w: &DeviceWeights) -> Result<Plan> {
        for (i, &b) in memory.buffers.iter().enumerate() {
            if b > gpu.limits.max_buffer_size {
                let name = graph.tensors[memory.assign.iter().position(|&(a, _)| a == i).unwrap()]
                    .name
                    .clone();
                return Err(GpuError::BufferTooLarge {
                    name,
                    needed: b,
                    limit: gpu.limits.max_buffer_size,
                });
            }
        }
        let buffers = memory
            .buffers
            .iter()
            .enumerate()
            .map(|(i, &b)| gpu.storage(&format!("pool{i}"), b))
            .collect::<Result<Vec<_>>>()?;
        let buf = |t: usize| {
            let (a, base) = memory.assign[t];
            TRef {
                buf: &buffers[a],
                base,
                bytes: graph.tensors[t].bytes,
                elem: graph.tensors[t].elem,
            }
        };
        let need = scratch_need(gpu, &graph, w)?;
        let scratch = if need > 0 {
            Some(gpu.storage("winograd.scratch", need)?)
        } else {
            None
        };
        let mut steps = Vec::new();
        let mut op_steps = Vec::new();
        for op in &graph.ops {
            let start = steps.len();
            steps.extend(record_op(gpu, op, &buf, w, scratch.as_ref())?);
            op_steps.push(start..steps.len());
        }
        // the plan's pipelines (only those), compiled in parallel before the first submission
        gpu.compile_steps(&steps)?;
        Ok(Plan {
            graph,
            memory,
            buffers,
            steps,
            op_steps,
            scratch,
        })
    }
}

/// The tables of CCVNorm layer `layer`.
fn tables(w: &DeviceWeights, layer: u32) -> &wgpu::Buffer {
    &w.tables
        .iter()
        .find(|(l, _)| *l == layer)
        .expect("tables of a conditional layer")
        .1
}

/// A fused CCVNorm epilogue's conditioning map and tables.
fn fused<'b>(
    w: &'b DeviceWeights,
    buf: &dyn Fn(usize) -> TRef<'b>,
    c: crate::model::graph::CcvFuse,
) -> ccvnorm::Fused<'b> {
    ccvnorm::Fused {
        mode: c.mode,
        nw: c.nw,
        cond: buf(c.cond),
        tables: if c.mode == ccvnorm::Mode::Hierarchical {
            &w.hoisted
                .iter()
                .find(|(l, _)| *l == c.layer)
                .expect("hoisted tables of a hierarchical layer")
                .1
        } else {
            tables(w, c.layer)
        },
    }
}

/// Records one op's dispatches over the tensors `buf` places (a plan's, or any others of the same sizes).
/// `scratch`: the plan's scratch buffer ([`scratch_need`] bytes) for a layer in the three-pass
/// Winograd form; without it such a layer allocates its own.
pub(crate) fn record_op<'b>(
    gpu: &Kernels,
    op: &Op,
    buf: &dyn Fn(usize) -> TRef<'b>,
    w: &'b DeviceWeights,
    scratch: Option<&wgpu::Buffer>,
) -> Result<Vec<Step>> {
    let mut steps = Vec::new();
    match op {
        Op::Conv3d { .. } | Op::CostConv { .. } | Op::Deconv3d { .. } => {
            steps.extend(record_3d(gpu, op, buf, w, scratch)?);
        }
        Op::Conv2d {
            s,
            w: wi,
            input,
            residual,
            out,
            ep,
        } => {
            let label = format!("conv2d.{wi}");
            steps.extend(conv2d::record_in(
                gpu,
                &label,
                s,
                &w.conv2d[*wi],
                buf(*input),
                residual.map(buf),
                buf(*out),
                *ep,
                conv2d::Form::Auto,
                scratch,
            )?);
        }
        Op::CcvHierPrep {
            layer,
            c,
            dc,
            cells,
            nw,
            cond,
            out,
        } => {
            steps.push(ccvnorm::record_hier_prep(
                gpu,
                &format!("l{layer}.binsums"),
                *c,
                *dc,
                *cells,
                *nw,
                buf(*cond),
                tables(w, *layer),
                buf(*out),
            )?);
        }
        Op::Lidar {
            s,
            continuous,
            sd,
            out,
        } => {
            steps.push(lidar::record(
                gpu,
                &format!("cond.f{}", s.f),
                s,
                *continuous,
                buf(*sd),
                buf(*out),
            )?);
        }
        Op::DeconvSoftArgmin {
            s,
            input,
            state,
            out,
            conf,
        } => {
            steps.extend(soft_argmin::record_fused(
                gpu,
                "l37+soft_argmin",
                s,
                buf(*input),
                &w.l37.0,
                &w.l37.1,
                buf(*state),
                buf(*out),
                buf(*conf),
            )?);
        }
        Op::SoftArgmin {
            s,
            cost,
            state,
            out,
            conf,
        } => {
            steps.extend(soft_argmin::record(
                gpu,
                "soft_argmin",
                s,
                buf(*cost),
                buf(*state),
                buf(*out),
                buf(*conf),
            )?);
        }
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::{ModelSpec, Variant};

    /// No two tensors alive at the same op share bytes, for every variant and a few sizes and caps.
    #[test]
    fn live_tensors_never_overlap() {
        for v in [
            Variant::CategoricalHier,
            Variant::Categorical,
            Variant::Continuous,
            Variant::GcNet,
        ] {
            let spec = ModelSpec {
                variant: v,
                cin: if v == Variant::GcNet { 3 } else { 4 },
                f: 32,
                c1: 32,
                c2: 64,
                c3: 128,
                maxdisp: 192,
            };
            for (h, w, cap, fused, half) in [
                (64, 128, u64::MAX, true, false),
                (50, 90, 1 << 22, false, false),
                (352, 1216, 1 << 31, true, false),
                (64, 128, u64::MAX, true, true),
                (50, 90, 1 << 22, false, true),
            ] {
                let g = Graph::build(
                    &spec,
                    h,
                    w,
                    GraphOptions {
                        in_place: fused,
                        fused_tail: fused,
                        half,
                    },
                );
                let m = MemoryPlan::new(&g, true, cap);
                let n = g.tensors.len();
                let (mut first, mut last) = (vec![usize::MAX; n], vec![0; n]);
                for (i, op) in g.ops.iter().enumerate() {
                    for t in op.writes().into_iter().chain(op.reads()) {
                        first[t] = first[t].min(i);
                        last[t] = last[t].max(i);
                    }
                }
                for a in 0..n {
                    let (ba, oa) = m.assign[a];
                    assert!(oa + g.tensors[a].bytes <= m.buffers[ba]);
                    assert_eq!(oa % ALIGN, 0);
                    for b in a + 1..n {
                        let (bb, ob) = m.assign[b];
                        let live = !(last[a] < first[b] || last[b] < first[a]);
                        let bytes =
                            !(oa + g.tensors[a].bytes <= ob || ob + g.tensors[b].bytes <= oa);
                        assert!(
                            !(ba == bb && live && bytes),
                            "{v:?} {h}x{w}: {} and {} overlap",
                            g.tensors[a].name,
                            g.tensors[b].name
                        );
                    }
                }
                let largest = g
                    .tensors
                    .iter()
                    .map(|t| t.bytes.div_ceil(ALIGN) * ALIGN)
                    .max()
                    .unwrap();
                assert!(
                    m.buffers.iter().all(|&b| b <= cap.max(largest)),
                    "arena over the cap"
                );
                // sharing really happens: the plan is far below the sum of all tensors
                let total: u64 = g.tensors.iter().map(|t| t.bytes).sum();
                assert!(
                    cap < 1 << 30 || m.peak_bytes() * 4 < total * 3,
                    "{v:?} {h}x{w}: peak {} of {}",
                    m.peak_bytes(),
                    total
                );
            }
        }
    }
}
