//! Adapter selection, device set-up with the adapter's own limits, and error capture.

use std::sync::{Arc, Mutex};

use crate::error::{GpuError, Result};

/// Which kind of adapter to run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// A real GPU when one exists, otherwise a CPU adapter (lavapipe).
    #[default]
    Auto,
    /// A real GPU (discrete, integrated or virtual); an error if only a CPU adapter exists.
    Gpu,
    /// The CPU adapter (Mesa lavapipe).
    Cpu,
}

impl std::str::FromStr for DeviceChoice {
    type Err = GpuError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "auto" | "" => Ok(Self::Auto),
            "gpu" => Ok(Self::Gpu),
            "cpu" => Ok(Self::Cpu),
            other => Err(GpuError::BadDeviceChoice(other.to_string())),
        }
    }
}

impl DeviceChoice {
    /// The choice named by `CCVNORM_DEVICE` (auto, gpu, cpu), or `Auto` when unset.
    pub fn from_env() -> Result<Self> {
        match std::env::var("CCVNORM_DEVICE") {
            Ok(v) => v.parse(),
            Err(_) => Ok(Self::Auto),
        }
    }
}

/// Options for opening a device.
#[derive(Debug, Clone, Default)]
pub struct GpuOptions {
    pub choice: DeviceChoice,
    /// Cap on the storage-binding size the engine will use (bytes), below the adapter's own limit.
    /// Tests use it to force tiling; `CCVNORM_MAX_BINDING` sets it from the environment.
    pub max_binding_override: Option<u64>,
    /// Device memory the engine may plan for, in bytes. Default: `CCVNORM_MEMORY_LIMIT` (bytes, or
    /// with a K/M/G suffix), else for a CPU adapter the host's available memory, else unknown (a GPU's
    /// out-of-memory error is then caught when the plan allocates).
    pub memory_budget: Option<u64>,
}

/// An open device: the queue, the limits in force and the pipeline cache.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    /// Largest storage binding the engine uses, in bytes (a multiple of 4).
    pub max_binding: u64,
    /// Memory the engine may plan for (see [`GpuOptions::memory_budget`]).
    pub memory_budget: Option<u64>,
    /// Timestamp queries are enabled (the adapter has `TIMESTAMP_QUERY`): [`Gpu::time_steps`] then
    /// measures device time.
    pub timestamps: bool,
    /// The device has WGSL `f16` (SHADER_F16: 16-bit storage and arithmetic), which f16 activation
    /// storage needs.
    pub shader_f16: bool,
    /// The driver's pipeline cache, loaded from and saved to a file ([`super::PipelineCacheFile`]).
    pub(crate) pipeline_cache: Option<super::PipelineCacheFile>,
    lost: Arc<Mutex<Option<String>>>,
    uncaptured: Arc<Mutex<Vec<String>>>,
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    if std::env::var_os("WGPU_BACKEND").is_none() {
        desc.backends = wgpu::Backends::all();
    }
    wgpu::Instance::new(desc)
}

/// Every adapter the instance can see.
pub fn list_adapters() -> Vec<wgpu::Adapter> {
    pollster::block_on(instance().enumerate_adapters(wgpu::Backends::all()))
}

fn describe(adapters: &[wgpu::Adapter]) -> String {
    if adapters.is_empty() {
        return "none (is a Vulkan driver installed? for lavapipe set VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.json)".into();
    }
    adapters
        .iter()
        .map(|a| {
            let i = a.get_info();
            format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
        })
        .collect::<Vec<_>>()
        .join(", ")
}

fn pick(adapters: Vec<wgpu::Adapter>, choice: DeviceChoice) -> Result<wgpu::Adapter> {
    use wgpu::DeviceType as T;
    let rank = |t: T| match t {
        T::DiscreteGpu => 0,
        T::IntegratedGpu => 1,
        T::VirtualGpu => 2,
        T::Other => 3,
        T::Cpu => 4,
    };
    let present = describe(&adapters);
    let mut cands: Vec<wgpu::Adapter> = adapters
        .into_iter()
        .filter(|a| {
            let t = a.get_info().device_type;
            match choice {
                DeviceChoice::Auto => true,
                DeviceChoice::Gpu => t != T::Cpu,
                DeviceChoice::Cpu => t == T::Cpu,
            }
        })
        .collect();
    cands.sort_by_key(|a| rank(a.get_info().device_type));
    cands.into_iter().next().ok_or_else(|| GpuError::NoAdapter {
        wanted: match choice {
            DeviceChoice::Auto => "usable".into(),
            DeviceChoice::Gpu => "GPU (non-CPU)".into(),
            DeviceChoice::Cpu => "CPU (lavapipe)".into(),
        },
        present,
    })
}

