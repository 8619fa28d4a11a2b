//! The GPU runtime: device selection, buffers, error capture.

mod buffer;
mod device;

pub use buffer::BufRange;
pub use device::{list_adapters, DeviceChoice, Gpu, GpuOptions};
