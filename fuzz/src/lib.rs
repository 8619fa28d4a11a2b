//! Shared code of the fuzz targets: the per-parser checks and the seed samples. Both files are also
//! compiled into the main crate's `tests/fuzz_smoke.rs` (via `#[path]`), so CI runs the same checks.
pub mod harness;
pub mod seeds;
