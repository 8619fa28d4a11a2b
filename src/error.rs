//! Library errors. Each layer of the library has its own enum; this is the top of the tree.

use std::path::PathBuf;

/// Errors from the GPU runtime: adapter selection, validation, memory, device loss.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no {wanted} adapter found; adapters present: {present}")]
    NoAdapter { wanted: String, present: String },
    #[error("could not open device on adapter '{adapter}': {source}")]
    RequestDevice {
        adapter: String,
        #[source]
        source: wgpu::RequestDeviceError,
    },
    #[error("GPU validation error in {context}: {message}")]
    Validation { context: String, message: String },
    #[error("GPU out of memory in {context}: {message}")]
    OutOfMemory { context: String, message: String },
    #[error("GPU device lost: {0}")]
    DeviceLost(String),
    #[error("GPU readback of {context} failed: {message}")]
    Readback { context: String, message: String },
    #[error("tensor {name} needs {needed} bytes in one buffer, more than the adapter's max_buffer_size of {limit} bytes (a smaller frame, or f16 activation storage, needs less)")]
    BufferTooLarge {
        name: String,
        needed: u64,
        limit: u64,
    },
    #[error("{what} does not fit the device: needs {needed_mib:.1} MiB, {available_mib:.1} MiB available ({detail})")]
    TooLarge {
        what: String,
        needed_mib: f64,
        available_mib: f64,
        detail: String,
    },
    #[error("invalid device choice '{0}': expected auto, gpu or cpu")]
    BadDeviceChoice(String),
    #[error("activation storage '{0}' is not one of f32, f16 (--storage or CCVNORM_STORAGE)")]
    BadStorage(String),
    #[error("adapter '{adapter}' has no {feature}, which {what} needs")]
    Unsupported {
        adapter: String,
        feature: String,
        what: String,
    },
}

/// Errors from loading weights and building the model.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: cannot read weights: {message}")]
    Read { path: PathBuf, message: String },
    #[error("{path}: not a valid safetensors file: {message}")]
    Format { path: PathBuf, message: String },
    #[error("{path}: missing tensor '{name}' (expected shape {expected:?})")]
    Missing {
        path: PathBuf,
        name: String,
        expected: Vec<usize>,
    },
    #[error("{path}: unexpected tensor '{name}' for a {variant} model")]
    Unexpected {
        path: PathBuf,
        name: String,
        variant: String,
    },
    #[error("{path}: tensor '{name}' has shape {actual:?}, expected {expected:?}")]
    Shape {
        path: PathBuf,
        name: String,
        actual: Vec<usize>,
        expected: Vec<usize>,
    },
    #[error("{path}: tensor '{name}' has dtype {actual}, expected {expected}")]
    Dtype {
        path: PathBuf,
        name: String,
        actual: String,
        expected: String,
    },
    #[error("{path}: tensor '{name}' holds a non-finite value at index {index}")]
    NonFinite {
        path: PathBuf,
        name: String,
        index: usize,
    },
    #[error("{path}: cannot tell the model variant: {message}")]
    Variant { path: PathBuf, message: String },
    #[error("bad input: {0}")]
    Input(String),
    #[error(transparent)]
    Gpu(#[from] GpuError),
}

pub type Result<T, E = GpuError> = std::result::Result<T, E>;
