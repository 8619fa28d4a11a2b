//! The device arguments of `infer`, `eval` and `demo`: `--device`, `--storage`, `--tune` and the
//! tune cache (`--tune-cache FILE`), and the table of what tuning measured.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::kernels::Kernels;
use ccvnorm::model::{Engine, Storage};

#[derive(clap::Args, Clone, Debug, Default)]
pub struct DeviceArgs {
    /// auto (a GPU if present, else lavapipe), gpu, or cpu. Default: $CCVNORM_DEVICE or auto.
    #[arg(long)]
    pub device: Option<String>,
    /// Storage of the 3D cost-volume activations: f32 (exact) or f16 (half the memory and traffic,
    /// arithmetic still f32; needs the adapter's SHADER_F16). Default: $CCVNORM_STORAGE or f32.
    #[arg(long, value_enum)]
    pub storage: Option<StorageArg>,
    /// Tune the 3D convs' register blocking for this device on the first frame (each layer timed with
    /// every row block its kernel supports; the fastest kept). Also CCVNORM_TUNE=1.
    #[arg(long)]
    pub tune: bool,
    /// Row blocks tuned earlier on this adapter: loaded from FILE when it was written for the same
    /// adapter, driver and ccvnorm version; otherwise the first frame is tuned and FILE written.
    #[arg(long, value_name = "FILE")]
    pub tune_cache: Option<PathBuf>,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageArg {
    F32,
    F16,
}

/// The file of `--tune-cache`.
#[derive(serde::Serialize, serde::Deserialize)]
struct TuneCache {
    device: String,
    ccvnorm: String,
    row_blocks: Vec<(ccvnorm::kernels::TuneKey, u32)>,
}

fn cache_identity(gpu: &Gpu) -> (String, String) {
    (
        format!(
            "{} / {} / {:?}",
            gpu.info.name, gpu.info.driver_info, gpu.info.backend
        ),
        env!("CARGO_PKG_VERSION").to_string(),
    )
}

impl DeviceArgs {
    /// Loads `--tune-cache` into the device when it matches it; true if it did (no tuning needed).
    fn load_tune_cache(&self, gpu: &Kernels) -> Result<bool> {
        let Some(path) = &self.tune_cache else {
            return Ok(false);
        };
        if !path.exists() {
            return Ok(false);
        }
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: reading the tune cache", path.display()))?;
        let c: TuneCache = serde_json::from_str(&text).with_context(|| {
            format!(
                "{}: not a ccvnorm tune cache (delete it to tune again)",
                path.display()
            )
        })?;
        let (device, version) = cache_identity(gpu);
        if c.device != device || c.ccvnorm != version {
            eprintln!(
                "note: {} was tuned on {} (ccvnorm {}); tuning again for {device}",
                path.display(),
                c.device,
                c.ccvnorm
            );
            return Ok(false);
        }
        for (k, xb) in c.row_blocks {
            if k.candidates().contains(&xb) {
                gpu.set_row_block(k, Some(xb));
            }
        }
        eprintln!("tuning: loaded from {}", path.display());
        Ok(true)
    }

    /// Writes the device's row blocks to `--tune-cache` (after a tuned run).
    pub fn save_tune_cache(&self, engine: &Engine) -> Result<()> {
        let Some(path) = &self.tune_cache else {
            return Ok(());
        };
        let gpu = engine.kernels();
        let (device, ccvnorm) = cache_identity(gpu);
        let c = TuneCache {
            device,
            ccvnorm,
            row_blocks: gpu.tuned_row_blocks(),
        };
        let text = serde_json::to_string_pretty(&c)?;
        ccvnorm::io::write_atomic(path, text.as_bytes())
            .with_context(|| format!("{}: writing the tune cache", path.display()))?;
        eprintln!("tuning: saved to {}", path.display());
        Ok(())
    }

    pub fn storage(&self) -> Result<Storage> {
        Ok(match self.storage {
            Some(StorageArg::F16) => Storage::F16,
            Some(StorageArg::F32) => Storage::F32,
            None => Storage::from_env()?,
        })
    }

    /// Loads a weights file onto `gpu` with the chosen activation storage.
    pub fn engine(&self, gpu: Arc<Gpu>, weights: &Path) -> Result<Engine> {
        let mut engine = Engine::from_file(gpu, weights)?;
        engine.set_storage(self.storage()?)?;
        let cached = self.load_tune_cache(engine.kernels())?;
        engine.set_auto_tune(
            !cached && (self.tune || self.tune_cache.is_some() || ccvnorm::model::tune_from_env()),
        );
        Ok(engine)
    }

    pub fn open(&self) -> Result<Arc<Gpu>> {
        let choice = match &self.device {
            Some(d) => d.parse::<DeviceChoice>()?,
            None => DeviceChoice::from_env()?,
        };
        let gpu = Gpu::new(&GpuOptions {
            choice,
            max_binding_override: None,
            ..Default::default()
        })?;
        eprintln!("device: {}", gpu.describe());
        Ok(gpu)
    }
}

/// The table of what tuning measured (printed by `infer --tune`).
pub fn print_tune_report(rows: &[ccvnorm::model::TuneRow]) {
    println!("tuning (row block = x positions per invocation, W / W3 / W4 = the one-pass / three-pass F(2,3) / three-pass F(4,3) Winograd form; default -> chosen):");
    let xb = |x: u32| {
        if x == ccvnorm::kernels::winograd::FORM {
            "W".to_string()
        } else if x == ccvnorm::kernels::winograd_split::FORM {
            "W3".to_string()
        } else if x == ccvnorm::kernels::winograd_split::FORM4 {
            "W4".to_string()
        } else {
            x.to_string()
        }
    };
    for r in rows {
        let tried: Vec<String> = r
            .tried
            .iter()
            .map(|(x, ms)| format!("{}: {ms:.1} ms", xb(*x)))
            .collect();
        println!(
            "  {:14} {} -> {} ({:.1} -> {:.1} ms; {})",
            r.layers,
            xb(r.default_xb),
            xb(r.best_xb),
            r.default_ms,
            r.best_ms,
            tried.join(", ")
        );
    }
    let (d, b): (f64, f64) = rows
        .iter()
        .map(|r| (r.default_ms, r.best_ms))
        .fold((0.0, 0.0), |a, t| (a.0 + t.0, a.1 + t.1));
    println!("  one op of each shape: {d:.1} ms with the defaults, {b:.1} ms tuned");
}
