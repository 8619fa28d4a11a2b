//! Prints MACs and planned peak memory of the models at a few sizes: the production plan (liveness-based
//! reuse, l36 in place) in f32 and with f16 storage, and, for comparison, every tensor in its own bytes.
use ccvnorm::model::graph::{Graph, GraphOptions};
use ccvnorm::model::plan::MemoryPlan;
use ccvnorm::model::{Engine, ModelSpec, Storage, Variant};
fn main() {
    for (name, f, c1, c2, c3) in [("full", 32, 32, 64, 128), ("shipped", 16, 16, 32, 32)] {
        for v in [Variant::CategoricalHier, Variant::GcNet] {
            let spec = ModelSpec {
                variant: v,
                cin: if v == Variant::GcNet { 3 } else { 4 },
                f,
                c1,
                c2,
                c3,
                maxdisp: 192,
            };
            for (h, w) in [(64, 128), (128, 256), (256, 1216), (352, 1216)] {
                let mib = |b: u64| b as f64 / 1048576.0;
                let all = MemoryPlan::new(
                    &Graph::build(&spec, h, w, GraphOptions::debug(false)),
                    false,
                    2147483647,
                );
                println!(
                    "{name:8} {:16} {h:4}x{w:<5} {:8.1} GMAC  peak {:8.1} MiB (f32), {:8.1} MiB (f16 storage), {:9.1} MiB without reuse",
                    v.name(),
                    Engine::macs(&spec, h, w) as f64 / 1e9,
                    mib(Engine::planned_peak_bytes(&spec, h, w, 2147483647, Storage::F32)),
                    mib(Engine::planned_peak_bytes(&spec, h, w, 2147483647, Storage::F16)),
                    mib(all.peak_bytes())
                );
            }
        }
    }
}