/// "123", "64K", "512M", "2G" (binary units) as bytes.
pub fn parse_bytes(s: &str) -> Option<u64> {
    let s = s.trim();
    let (num, mul) = match s.chars().last()? {
        'k' | 'K' => (&s[..s.len() - 1], 1u64 << 10),
        'm' | 'M' => (&s[..s.len() - 1], 1 << 20),
        'g' | 'G' => (&s[..s.len() - 1], 1 << 30),
        _ => (s, 1),
    };
    num.trim().parse::<u64>().ok().map(|n| n * mul)
}

/// MemAvailable from /proc/meminfo (Linux), for CPU adapters whose memory is the host's.
fn host_available_memory() -> Option<u64> {
    let m = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = m.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

impl Gpu {
    /// Opens a device on the chosen adapter with the adapter's own limits.
    pub fn new(opts: &GpuOptions) -> Result<Arc<Gpu>> {
        let adapter = pick(list_adapters(), opts.choice)?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let shader_f16 = adapter.features().contains(wgpu::Features::SHADER_F16);
        let mut features = wgpu::Features::empty();
        if timestamps {
            features |= wgpu::Features::TIMESTAMP_QUERY;
        }
        if shader_f16 {
            features |= wgpu::Features::SHADER_F16;
        }
        let cache_file = super::PipelineCacheFile::path(&info);
        if cache_file.is_some() && adapter.features().contains(wgpu::Features::PIPELINE_CACHE) {
            features |= wgpu::Features::PIPELINE_CACHE;
        }
        let desc = wgpu::DeviceDescriptor {
            label: Some("ccvnorm"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) =
            pollster::block_on(adapter.request_device(&desc)).map_err(|source| {
                GpuError::RequestDevice {
                    adapter: info.name.clone(),
                    source,
                }
            })?;
        let lost = Arc::new(Mutex::new(None));
        let lost2 = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            *lost2.lock().unwrap() = Some(format!("{reason:?}: {msg}"));
        });
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let unc2 = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            unc2.lock().unwrap().push(e.to_string());
        }));
        let env_cap = std::env::var("CCVNORM_MAX_BINDING")
            .ok()
            .and_then(|v| v.parse::<u64>().ok());
        let adapter_cap = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size);
        let cap = [Some(adapter_cap), opts.max_binding_override, env_cap]
            .into_iter()
            .flatten()
            .min()
            .unwrap();
        let memory_budget = opts
            .memory_budget
            .or_else(|| {
                std::env::var("CCVNORM_MEMORY_LIMIT")
                    .ok()
                    .and_then(|v| parse_bytes(&v))
            })
            .or_else(|| {
                (info.device_type == wgpu::DeviceType::Cpu)
                    .then(host_available_memory)
                    .flatten()
            });
        let pipeline_cache = cache_file
            .filter(|_| features.contains(wgpu::Features::PIPELINE_CACHE))
            .map(|path| super::PipelineCacheFile::open(&device, path));
        Ok(Arc::new(Gpu {
            pipeline_cache,
            device,
            queue,
            info,
            limits,
            memory_budget,
            max_binding: (cap / 256).max(1) * 256,
            timestamps,
            shader_f16,
            lost,
            uncaptured,
        }))
    }

    /// True for a CPU adapter such as lavapipe.
    pub fn is_cpu(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    /// Runs `f` inside validation and out-of-memory error scopes and turns any error into a `GpuError`.
    pub fn scoped<T>(&self, context: &str, f: impl FnOnce() -> T) -> Result<T> {
        self.check_lost()?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let v = pollster::block_on(val.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = o {
            return Err(GpuError::OutOfMemory {
                context: context.into(),
                message: e.to_string(),
            });
        }
        if let Some(e) = v {
            return Err(GpuError::Validation {
                context: context.into(),
                message: e.to_string(),
            });
        }
        self.check_lost()?;
        Ok(out)
    }

    /// Fails if the device was lost or an error escaped every scope.
    pub fn check_lost(&self) -> Result<()> {
        if let Some(m) = self.lost.lock().unwrap().clone() {
            return Err(GpuError::DeviceLost(m));
        }
        let mut u = self.uncaptured.lock().unwrap();
        if !u.is_empty() {
            let m = u.join("; ");
            u.clear();
            return Err(GpuError::Validation {
                context: "uncaptured".into(),
                message: m,
            });
        }
        Ok(())
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::DeviceLost(e.to_string()))?;
        self.check_lost()
    }

    /// Blocks until submission `idx` (and everything before it) is done.
    pub fn wait_for(&self, idx: wgpu::SubmissionIndex) -> Result<()> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: Some(idx),
                timeout: None,
            })
            .map_err(|e| GpuError::DeviceLost(e.to_string()))?;
        self.check_lost()
    }

    /// One line describing the adapter.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}, driver {} {})",
            self.info.name,
            self.info.device_type,
            self.info.backend,
            self.info.driver,
            self.info.driver_info
        )
    }
}
