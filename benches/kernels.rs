//! Per-kernel timing at the model's layer sizes: time, GFLOP/s, GB/s and their fractions of the
//! device's measured peak (kernels::peak: a multiply-add throughput kernel and a copy kernel, run
//! first). Times are GPU timestamp queries around the kernel's compute pass where the device has
//! them, else wall clock around one submission; median of repeats, the first run (which compiles the
//! pipeline) not counted. Where the adapter has SHADER_F16, the 3D layers are also timed with f16
//! activation storage (rows marked f16; their GB/s counts 2-byte elements).
//!
//! cargo bench --bench kernels [-- H W]   (default 64x128 layer sizes: the input size of one frame)

use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
use ccvnorm::kernels::conv3d::Epilogue;
use ccvnorm::kernels::{
    ccvnorm as ccv, conv2d, conv3d, costconv, deconv3d, lidar, soft_argmin, winograd,
    winograd_split, Step, TRef,
};
use ccvnorm::model::topology::{self, Shape};
use ccvnorm::model::{ModelSpec, Variant};
use winograd_split::Tile;

/// `BENCH_FILTER=a|b`: only the rows whose name (or kernel label, e.g. `l22 conv3d 64->64.gemm`
/// for one pass) contains `a` or `b`.
fn wanted(name: &str) -> bool {
    std::env::var("BENCH_FILTER").map_or(true, |f| f.split('|').any(|p| name.contains(p)))
}

/// Whether any row of a layer named `name` is wanted: its own name, or a pass label under it.
fn wanted_layer(name: &str) -> bool {
    wanted(name)
        || std::env::var("BENCH_FILTER").is_ok_and(|f| f.split('|').any(|p| p.contains(name)))
}

fn median_ms(g: &Gpu, steps: &[Step], reps: usize) -> f64 {
    // any of its steps: a fused row starts with a helper pass (e.g. `l24.binsums`) under its own label
    if !steps.iter().any(|s| wanted(&s.label)) {
        return f64::NAN;
    }
    g.median_run(steps, reps).unwrap() * 1e3
}

/// The activation storages a 3D layer is timed with: (bytes per element, row-name suffix); f16
/// where the adapter has SHADER_F16.
fn storages(g: &Gpu) -> Vec<(u64, &'static str)> {
    let mut v = vec![(4, "")];
    if g.shader_f16 {
        v.push((2, " f16"));
    }
    v
}

/// A whole buffer as a tensor of `elem`-byte elements.
fn tensor(b: &wgpu::Buffer, elem: u64) -> TRef<'_> {
    TRef {
        elem,
        ..TRef::from(b)
    }
}

static PEAK: std::sync::OnceLock<ccvnorm::kernels::peak::Peak> = std::sync::OnceLock::new();

fn row(name: &str, ms: f64, flops: f64, bytes: f64) {
    if ms.is_nan() {
        return;
    }
    let (gf, gb) = (flops / ms / 1e6, bytes / ms / 1e6);
    let p = PEAK.get().expect("peak measured first");
    println!(
        "{name:38} {ms:10.2} ms {gf:9.2} GFLOP/s {:5.1}% {gb:8.2} GB/s {:5.1}%",
        100.0 * gf / p.gflops,
        100.0 * gb / p.gbps
    );
}

