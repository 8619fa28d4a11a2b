//! How fast each way of reading a tensor is on this adapter: storage-buffer loads (f32 and vec4, per-lane
//! and workgroup-uniform addresses), uniform-buffer loads (vec4 from a 64 KiB binding, per-lane and
//! uniform; index wrapped) and texture loads (r32float and rgba32float), in the access pattern
//! of the register-blocked convs (lane i reads a window of 256 consecutive floats starting at 8 i).
//! Prints the floats loaded per second of each. `cargo run --release --example load_paths`.
use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use std::time::Instant;

const W: u32 = 4096; // texture width (texels)
const H: u32 = 4096; // texture height: 16M texels
const PER: u32 = 256; // floats each invocation reads

fn main() -> anyhow::Result<()> {
    // the engine's own device: the same adapter choice (CCVNORM_DEVICE), limits, and a loud error
    // where there is no adapter or the device is lost
    let gpu = Gpu::new(&GpuOptions {
        choice: DeviceChoice::from_env()?,
        ..Default::default()
    })?;
    println!("{}", gpu.describe());
    let (dev, q) = (&gpu.device, &gpu.queue);
    let n = (W * H) as u64; // floats (f32 paths) or texels
    let storage = |size: u64, usage| {
        dev.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size,
            usage,
            mapped_at_creation: false,
        })
    };
    let src = storage(n * 4, wgpu::BufferUsages::STORAGE);
    let src4 = storage(n * 4, wgpu::BufferUsages::STORAGE);
    // 64 KiB, the largest uniform binding WebGPU guarantees (the engine binds its weights so)
    let ubo = storage(65536, wgpu::BufferUsages::UNIFORM);
    let dst = storage(n / 8 * 4 * 4, wgpu::BufferUsages::STORAGE);
    let tex = |fmt| {
        dev.create_texture(&wgpu::TextureDescriptor {
            label: None,
            size: wgpu::Extent3d {
                width: W,
                height: H,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: fmt,
            usage: wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        })
        .create_view(&Default::default())
    };
    let t1 = tex(wgpu::TextureFormat::R32Float);
    let t4 = tex(wgpu::TextureFormat::Rgba32Float);
    let head = "@group(0) @binding(1) var<storage, read_write> dst: array<f32>;\n";
    // (name, source binding declaration, load expression of float index i, floats per load, lane-divergent)
    let cases: [(&str, &str, &str, u32, bool); 8] = [
        (
            "storage f32, per-lane address",
            "@group(0) @binding(0) var<storage, read> s: array<f32>;",
            "s[i]",
            1,
            true,
        ),
        (
            "storage vec4, per-lane address",
            "@group(0) @binding(0) var<storage, read> s: array<vec4<f32>>;",
            "dot(s[i / 4u], vec4(1.0))",
            4,
            true,
        ),
        (
            "storage vec4, uniform address",
            "@group(0) @binding(0) var<storage, read> s: array<vec4<f32>>;",
            "dot(s[i / 4u], vec4(1.0))",
            4,
            false,
        ),
        (
            "uniform buffer vec4, per-lane",
            "@group(0) @binding(0) var<uniform> s: array<vec4<f32>, 4096>;",
            "dot(s[(i / 4u) % 4096u], vec4(1.0))",
            4,
            true,
        ),
        (
            "uniform buffer vec4, uniform",
            "@group(0) @binding(0) var<uniform> s: array<vec4<f32>, 4096>;",
            "dot(s[(i / 4u) % 4096u], vec4(1.0))",
            4,
            false,
        ),
        (
            "texture r32float, per-lane",
            "@group(0) @binding(0) var s: texture_2d<f32>;",
            "textureLoad(s, vec2(i % 4096u, i / 4096u), 0).x",
            1,
            true,
        ),
        (
            "texture rgba32float, per-lane",
            "@group(0) @binding(0) var s: texture_2d<f32>;",
            "dot(textureLoad(s, vec2((i / 4u) % 4096u, (i / 4u) / 4096u), 0), vec4(1.0))",
            4,
            true,
        ),
        (
            "texture rgba32float, uniform",
            "@group(0) @binding(0) var s: texture_2d<f32>;",
            "dot(textureLoad(s, vec2((i / 4u) % 4096u, (i / 4u) / 4096u), 0), vec4(1.0))",
            4,
            false,
        ),
    ];
    let groups = (n / 8 / 64 / 16) as u32; // 2,048 workgroups: the fixed cost per workgroup stays small
    for (name, decl, load, per_load, divergent) in cases {
        let base = if divergent {
            "gid.x * 8u"
        } else {
            "wid.x * 512u"
        };
        let src_code = format!(
            "{decl}\n{head}@compute @workgroup_size(64) fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {{\n\
             let b = min({base}, {lim}u);\n var acc = 0.0;\n\
             for (var j = 0u; j < {PER}u; j += {per_load}u) {{ let i = b + j; acc += {load}; }}\n\
             dst[gid.x] = acc;\n}}\n",
            lim = n - PER as u64 * 4
        );
        let m = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: None,
            source: wgpu::ShaderSource::Wgsl(src_code.into()),
        });
        let p = dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: None,
            layout: None,
            module: &m,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let s0 = if name.starts_with("uniform") {
            ubo.as_entire_binding()
        } else if name.starts_with("texture") {
            wgpu::BindingResource::TextureView(if per_load == 1 { &t1 } else { &t4 })
        } else if per_load == 1 {
            src.as_entire_binding()
        } else {
            src4.as_entire_binding()
        };
        let bg = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &p.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: s0,
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: dst.as_entire_binding(),
                },
            ],
        });
        let mut times = Vec::new();
        for _ in 0..4 {
            let mut e = dev.create_command_encoder(&Default::default());
            {
                let mut pass = e.begin_compute_pass(&Default::default());
                pass.set_pipeline(&p);
                pass.set_bind_group(0, &bg, &[]);
                pass.dispatch_workgroups(groups.min(65535), (groups / 65535).max(1), 1);
            }
            let t = Instant::now();
            q.submit([e.finish()]);
            gpu.wait()?;
            times.push(t.elapsed().as_secs_f64());
        }
        times.sort_by(f64::total_cmp);
        let floats = groups.min(65535) as f64 * (groups / 65535).max(1) as f64 * 64.0 * PER as f64;
        println!(
            "{name:34} {:8.1} ms  {:6.0} M floats/s",
            times[1] * 1e3,
            floats / times[1] / 1e6
        );
    }
    Ok(())
}
