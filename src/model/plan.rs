//! Memory planning by liveness and the recorded frame: every tensor gets a buffer (shared by tensors
//! whose lifetimes do not overlap, "greedy by size" as in arXiv 2001.03288), then every op becomes
//! dispatches recorded once and replayed every frame in one submission.

use super::graph::{Graph, Op};
use crate::error::{GpuError, Result};
use crate::gpu::Gpu;
use crate::kernels::{ccvnorm, conv2d, conv3d, deconv3d, lidar, soft_argmin, Step};

/// Which buffer each tensor lives in, and the buffer sizes.
#[derive(Clone, Debug)]
pub struct MemoryPlan {
    pub assign: Vec<usize>,
    pub buffers: Vec<u64>,
}

impl MemoryPlan {
    pub fn peak_bytes(&self) -> u64 {
        self.buffers.iter().sum()
    }

    /// `reuse = false` gives every tensor its own buffer (debug dumps).
    pub fn new(g: &Graph, reuse: bool) -> MemoryPlan {
        let n = g.tensors.len();
        let (mut first, mut last) = (vec![usize::MAX; n], vec![0usize; n]);
        for (i, op) in g.ops.iter().enumerate() {
            for t in op.writes().into_iter().chain(op.reads()) {
                first[t] = first[t].min(i);
                last[t] = last[t].max(i);
            }
        }
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by_key(|&t| std::cmp::Reverse(g.tensors[t].bytes));
        let mut assign = vec![usize::MAX; n];
        let mut buffers: Vec<u64> = Vec::new();
        let mut users: Vec<Vec<usize>> = Vec::new();
        for t in order {
            let info = &g.tensors[t];
            let shareable = reuse && !info.persistent;
            let overlaps = |u: &usize| !(last[*u] < first[t] || last[t] < first[*u]);
            let pick = if shareable {
                // the smallest free buffer that is large enough (tensors come largest first)
                (0..buffers.len())
                    .filter(|&b| buffers[b] >= info.bytes && !users[b].iter().any(overlaps))
                    .filter(|&b| users[b].iter().all(|&u| !g.tensors[u].persistent))
                    .min_by_key(|&b| buffers[b])
            } else {
                None
            };
            let b = pick.unwrap_or_else(|| {
                buffers.push(info.bytes);
                users.push(vec![]);
                buffers.len() - 1
            });
            users[b].push(t);
            assign[t] = b;
        }
        MemoryPlan { assign, buffers }
    }
}

/// Device-resident weights of a model.
pub struct DeviceWeights {
    pub conv2d: Vec<conv2d::Conv2dWeights>,
    /// Indexed by layer - 19.
    pub conv3d: Vec<conv3d::Conv3dWeights>,
    pub tables: Vec<(u32, wgpu::Buffer)>,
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
}

impl Plan {
    pub fn buffer(&self, t: usize) -> &wgpu::Buffer {
        &self.buffers[self.memory.assign[t]]
    }

    pub fn new(gpu: &Gpu, graph: Graph, w: &DeviceWeights, reuse: bool) -> Result<Plan> {
        let memory = MemoryPlan::new(&graph, reuse);
        for (i, &b) in memory.buffers.iter().enumerate() {
            if b > gpu.limits.max_buffer_size {
                let name = graph.tensors[memory.assign.iter().position(|&a| a == i).unwrap()]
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
        let buf = |t: usize| &buffers[memory.assign[t]];
        let mut steps = Vec::new();
        let mut op_steps = Vec::new();
        for op in &graph.ops {
            let start = steps.len();
            match op {
                Op::Conv2d {
                    s,
                    w: wi,
                    input,
                    residual,
                    out,
                    ep,
                } => {
                    let label = format!("conv2d.{wi}");
                    steps.push(conv2d::record(
                        gpu,
                        &label,
                        s,
                        &w.conv2d[*wi],
                        buf(*input),
                        residual.map(buf),
                        buf(*out),
                        *ep,
                    )?);
                }
                Op::Conv3d {
                    s,
                    w: l,
                    input,
                    skip,
                    out,
                    relu,
                } => {
                    let label = format!("l{l}");
                    steps.extend(conv3d::record(
                        gpu,
                        &label,
                        s,
                        &w.conv3d[(*l - 19) as usize],
                        buf(*input),
                        skip.map(buf),
                        buf(*out),
                        *relu,
                    )?);
                }
                Op::Deconv3d {
                    s,
                    w: l,
                    input,
                    skip,
                    out,
                    relu,
                } => {
                    let label = format!("l{l}");
                    steps.extend(deconv3d::record(
                        gpu,
                        &label,
                        s,
                        &w.conv3d[(*l - 19) as usize],
                        buf(*input),
                        skip.map(buf),
                        buf(*out),
                        *relu,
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
                Op::Ccv {
                    mode,
                    s,
                    layer,
                    cond,
                    skip,
                    x,
                    relu,
                } => {
                    let tab = &w
                        .tables
                        .iter()
                        .find(|(l, _)| l == layer)
                        .expect("tables of a conditional layer")
                        .1;
                    steps.extend(ccvnorm::record(
                        gpu,
                        &format!("l{layer}.ccvnorm"),
                        *mode,
                        s,
                        buf(*cond),
                        tab,
                        skip.map(buf),
                        buf(*x),
                        *relu,
                    )?);
                }
                Op::DeconvSoftArgmin {
                    s,
                    input,
                    state,
                    out,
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
                    )?);
                }
                Op::SoftArgmin {
                    s,
                    cost,
                    state,
                    out,
                } => {
                    steps.extend(soft_argmin::record(
                        gpu,
                        "soft_argmin",
                        s,
                        buf(*cost),
                        buf(*state),
                        buf(*out),
                    )?);
                }
            }
            op_steps.push(start..steps.len());
        }
        Ok(Plan {
            graph,
            memory,
            buffers,
            steps,
            op_steps,
        })
    }
}
