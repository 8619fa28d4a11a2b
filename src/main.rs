//! The `ccvnorm` command line: `infer` (one stereo pair + LiDAR → disparity, depth, colour map, point
//! cloud), `eval` (a data set → metrics), `demo` (the shipped KITTI frame; also what plain `ccvnorm` runs),
//! `devices` and `run-tensors`.

mod cli;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use ccvnorm::gpu::list_adapters;
use ccvnorm::model::Frame;
use ccvnorm::tensorfile;
use clap::{Parser, Subcommand};
use cli::common::DeviceArgs;
use cli::demo::DemoArgs;
use cli::eval::EvalArgs;
use cli::infer::InferArgs;

#[derive(Parser)]
#[command(
    name = "ccvnorm",
    version,
    about = "LiDAR + stereo depth with CCVNorm on any GPU wgpu supports, or on lavapipe",
    long_about = "LiDAR + stereo depth with CCVNorm (Wang et al., IROS 2019) on any GPU wgpu supports, or on \
                  lavapipe.\n\nWith no subcommand, runs the demo: the shipped KITTI frame (data/kitti/) with \
                  weights/ccvnorm_full.safetensors, written to out/demo/ (the demo options below apply).",
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    cmd: Option<Cmd>,
    #[command(flatten)]
    demo: DemoArgs,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run the model on one stereo pair (+ LiDAR maps or a Velodyne sweep) and write disparity.png,
    /// disparity.pfm, disparity_color.png, depth.png and points.ply into --out.
    Infer(InferArgs),
    /// Run the model on every frame of a data set and write metrics.csv, metrics.json and error maps.
    Eval(EvalArgs),
    /// Run the shipped KITTI frame (data/kitti/) with the shipped full model into out/demo/.
    Demo(DemoArgs),
    /// List the adapters wgpu sees, with their limits and features.
    Devices,
    /// Run the model on raw tensors: IN holds left_rgb, right_rgb [1,3,H,W] in [0,1] and left_sd,
    /// right_sd [1,1,H,W] (disparity px, 0 = invalid); OUT receives disparity [1,1,H,W] and its
    /// confidence [1,1,H,W] (softmax mass within ±2 px of the mode).
    RunTensors {
        #[arg(long)]
        weights: PathBuf,
        #[arg(long)]
        inputs: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        dev: DeviceArgs,
        /// Also write every intermediate tensor (NCDHW) to this safetensors file.
        #[arg(long)]
        dump: Option<PathBuf>,
    },
}

fn devices() -> Result<()> {
    let adapters = list_adapters();
    if adapters.is_empty() {
        bail!("no adapters found (for lavapipe: install mesa-vulkan-drivers and set VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.json)");
    }
    for a in adapters {
        let i = a.get_info();
        let l = a.limits();
        println!(
            "{} ({:?}, {:?}) driver: {} {}",
            i.name, i.device_type, i.backend, i.driver, i.driver_info
        );
        println!("  max_buffer_size {} B, max_storage_buffer_binding_size {} B, storage buffers per stage {}, max_uniform_buffer_binding_size {} B",
            l.max_buffer_size, l.max_storage_buffer_binding_size, l.max_storage_buffers_per_shader_stage, l.max_uniform_buffer_binding_size);
        println!("  workgroup: size x {} invocations {} storage {} B, groups per dim {}, min storage offset align {}",
            l.max_compute_workgroup_size_x, l.max_compute_invocations_per_workgroup, l.max_compute_workgroup_storage_size,
            l.max_compute_workgroups_per_dimension, l.min_storage_buffer_offset_alignment);
        println!("  features: {:?}", a.features());
    }
    Ok(())
}

fn run_tensors(
    weights: &PathBuf,
    inputs: &PathBuf,
    out: &PathBuf,
    dev: &DeviceArgs,
    dump: Option<&PathBuf>,
) -> Result<()> {
    for o in [Some(out), dump].into_iter().flatten() {
        if o == weights || o == inputs {
            bail!("{}: refusing to write an output over an input", o.display());
        }
    }
    let src = tensorfile::open(inputs)?;
    let l = tensorfile::read_f32(&src, "left_rgb", &[Some(1), Some(3), None, None])?;
    let (h, w) = (l.shape[2], l.shape[3]);
    let r = tensorfile::read_f32(&src, "right_rgb", &[Some(1), Some(3), Some(h), Some(w)])?;
    let gpu = dev.open()?;
    let t0 = Instant::now();
    let mut engine = dev.engine(gpu, weights)?;
    eprintln!("model: {:?} loaded in {:.2?}", engine.spec, t0.elapsed());
    let (ls, rs) = if engine.spec.variant.uses_lidar() {
        (
            Some(tensorfile::read_f32(
                &src,
                "left_sd",
                &[Some(1), Some(1), Some(h), Some(w)],
            )?),
            Some(tensorfile::read_f32(
                &src,
                "right_sd",
                &[Some(1), Some(1), Some(h), Some(w)],
            )?),
        )
    } else {
        (None, None)
    };
    let frame = Frame {
        width: w as u32,
        height: h as u32,
        left_rgb: &l.data,
        right_rgb: &r.data,
        left_sd: ls.as_ref().map(|t| t.data.as_slice()),
        right_sd: rs.as_ref().map(|t| t.data.as_slice()),
    };
    let t1 = Instant::now();
    let (disp, conf) = if let Some(dp) = dump {
        let (disp, dumps) = engine.debug_run(&frame)?;
        let ts: Vec<(String, Vec<usize>, &[f32])> = dumps
            .iter()
            .map(|d| (d.name.clone(), d.shape.clone(), d.data.as_slice()))
            .collect();
        tensorfile::write_f32(dp, &ts)?;
        let conf = dumps
            .iter()
            .find(|d| d.name == "confidence")
            .map(|d| d.data.clone())
            .context("the debug run returned no confidence tensor")?;
        (disp, conf)
    } else {
        let o = engine.infer_output(&frame)?;
        (o.disparity, o.confidence)
    };
    eprintln!(
        "frame {w}x{h}: {:.2?} (first frame, includes pipeline compilation)",
        t1.elapsed()
    );
    tensorfile::write_f32(
        out,
        &[
            ("disparity".into(), vec![1, 1, h, w], &disp),
            ("confidence".into(), vec![1, 1, h, w], &conf),
        ],
    )
    .with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    Ok(())
}

fn main() {
    let cli = Cli::parse();
    let res = match &cli.cmd {
        Some(Cmd::Devices) => devices(),
        Some(Cmd::RunTensors {
            weights,
            inputs,
            out,
            dev,
            dump,
        }) => run_tensors(weights, inputs, out, dev, dump.as_ref()),
        Some(Cmd::Infer(a)) => match &a.sequence {
            Some(dir) => cli::sequence::run(a, dir),
            None => cli::infer::run(a),
        },
        Some(Cmd::Eval(a)) => cli::eval::run(a),
        Some(Cmd::Demo(a)) => cli::demo::run(a),
        None => cli::demo::run(&cli.demo),
    };
    if let Err(e) = res {
        eprintln!("error: {}", report(&e));
        std::process::exit(1);
    }
}

/// The error and its causes on one line, leaving out a cause whose text its parent already quotes
/// (several library errors include their source in their own message).
fn report(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let s = cause.to_string();
        if out.contains(&s) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&s);
    }
    out
}
