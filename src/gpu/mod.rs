//! The GPU runtime: device selection, buffers, error capture, generic dispatch and timing.

mod buffer;
mod device;
mod dispatch;

pub use buffer::BufRange;
pub use device::{list_adapters, DeviceChoice, Gpu, GpuOptions};
pub use dispatch::{Kernel, PipelineCacheFile, Step};
