//! One frame's way in and out: the frame and its checks, padding and upload, the submission of a
//! recorded plan with the copy of the disparity into a staging buffer, and the debug dumps.

use super::super::graph::Layout;
use super::super::plan::Plan;
use super::super::weights::ModelSpec;
use crate::error::{GpuError, ModelError};
use crate::gpu::Gpu;

/// One stereo frame: planar RGB in [0, 1] (`[3][h][w]`), and sparse disparity maps in pixels
/// (`[h][w]`, 0 = invalid) for the LiDAR variants.
pub struct Frame<'a> {
    pub width: u32,
    pub height: u32,
    pub left_rgb: &'a [f32],
    pub right_rgb: &'a [f32],
    pub left_sd: Option<&'a [f32]>,
    pub right_sd: Option<&'a [f32]>,
}

/// The smallest input side the network accepts.
pub const MIN_SIDE: u32 = 32;

/// An intermediate tensor from a debug run, in PyTorch NCDHW order.
pub struct Dump {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Refuses a frame that is too small, whose buffers do not match its size, or whose values are not
/// finite (or, for the LiDAR, negative).
pub(super) fn check(spec: &ModelSpec, f: &Frame) -> Result<(), ModelError> {
    let bad = |m: String| Err(ModelError::Input(m));
    if f.width < MIN_SIDE || f.height < MIN_SIDE {
        return bad(format!(
            "frame is {}x{}; the network needs at least {MIN_SIDE}x{MIN_SIDE}",
            f.width, f.height
        ));
    }
    let n = f.width as usize * f.height as usize;
    for (name, v) in [("left_rgb", f.left_rgb), ("right_rgb", f.right_rgb)] {
        if v.len() != 3 * n {
            return bad(format!(
                "{name} holds {} values, expected 3x{}x{}",
                v.len(),
                f.height,
                f.width
            ));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return bad(format!("{name} has a non-finite value at index {i}"));
        }
    }
    if spec.variant.uses_lidar() {
        for (name, v) in [("left_sd", f.left_sd), ("right_sd", f.right_sd)] {
            let Some(v) = v else {
                return bad(format!("the {} model needs {name}", spec.variant.name()));
            };
            if v.len() != n {
                return bad(format!(
                    "{name} holds {} values, expected {}x{}",
                    v.len(),
                    f.height,
                    f.width
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite() || *x < 0.0) {
                return bad(format!(
                    "{name} has an invalid disparity {} at pixel {i} (must be finite and >= 0)",
                    v[i]
                ));
            }
        }
    }
    Ok(())
}

/// Pads and uploads a frame: RGB replicated at the bottom/right edges, LiDAR padded with 0 (invalid).
pub(super) fn upload(gpu: &Gpu, spec: &ModelSpec, p: &Plan, f: &Frame) -> Result<(), GpuError> {
    let g = &p.graph;
    let (hp, wp, h, w) = (
        g.hp as usize,
        g.wp as usize,
        f.height as usize,
        f.width as usize,
    );
    let cin = spec.cin;
    let mut img = vec![0f32; 2 * cin * hp * wp];
    for (v, (rgb, sd)) in [(f.left_rgb, f.left_sd), (f.right_rgb, f.right_sd)]
        .into_iter()
        .enumerate()
    {
        for c in 0..cin {
            let plane = &mut img[(v * cin + c) * hp * wp..][..hp * wp];
            for y in 0..hp {
                for x in 0..wp {
                    plane[y * wp + x] = if c < 3 {
                        rgb[(c * h + y.min(h - 1)) * w + x.min(w - 1)]
                    } else if y < h && x < w {
                        sd.map_or(0.0, |s| s[y * w + x])
                    } else {
                        0.0
                    };
                }
            }
        }
    }
    gpu.write(
        p.tensor(g.img).buf,
        p.tensor(g.img).base,
        bytemuck::cast_slice(&img),
    )?;
    if spec.variant.uses_lidar() {
        let sd = &img[3 * hp * wp..4 * hp * wp];
        gpu.write(
            p.tensor(g.sd).buf,
            p.tensor(g.sd).base,
            bytemuck::cast_slice(sd),
        )?;
    }
    Ok(())
}

/// A mappable buffer for one frame's disparity and confidence (`[h][w]` each, in that order).
pub(super) fn staging(gpu: &Gpu, h: u32, w: u32) -> Result<wgpu::Buffer, GpuError> {
    gpu.scoped("staging", || {
        gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("disparity+confidence staging"),
            size: (2 * h as u64 * w as u64 * 4).div_ceil(16) * 16,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    })
}

/// Uploads a frame and submits all of `plan`'s work and the copy of its disparity and confidence
/// into `staging` in one submission.
pub(super) fn run(
    gpu: &Gpu,
    spec: &ModelSpec,
    plan: &Plan,
    f: &Frame,
    staging: &wgpu::Buffer,
) -> Result<wgpu::SubmissionIndex, GpuError> {
    upload(gpu, spec, plan, f)?;
    let out = plan.tensor(plan.graph.disparity);
    let conf = plan.tensor(plan.graph.confidence);
    let bytes = f.height as u64 * f.width as u64 * 4;
    gpu.scoped("frame", || {
        let mut enc = gpu
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("frame"),
            });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("ccvnorm"),
                timestamp_writes: None,
            });
            for s in &plan.steps {
                s.encode(&mut pass);
            }
        }
        enc.copy_buffer_to_buffer(out.buf, out.base, staging, 0, bytes);
        enc.copy_buffer_to_buffer(conf.buf, conf.base, staging, bytes, bytes);
        gpu.queue.submit([enc.finish()])
    })
}

/// Every intermediate tensor of a (keep-everything) plan, read back in PyTorch's NCDHW order; the
/// feature maps of both views are split into `feat_left` and `feat_right`.
pub(super) fn dumps(gpu: &Gpu, p: &Plan) -> Result<Vec<Dump>, GpuError> {
    let mut dumps = Vec::new();
    for (t, info) in p.graph.tensors.iter().enumerate() {
        let data = if info.elem == 2 {
            gpu.read_f16(p.tensor(t).buf, p.tensor(t).base, (info.bytes / 2) as usize)?
        } else {
            gpu.read_f32(p.tensor(t).buf, p.tensor(t).base, (info.bytes / 4) as usize)?
        };
        match info.layout {
            Layout::Nchw { n, c, h, w } => {
                if info.name == "feat" {
                    for (v, side) in ["feat_left", "feat_right"].iter().enumerate() {
                        dumps.push(Dump {
                            name: side.to_string(),
                            shape: vec![1, c, h, w],
                            data: data[v * c * h * w..(v + 1) * c * h * w].to_vec(),
                        });
                    }
                } else {
                    dumps.push(Dump {
                        name: info.name.clone(),
                        shape: vec![n, c, h, w],
                        data,
                    });
                }
            }
            Layout::Dchw { d, c, h, w } => {
                let mut o = vec![0f32; data.len()];
                for z in 0..d {
                    for ch in 0..c {
                        let src = &data[(z * c + ch) * h * w..][..h * w];
                        o[(ch * d + z) * h * w..][..h * w].copy_from_slice(src);
                    }
                }
                dumps.push(Dump {
                    name: info.name.clone(),
                    shape: vec![1, c, d, h, w],
                    data: o,
                });
            }
            Layout::Raw => {}
        }
    }
    Ok(dumps)
}