fn main() {
    let args: Vec<u32> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let (h, w) = (
        args.first().copied().unwrap_or(64),
        args.get(1).copied().unwrap_or(128),
    );
    let g = ccvnorm::kernels::Kernels::new(
        Gpu::new(&GpuOptions {
            choice: DeviceChoice::from_env().unwrap(),
            max_binding_override: None,
            ..Default::default()
        })
        .unwrap(),
    );
    println!("device: {}\nlayer sizes of a {h}x{w} frame", g.describe());
    let peak = ccvnorm::kernels::peak::measure(&g, 5).unwrap();
    println!(
        "measured peak: {:.1} GFLOP/s (vec4 multiply-add), {:.1} GB/s (copy, read + write); clock: {}",
        peak.gflops,
        peak.gbps,
        if peak.timestamps {
            "GPU timestamp queries"
        } else {
            "wall clock (no timestamp queries)"
        }
    );
    PEAK.set(peak).unwrap();
    let buf = |n: u64| {
        let b = g.storage("b", n * 4).unwrap();
        g.fill_f32(&b, 0.01).unwrap();
        b
    };
    let reps = 5;
    // 2D: conv1 (5x5 s2) and a residual-block conv at half resolution, both views
    let s = conv2d::Conv2dShape {
        n: 2,
        cin: 4,
        cout: 32,
        hin: h,
        win: w,
        k: 5,
        stride: 2,
        pad: 2,
    };
    let wts = conv2d::upload(&g, "w", &s, &vec![0.01; 32 * 4 * 25], &[0.0; 32]).unwrap();
    let (i, o) = (buf((2 * 4 * h * w) as u64), buf(s.out_len()));
    let st = conv2d::record(
        &g,
        "conv1",
        &s,
        &wts,
        (&i).into(),
        None,
        (&o).into(),
        conv2d::Epilogue {
            relu: true,
            ..Default::default()
        },
    )
    .unwrap();
    row(
        "conv2d 5x5 s2 4->32 (conv1)",
        median_ms(&g, &st, reps),
        2.0 * s.macs() as f64,
        4.0 * (2 * 4 * h * w) as f64 + 4.0 * s.out_len() as f64,
    );
    let s = conv2d::Conv2dShape {
        n: 2,
        cin: 32,
        cout: 32,
        hin: h / 2,
        win: w / 2,
        k: 3,
        stride: 1,
        pad: 1,
    };
    let wts = conv2d::upload(&g, "w", &s, &vec![0.01; 32 * 32 * 9], &[0.0; 32]).unwrap();
    let (i, o) = (buf(s.out_len()), buf(s.out_len()));
    // both forms side by side: direct (the conv3d kernel over one slice) and Winograd F(4x4, 3x3),
    // with the multiplies each performs
    let plane_macs = s.n as u64 * Tile::F4Plane.macs(&s.as_conv3d());
    for (form, tag, macs) in [
        (conv2d::Form::Direct, "direct", s.macs()),
        (conv2d::Form::Plane, "F(4x4,3x3)", plane_macs),
    ] {
        let st = conv2d::record_in(
            &g,
            "res",
            &s,
            &wts,
            (&i).into(),
            Some((&i).into()),
            (&o).into(),
            conv2d::Epilogue {
                relu: false,
                residual: true,
                relu_after: true,
            },
            form,
            None,
        )
        .unwrap();
        let ms = median_ms(&g, &st, reps);
        row(
            &format!(
                "conv2d 3x3 32->32 +res (block) {tag}, {:.2} GMAC",
                macs as f64 / 1e9
            ),
            ms,
            2.0 * s.macs() as f64,
            12.0 * s.out_len() as f64,
        );
    }
    // 3D
    let feat = buf((2 * 32 * (h / 2) * (w / 2)) as u64);
    // the layers' shapes from the model's table, at the authors' widths
    let spec = ModelSpec {
        variant: Variant::CategoricalHier,
        cin: 4,
        f: 32,
        c1: 32,
        c2: 64,
        c3: 128,
        maxdisp: 192,
    };
    let label = |l: u32| {
        let (ci, co) = spec.io(l);
        match spec.shape(topology::layer(l), h, w) {
            Shape::Conv(s) => {
                let s2 = if s.stride == 2 { " s2" } else { "" };
                let cost = if s.cost.is_some() { " cost-gather" } else { "" };
                format!("l{l} conv3d{s2}{cost} {ci}->{co}")
            }
            Shape::Deconv(_) => format!("l{l} deconv3d {ci}->{co}"),
        }
    };
    let conv = |l: u32| match spec.shape(topology::layer(l), h, w) {
        Shape::Conv(s) => (label(l), s),
        Shape::Deconv(_) => unreachable!("l{l} is a conv"),
    };
    let cases = [19, 20, 21, 22, 24, 25, 28, 31].map(conv);
    for (name, s) in cases {
        let name = name.as_str();
        if !wanted_layer(name) {
            continue;
        }
        let wts = conv3d::Conv3dWeights::upload(
            &g,
            "w",
            &s,
            &vec![0.001; (s.cout * s.cin * 27) as usize],
            &vec![0.0; s.cout as usize],
        )
        .unwrap();
        let i = if s.cost.is_some() {
            feat.clone()
        } else {
            buf(s.in_len())
        };
        let o = buf(s.out_len());
        // f32, and f16 activation storage (--storage f16) for the layers between 3D tensors
        for (elem, suffix) in storages(&g) {
            if elem == 2 && s.cost.is_some() {
                continue;
            }
            let st = conv3d::record(
                &g,
                name,
                &s,
                &wts,
                tensor(&i, elem),
                None,
                tensor(&o, elem),
                Epilogue::new(true, None),
            )
            .unwrap();
            row(
                &format!("{name}{suffix}"),
                median_ms(&g, &st, reps),
                2.0 * s.macs() as f64,
                elem as f64 * (s.in_len() + s.out_len()) as f64,
            );
            if !winograd::applies(&s) {
                continue;
            }
            // the same layer in the Winograd forms (GFLOP/s of the direct form's count, so that the
            // rows compare by time)
            let wts = |tile: Tile| {
                tile.upload(
                    &g,
                    "w",
                    s.cout,
                    s.cin,
                    &vec![0.001; (s.cout * s.cin * 27) as usize],
                    &vec![0.0; s.cout as usize],
                )
                .unwrap()
            };
            let (i, o) = (tensor(&i, elem), tensor(&o, elem));
            let st = winograd::record(&g, name, &s, &wts(Tile::F2), i, None, o, true, None, false)
                .unwrap();
            row(
                &format!("{name} winograd{suffix}"),
                median_ms(&g, &st, reps),
                2.0 * s.macs() as f64,
                elem as f64 * (s.in_len() + s.out_len()) as f64,
            );
            // the three-pass form with each tile, then its passes on their own (GFLOP/s of the
            // products pass: the form's own multiplies; GB/s of the transforms: the activation
            // and scratch bytes they move)
            for (tag, tile) in [("winograd3", Tile::F2), ("winograd4", Tile::F4)] {
                let st = winograd_split::record(
                    &g,
                    name,
                    &s,
                    &wts(tile),
                    tile,
                    i,
                    None,
                    o,
                    true,
                    None,
                    false,
                    None,
                )
                .unwrap();
                row(
                    &format!("{name} {tag}{suffix}"),
                    median_ms(&g, &st, reps),
                    2.0 * s.macs() as f64,
                    elem as f64 * (s.in_len() + s.out_len()) as f64,
                );
                let macs = tile.macs(&s) as f64;
                let scratch_in = 4.0 * macs / s.cout as f64;
                let scratch_out = 4.0 * macs / s.cin as f64;
                for (pass, flops, bytes) in [
                    ("in", 0.0, elem as f64 * s.in_len() as f64 + scratch_in),
                    ("gemm", 2.0 * macs, scratch_in + scratch_out),
                    ("out", 0.0, scratch_out + elem as f64 * s.out_len() as f64),
                ] {
                    let tag2 = format!(".{pass}[");
                    let part: Vec<Step> = st
                        .iter()
                        .filter(|x| x.label.contains(&tag2))
                        .cloned()
                        .collect();
                    row(
                        &format!("{name} {tag}{suffix}  pass {pass}"),
                        median_ms(&g, &part, reps),
                        flops,
                        bytes,
                    );
                }
            }
        }
        if winograd::applies(&s) {
            println!(
                "{:38} multiplies: direct {:.3} GMAC, F(2,3) {:.3} GMAC ({:.2}x fewer), F(4,3) {:.3} GMAC ({:.2}x fewer); GFLOP/s above count the direct form's",
                "",
                s.macs() as f64 / 1e9,
                Tile::F2.macs(&s) as f64 / 1e9,
                s.macs() as f64 / Tile::F2.macs(&s) as f64,
                Tile::F4.macs(&s) as f64 / 1e9,
                s.macs() as f64 / Tile::F4.macs(&s) as f64
            );
        }
        if let Some(f) = s.cost {
            // the same layer as the model runs it: factored by view (GFLOP/s of the dense equivalent)
            let name = format!("{} factored", &name[..3]);
            let cw = costconv::CostWeights::upload(
                &g,
                "w",
                s.cout,
                f,
                &vec![0.001; (s.cout * s.cin * 27) as usize],
                &vec![0.0; s.cout as usize],
            )
            .unwrap();
            let maps = buf(costconv::maps_len(&s));
            let st = costconv::record(
                &g,
                &name,
                &s,
                &cw,
                (&i).into(),
                (&maps).into(),
                (&o).into(),
                Epilogue::new(true, None),
            )
            .unwrap();
            row(
                &format!("{name} (dense-equiv.)"),
                median_ms(&g, &st, reps),
                2.0 * s.macs() as f64,
                4.0 * (s.in_len() + s.out_len() + 2 * costconv::maps_len(&s)) as f64,
            );
        }
    }
    let deconv = |l: u32| match spec.shape(topology::layer(l), h, w) {
        Shape::Deconv(s) => (label(l), s),
        Shape::Conv(_) => unreachable!("l{l} is a transposed conv"),
    };
    let dcases = [35, 36, 37].map(deconv);
    for (name, s) in dcases {
        let name = name.as_str();
        if !wanted(name) {
            continue;
        }
        let (i, o) = (buf(s.in_len()), buf(s.out_len()));
        // the default output-channel block, and for the multi-channel layers both blocks
        let blocks: &[Option<u32>] = if s.cout > 4 {
            &[None, Some(8), Some(16)]
        } else {
            &[None]
        };
        for &block in blocks {
            let wts = deconv3d::upload_blocked(
                &g,
                "w",
                &s,
                &vec![0.001; (s.cout * s.cin * 27) as usize],
                &vec![0.0; s.cout as usize],
                block,
            )
            .unwrap();
            let tag = block.map_or(String::new(), |b| format!(" ocb{b}"));
            for (elem, suffix) in storages(&g) {
                let (ti, to) = (tensor(&i, elem), tensor(&o, elem));
                let st =
                    deconv3d::record(&g, name, &s, &wts, ti, None, to, Epilogue::new(true, None))
                        .unwrap();
                row(
                    &format!("{name}{tag}{suffix}"),
                    median_ms(&g, &st, reps),
                    2.0 * s.macs() as f64,
                    elem as f64 * (s.in_len() + s.out_len()) as f64,
                );
            }
        }
    }
    // l37 fused with the soft-argmin (what the engine runs)
    let fs = soft_argmin::FusedShape {
        cin: 32,
        din: 96,
        hin: h / 2,
        win: w / 2,
        ho: h,
        wo: w,
    };
    let (i, wt, b) = (buf(96 * 32 * (h / 2 * w / 2) as u64), buf(32 * 27), buf(1));
    let (stt, o, cf) = (
        buf(fs.state_bytes() / 4),
        buf((h * w) as u64),
        buf((h * w) as u64),
    );
    let st = soft_argmin::record_fused(
        &g,
        "l37+soft-argmin fused",
        &fs,
        (&i).into(),
        &wt,
        &b,
        (&stt).into(),
        (&o).into(),
        (&cf).into(),
    )
    .unwrap();
    row(
        "l37+soft-argmin fused 32->1",
        median_ms(&g, &st, reps),
        2.0 * fs.macs() as f64,
        4.0 * (96 * 32 * (h / 2 * w / 2)) as f64,
    );
    // LiDAR maps, CCVNorm (l21 size), soft-argmin
    let sd = buf((h * w) as u64);
    let ls = lidar::LevelShape {
        h,
        w,
        f: 4,
        nlevel: 192,
    };
    let cond = buf(ls.categorical_words());
    let st = lidar::record(&g, "M4", &ls, false, (&sd).into(), (&cond).into()).unwrap();
    row(
        "lidar map M4 (categorical)",
        median_ms(&g, &[st], reps),
        0.0,
        4.0 * (h * w) as f64,
    );
    let cs = ccv::CcvShape {
        c: 64,
        dc: 48,
        h: h / 4,
        w: w / 4,
        nw: ls.nw(),
    };
    for (mode, n) in [
        (ccv::Mode::Hierarchical, 8 * 64 * 48),
        (ccv::Mode::Categorical, 2 * 64 * 48 * 49),
        (ccv::Mode::Continuous, 4 * 64 * 48),
    ] {
        let tb = buf(n);
        let x = buf(cs.len());
        let sk = buf(cs.len());
        let cb = if mode == ccv::Mode::Continuous {
            buf(((h / 4) * (w / 4)) as u64)
        } else {
            cond.clone()
        };
        let st = ccv::record(
            &g,
            "ccv",
            mode,
            &cs,
            (&cb).into(),
            &tb,
            Some((&sk).into()),
            (&x).into(),
            true,
        )
        .unwrap();
        row(
            &format!("ccvnorm {mode:?} l21 (+relu+skip)"),
            median_ms(&g, &st, reps),
            0.0,
            12.0 * cs.len() as f64,
        );
    }
    // CCVNorm fused into the conv epilogue: l24 (stride 2, conditioned at 1/8) with and without it
    let l8 = lidar::LevelShape {
        h,
        w,
        f: 8,
        nlevel: 192,
    };
    let cond8 = buf(l8.categorical_words());
    g.run(&[lidar::record(&g, "M8", &l8, false, (&sd).into(), (&cond8).into()).unwrap()])
        .unwrap();
    let s24 = conv3d::Conv3dShape {
        cin: 64,
        cout: 64,
        din: 48,
        hin: h / 4,
        win: w / 4,
        stride: 2,
        cost: None,
    };
    let w24 = conv3d::Conv3dWeights::upload(
        &g,
        "w",
        &s24,
        &vec![0.001; (64 * 64 * 27) as usize],
        &vec![0.0; 64],
    )
    .unwrap();
    let (i24, o24, t24) = (buf(s24.in_len()), buf(s24.out_len()), buf(8 * 64 * 24));
    let cells = (h / 8) * (w / 8);
    let sums = buf(ccv::hier_sums_bytes(64, cells as u64) / 4);
    for fused in [false, true] {
        let prep = ccv::record_hier_prep(
            &g,
            "l24.binsums",
            64,
            24,
            cells,
            l8.nw(),
            (&cond8).into(),
            &t24,
            (&sums).into(),
        )
        .unwrap();
        let f = ccv::Fused {
            mode: ccv::Mode::Hierarchical,
            nw: cells,
            cond: (&sums).into(),
            tables: &t24,
        };
        let name = if fused {
            "l24 conv3d s2 + CCVNorm hier fused"
        } else {
            "l24 conv3d s2 + BN (GC-Net form)"
        };
        let st = conv3d::record(
            &g,
            name,
            &s24,
            &w24,
            (&i24).into(),
            None,
            (&o24).into(),
            Epilogue::new(true, fused.then_some(&f)),
        )
        .unwrap();
        // the fused form includes the per-cell bin sums it reads
        let st: Vec<Step> = if fused {
            std::iter::once(prep).chain(st).collect()
        } else {
            st
        };
        row(
            name,
            median_ms(&g, &st, reps),
            2.0 * s24.macs() as f64,
            4.0 * (s24.in_len() + s24.out_len()) as f64,
        );
    }
    let ss = soft_argmin::SoftArgminShape {
        d: 192,
        h,
        w,
        ho: h,
        wo: w,
    };
    let (c, stt, o, cf) = (
        buf(192 * (h * w) as u64),
        buf(soft_argmin::state_bytes(&ss) / 4),
        buf((h * w) as u64),
        buf((h * w) as u64),
    );
    let st = soft_argmin::record(
        &g,
        "sa",
        &ss,
        (&c).into(),
        (&stt).into(),
        (&o).into(),
        (&cf).into(),
    )
    .unwrap();
    row(
        "soft-argmin 192 levels",
        median_ms(&g, &st, reps),
        0.0,
        4.0 * 192.0 * (h * w) as f64,
    );
}
