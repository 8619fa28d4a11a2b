//! Generic dispatch: pipelines with explicit bind-group layouts (compiled in parallel, through a
//! pipeline cache persisted in a file), one recorded dispatch
//! ([`Step`]), submission of a list of steps as one compute pass, and timing it (timestamp queries
//! where the device has them, else the wall clock). Nothing here knows which kernels exist; the
//! kernel library (`kernels/`) builds on it.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use super::{BufRange, Gpu};
use crate::error::Result;

/// A pipeline with its explicit bind-group layout. The layout exists at once (steps bind against
/// it); the pipeline is compiled later ([`Gpu::compile`]: the pipelines of a whole plan at once, on
/// several threads), or at the latest when a step using it is first submitted.
pub struct Kernel {
    pub label: String,
    /// The WGSL text (substitutions applied) and its entry point.
    source: String,
    entry: String,
    pipeline: OnceLock<wgpu::ComputePipeline>,
    pub layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    /// Storage bindings after the uniform.
    bindings: u32,
    /// Whether naga guards the shader's loops ([`Gpu::prepare`]).
    loop_guard: bool,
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

/// `CCVNORM_LOOP_GUARD=1`: every kernel keeps naga's loop guard (for a driver that misbehaves without
/// it, and for measuring what leaving it out buys).
fn loop_guard_everywhere() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("CCVNORM_LOOP_GUARD").is_some_and(|v| v == "1"))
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
    /// A kernel for `source` (WGSL) with entry point `entry` and an explicit layout: binding 0 is a
    /// uniform, then one buffer per character of `access` (`r` read-only storage, `w` read-write
    /// storage, `u` uniform).
    /// The layouts are made here; the pipeline is compiled by [`Gpu::compile`].
    pub fn prepare(
        &self,
        label: &str,
        source: String,
        entry: &str,
        access: &str,
        loop_guard: bool,
    ) -> Result<Arc<Kernel>> {
        self.scoped(&format!("layout {label}"), || {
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
            for i in 0..access.len() as u32 {
                entries.push(wgpu::BindGroupLayoutEntry {
                    binding: 1 + i,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: match access.as_bytes()[i as usize] {
                            b'u' => wgpu::BufferBindingType::Uniform,
                            a => wgpu::BufferBindingType::Storage {
                                read_only: a == b'r',
                            },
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
                    label: Some(label),
                    entries: &entries,
                });
            let pl = self
                .device
                .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                    label: Some(label),
                    bind_group_layouts: &[Some(&layout)],
                    immediate_size: 0,
                });
            Arc::new(Kernel {
                label: label.to_string(),
                source,
                entry: entry.to_string(),
                pipeline: OnceLock::new(),
                layout,
                pipeline_layout: pl,
                bindings: access.len() as u32,
                loop_guard,
            })
        })
    }

    /// Compiles the pipelines of `kernels` that are not compiled yet, each once, spread over the
    /// machine's cores (shader compilation is most of a cold first frame: every variant is unrolled
    /// WGSL that the driver compiles on its own), through the device's pipeline cache where it has
    /// one ([`PipelineCacheFile`]). Errors name the kernel.
    pub fn compile<'k>(&self, kernels: impl IntoIterator<Item = &'k Arc<Kernel>>) -> Result<()> {
        let mut todo: Vec<&Arc<Kernel>> = Vec::new();
        for k in kernels {
            if !k.compiled() && !todo.iter().any(|t| Arc::ptr_eq(t, k)) {
                todo.push(k);
            }
        }
        if todo.is_empty() {
            return Ok(());
        }
        let threads = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(todo.len());
        let next = AtomicUsize::new(0);
        let results: Vec<Result<()>> = std::thread::scope(|sc| {
            let workers: Vec<_> = (0..threads)
                .map(|_| {
                    sc.spawn(|| -> Result<()> {
                        loop {
                            let i = next.fetch_add(1, Ordering::Relaxed);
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
        if let Some(c) = &self.pipeline_cache {
            c.save();
        }
        Ok(())
    }

    /// The pipelines of `steps`, compiled ([`Gpu::compile`]).
    pub fn compile_steps(&self, steps: &[Step]) -> Result<()> {
        self.compile(steps.iter().map(|s| &s.kernel))
    }

    fn compile_one(&self, k: &Kernel) -> Result<()> {
        let label = &k.label;
        let pipeline = self.scoped(&format!("compile {label}"), || {
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(k.source.as_str().into()),
            };
            // wgpu's bounds checks stay as it decides. naga's loop guard (a 64-bit iteration
            // counter and a branch in every loop, so that a driver may not treat an infinite loop as
            // unreachable) is left out where the kernel asks (`loop_guard` false: the Winograd
            // passes): without it lavapipe ran l20 at 128x256 in 830-855 ms instead of 990, l22 and
            // l23 5-10% faster (`examples/profile`, authors' widths); in the direct convs and the
            // transposed convs it bought nothing and doubled their JIT time at the first dispatch.
            let mut checks = wgpu::ShaderRuntimeChecks::checked();
            checks.force_loop_bounding = k.loop_guard || loop_guard_everywhere();
            // SAFETY: the shaders are the engine's own (shaders/*.wgsl with the variant's constants
            // substituted), never user input, and every loop in them ends: each `for` counts to a
            // bound taken from its constants or from the dispatch's parameters (channel counts, tile
            // counts, sizes), and each `while` clears one bit of a 32-bit word per iteration.
            let module = unsafe { self.device.create_shader_module_trusted(desc, checks) };
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(label),
                    layout: Some(&k.pipeline_layout),
                    module: &module,
                    entry_point: Some(&k.entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &[],
                        zero_initialize_workgroup_memory: false,
                    },
                    cache: self.pipeline_cache.as_ref().map(|c| &c.cache),
                })
        })?;
        // another thread may have compiled the same kernel meanwhile: either pipeline will do
        let _ = k.pipeline.set(pipeline);
        Ok(())
    }

    /// The grid of workgroups of `wg` invocations that covers `invocations`, spread over x and y to
    /// stay under the per-dimension limit.
    pub fn grid(&self, invocations: u64, wg: u32) -> [u32; 3] {
        let groups = invocations.div_ceil(wg as u64).max(1);
        let gx = groups.min(self.limits.max_compute_workgroups_per_dimension as u64);
        let gy = groups.div_ceil(gx);
        [gx as u32, gy as u32, 1]
    }

    /// Binds one dispatch of kernel `k` over an explicit grid of workgroups: the uniform `params`
    /// (padded to 16 bytes) and its storage buffers in binding order (`inputs`, then `outputs`).
    pub fn bind(
        &self,
        k: &Arc<Kernel>,
        label: &str,
        params: &[u8],
        inputs: &[BufRange],
        outputs: &[BufRange],
        groups: [u32; 3],
    ) -> Result<Step> {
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
#[derive(Clone)]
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
