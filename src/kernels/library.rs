//! The kernel library of one device: the pipeline of every kernel variant compiled once and cached,
//! and the row blocks tuned on the device. The engine holds one (`Engine::kernels`);
//! every kernel's `record` takes it. It derefs to the [`Gpu`] it was made for, which knows nothing of
//! kernels (`gpu/` is below `kernels/`).

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::{KernelKey, TuneKey, WG};
use crate::error::Result;
use crate::gpu::{BufRange, Gpu, Kernel, Step};

pub struct Kernels {
    gpu: Arc<Gpu>,
    cache: Mutex<HashMap<KernelKey, Arc<Kernel>>>,
    /// Row blocks chosen per layer (empty: every layer takes the default heuristic).
    pub(super) tuning: Mutex<HashMap<TuneKey, u32>>,
    /// Whether the 2D tower's wide 3x3 convs take the F(4x4, 3x3) Winograd form
    /// ([`super::conv2d::Form::Auto`]); off unless `CCVNORM_WINOGRAD_2D=1`.
    winograd_2d: std::sync::atomic::AtomicBool,
}

impl std::ops::Deref for Kernels {
    type Target = Gpu;
    fn deref(&self) -> &Gpu {
        &self.gpu
    }
}

/// What an engine can be made on: a device (a fresh kernel library is made for it) or a library
/// shared with other engines (its pipelines and tuned row blocks with them).
pub trait IntoKernels {
    fn into_kernels(self) -> Arc<Kernels>;
}

impl IntoKernels for Arc<Gpu> {
    fn into_kernels(self) -> Arc<Kernels> {
        Kernels::new(self)
    }
}

impl IntoKernels for Arc<Kernels> {
    fn into_kernels(self) -> Arc<Kernels> {
        self
    }
}

impl Kernels {
    /// An empty library (no pipeline compiled, nothing tuned) for `gpu`.
    pub fn new(gpu: Arc<Gpu>) -> Arc<Kernels> {
        Arc::new(Kernels {
            gpu,
            cache: Mutex::new(HashMap::new()),
            tuning: Mutex::new(HashMap::new()),
            winograd_2d: std::sync::atomic::AtomicBool::new(
                std::env::var("CCVNORM_WINOGRAD_2D").is_ok_and(|v| v == "1"),
            ),
        })
    }

    /// Whether plans recorded from now on run the 2D tower's wide 3x3 convs in the F(4x4, 3x3)
    /// Winograd form (1.7x faster per conv on lavapipe, but about 6x the rounding of the direct conv:
    /// README.md, "Winograd"). Off by default; `CCVNORM_WINOGRAD_2D=1` turns it on.
    pub fn winograd_2d(&self) -> bool {
        self.winograd_2d.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Sets [`Self::winograd_2d`] for plans recorded afterwards (recorded plans keep their form).
    pub fn set_winograd_2d(&self, on: bool) {
        self.winograd_2d
            .store(on, std::sync::atomic::Ordering::Relaxed)
    }

    pub fn gpu(&self) -> &Arc<Gpu> {
        &self.gpu
    }

    /// The cached kernel for `key` (its layouts; the pipeline is compiled by [`Gpu::compile`]).
    pub fn kernel(&self, key: KernelKey) -> Result<Arc<Kernel>> {
        if let Some(k) = self.cache.lock().unwrap().get(&key) {
            return Ok(k.clone());
        }
        let def = key.def();
        let label = format!("{key:?}");
        let k = self
            .gpu
            .prepare(&label, key.wgsl(), def.entry, &def.access, key.loop_guard())?;
        let mut cache = self.cache.lock().unwrap();
        Ok(cache.entry(key).or_insert(k).clone())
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
        let groups = self.gpu.grid(invocations, WG);
        self.step_grid(key, label, params, inputs, outputs, groups)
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
        self.gpu.bind(&k, label, params, inputs, outputs, groups)
    }
}
