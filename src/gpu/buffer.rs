//! Storage buffers: creation, upload, poisoning and read-back, all with errors instead of panics.

use crate::error::{GpuError, Result};
use crate::gpu::Gpu;

/// A byte range of a buffer to bind.
#[derive(Clone, Copy, Debug)]
pub struct BufRange<'a> {
    pub buffer: &'a wgpu::Buffer,
    pub offset: u64,
    pub size: u64,
}

impl<'a> BufRange<'a> {
    pub fn whole(buffer: &'a wgpu::Buffer) -> Self {
        BufRange {
            buffer,
            offset: 0,
            size: buffer.size(),
        }
    }
}

const STORAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::COPY_SRC);

impl Gpu {
    /// A storage buffer of `bytes` (rounded up to 16), uninitialised contents.
    pub fn storage(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer> {
        self.buffer(label, bytes, STORAGE)
    }

    /// A buffer of `bytes` (rounded up to 16) with `usage`, uninitialised contents.
    fn buffer(&self, label: &str, bytes: u64, usage: wgpu::BufferUsages) -> Result<wgpu::Buffer> {
        let size = bytes.max(16).div_ceil(16) * 16;
        if size > self.limits.max_buffer_size {
            return Err(GpuError::BufferTooLarge {
                name: label.into(),
                needed: size,
                limit: self.limits.max_buffer_size,
            });
        }
        self.scoped(&format!("create buffer {label}"), || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        })
    }

    /// A buffer holding `data` that kernels bind as storage or, in windows, as uniform buffers
    /// (weights).
    pub fn upload_weights<T: bytemuck::Pod>(
        &self,
        label: &str,
        data: &[T],
    ) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buf = self.buffer(
            label,
            bytes.len() as u64,
            STORAGE | wgpu::BufferUsages::UNIFORM,
        )?;
        self.write(&buf, 0, bytes)?;
        Ok(buf)
    }

    /// A storage buffer holding `data`.
    pub fn upload<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buf = self.storage(label, bytes.len() as u64)?;
        self.write(&buf, 0, bytes)?;
        Ok(buf)
    }

    /// Writes bytes into a buffer at `offset` (padded to 4 bytes).
    pub fn write(&self, buf: &wgpu::Buffer, offset: u64, bytes: &[u8]) -> Result<()> {
        if bytes.is_empty() {
            return Ok(());
        }
        self.scoped(&format!("write {:?}", buf), || {
            if bytes.len().is_multiple_of(4) {
                self.queue.write_buffer(buf, offset, bytes);
            } else {
                let mut v = bytes.to_vec();
                v.resize(bytes.len().div_ceil(4) * 4, 0);
                self.queue.write_buffer(buf, offset, &v);
            }
        })
    }

    /// Fills a whole buffer with one f32 value (NaN to poison outputs before a test run).
    pub fn fill_f32(&self, buf: &wgpu::Buffer, value: f32) -> Result<()> {
        let n = (buf.size() / 4) as usize;
        let chunk = 1 << 22;
        let mut at = 0usize;
        while at < n {
            let m = chunk.min(n - at);
            let v = vec![value; m];
            self.write(buf, (at * 4) as u64, bytemuck::cast_slice(&v))?;
            at += m;
        }
        Ok(())
    }

    /// Reads `len` f32 values starting at byte `offset`.
    pub fn read_f32(&self, buf: &wgpu::Buffer, offset: u64, len: usize) -> Result<Vec<f32>> {
        let bytes = self.read_bytes(buf, offset, (len * 4) as u64)?;
        Ok(bytemuck::pod_collect_to_vec(&bytes))
    }

    /// Reads `len` f16 values starting at byte `offset`, as f32.
    pub fn read_f16(&self, buf: &wgpu::Buffer, offset: u64, len: usize) -> Result<Vec<f32>> {
        let bytes = self.read_bytes(buf, offset, (len * 2) as u64)?;
        Ok(bytes
            .chunks_exact(2)
            .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32())
            .collect())
    }

    /// Reads `len` u32 values starting at byte `offset`.
    pub fn read_u32(&self, buf: &wgpu::Buffer, offset: u64, len: usize) -> Result<Vec<u32>> {
        let bytes = self.read_bytes(buf, offset, (len * 4) as u64)?;
        Ok(bytemuck::pod_collect_to_vec(&bytes))
    }

    /// Copies a range to a mappable staging buffer and reads it back.
    pub fn read_bytes(&self, buf: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>> {
        let size4 = size.div_ceil(4) * 4;
        let staging = self.scoped("create staging buffer", || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("ccvnorm readback"),
                size: size4.max(4),
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })?;
        self.scoped("readback copy", || {
            let mut enc = self
                .device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("readback"),
                });
            enc.copy_buffer_to_buffer(buf, offset, &staging, 0, size4);
            self.queue.submit([enc.finish()]);
        })?;
        self.map_read(&staging, size as usize)
    }

    /// Maps a MAP_READ buffer and copies out its first `size` bytes.
    pub fn map_read(&self, staging: &wgpu::Buffer, size: usize) -> Result<Vec<u8>> {
        self.map_read_after(staging, size, None)
    }

    /// [`Gpu::map_read`] that waits only for submission `after` (and those before it), not for work
    /// submitted later, so a frame can be read while the next one runs.
    pub fn map_read_after(
        &self,
        staging: &wgpu::Buffer,
        size: usize,
        after: Option<wgpu::SubmissionIndex>,
    ) -> Result<Vec<u8>> {
        let (tx, rx) = std::sync::mpsc::channel();
        let slice = staging.slice(..);
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        match after {
            Some(idx) => self.wait_for(idx)?,
            None => self.wait()?,
        }
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                return Err(GpuError::Readback {
                    context: format!("{staging:?}"),
                    message: e.to_string(),
                })
            }
            Err(_) => {
                return Err(GpuError::Readback {
                    context: format!("{staging:?}"),
                    message: "map callback never ran".into(),
                })
            }
        }
        let out = {
            let view = slice.get_mapped_range().map_err(|e| GpuError::Readback {
                context: format!("{staging:?}"),
                message: e.to_string(),
            })?;
            view[..size].to_vec()
        };
        staging.unmap();
        Ok(out)
    }
}
