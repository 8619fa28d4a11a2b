//! The Winograd conv3d in its three forms, F(2x2x2, 3x3x3) in one pass (kernels::winograd) and in
//! three (kernels::winograd_split), and F(4x4x4, 3x3x3) in three (and the 2D tower's 3x3 convs in
//! F(4x4, 3x3), kernels::conv2d's Winograd form), against the plain CPU reference conv (and CCVNorm) on lavapipe or the
//! GPU present: seeded random inputs, odd sizes (ragged tiles in every axis), outputs poisoned with
//! NaN, every tiling down to one tile (row) per dispatch, f16 storage, each fused epilogue.

mod common;

use ccvnorm::kernels::conv3d::Epilogue;
use ccvnorm::kernels::{
    ccvnorm as ccv, conv2d, conv3d, lidar, winograd, winograd_split, Kernels, TuneKey,
};
use ccvnorm::model::graph::{Graph, GraphOptions, Op};
use ccvnorm::model::{Engine, Frame};
use ccvnorm::reference as r;
use ccvnorm::tensorfile::read_f32;
use common::ccv as ccv_case;
use common::*;
use rand::Rng;
use std::path::Path;
use winograd_split::Tile;

fn shape(cin: u32, cout: u32, din: u32, hin: u32, win: u32) -> conv3d::Conv3dShape {
    conv3d::Conv3dShape {
        cin,
        cout,
        din,
        hin,
        win,
        stride: 1,
        cost: None,
    }
}

/// Every form: the one-pass kernel and the three passes with F(2,3) and F(4,3) tiles.
const FORMS: [u32; 3] = [winograd::FORM, winograd_split::FORM, winograd_split::FORM4];

/// The weights of `form`.
fn upload_form(
    g: &Kernels,
    form: u32,
    s: &conv3d::Conv3dShape,
    w: &[f32],
    b: &[f32],
) -> ccvnorm::kernels::PackedConv {
    Tile::of_form(form)
        .unwrap_or(Tile::F2)
        .upload(g, "wino", s.cout, s.cin, w, b)
        .unwrap()
}

/// Records `s` in a form (the three-pass one allocating its own scratch).
#[allow(clippy::too_many_arguments)]
fn record_form(
    form: u32,
    g: &Kernels,
    label: &str,
    s: &conv3d::Conv3dShape,
    w: &ccvnorm::kernels::PackedConv,
    input: ccvnorm::kernels::TRef<'_>,
    skip: Option<ccvnorm::kernels::TRef<'_>>,
    out: ccvnorm::kernels::TRef<'_>,
    relu: bool,
    ccv: Option<&ccv::Fused<'_>>,
    relu_after: bool,
) -> ccvnorm::error::Result<Vec<ccvnorm::kernels::Step>> {
    match Tile::of_form(form) {
        None => winograd::record(g, label, s, w, input, skip, out, relu, ccv, relu_after),
        Some(tile) => winograd_split::record(
            g, label, s, w, tile, input, skip, out, relu, ccv, relu_after, None,
        ),
    }
}

/// Dispatches per slab of a form.
fn passes(form: u32) -> usize {
    if form == winograd::FORM {
        1
    } else {
        3
    }
}

/// Checks `s` in every form; returns the slab counts.
fn check_both(
    g: &Kernels,
    seed: u64,
    s: conv3d::Conv3dShape,
    (relu, with_skip, relu_after, half): (bool, bool, bool, bool),
) -> [usize; 3] {
    FORMS.map(|form| check(g, form, seed, s, relu, with_skip, relu_after, half))
}

/// `relu_after`: the ReLU after the skip add; `half`: input, skip and output stored as f16. Returns
/// the number of slabs.
#[allow(clippy::too_many_arguments)]
fn check(
    g: &Kernels,
    form: u32,
    seed: u64,
    s: conv3d::Conv3dShape,
    relu: bool,
    with_skip: bool,
    relu_after: bool,
    half: bool,
) -> usize {
    let mut rg = rng(seed);
    let x = f16_round(half, randn(&mut rg, s.in_len() as usize, 1.0));
    let w = randn(&mut rg, (s.cout * s.cin * 27) as usize, 0.2);
    let b = randn(&mut rg, s.cout as usize, 0.5);
    let (mut want, _, _, _) = r::conv3d(
        &x,
        s.cin as usize,
        s.din as usize,
        s.hin as usize,
        s.win as usize,
        &w,
        &b,
        s.cout as usize,
        1,
    );
    let skip = f16_round(half, randn(&mut rg, want.len(), 1.0));
    for (i, v) in want.iter_mut().enumerate() {
        if relu && !relu_after {
            *v = v.max(0.0);
        }
        if with_skip {
            *v += skip[i];
        }
        if relu && relu_after {
            *v = v.max(0.0);
        }
    }
    let xb = upload_t(g, "x", &x, half);
    let sb = upload_t(g, "skip", &skip, half);
    let ob = poisoned_t(g, "out", want.len(), half);
    let wts = upload_form(g, form, &s, &w, &b);
    let steps = record_form(
        form,
        g,
        "winograd",
        &s,
        &wts,
        tref(&xb, half),
        with_skip.then_some(tref(&sb, half)),
        tref(&ob, half),
        relu,
        None,
        relu_after,
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = read_t(g, &ob, want.len(), half);
    let slabs = steps.len() / passes(form);
    assert_close(
        &format!("winograd form {form} {s:?} f16 {half} ({slabs} slabs)"),
        &got,
        &want,
        1e-4,
        rtol_t(half, 1e-4),
        if half { 1e-3 } else { 1e-5 },
    );
    slabs
}

#[test]
fn winograd_odd_sizes_relu_skip() {
    let g = gpu();
    // ragged tiles along D, H and W; one channel block and a ragged one (11 of 16)
    check_both(&g, 1, shape(5, 11, 7, 9, 13), (true, true, false, false));
    check_both(&g, 2, shape(3, 3, 2, 2, 3), (false, false, false, false));
    // more tiles than one workgroup across the plane (3 x 35), two channel blocks, 8 | cout
    check_both(&g, 3, shape(16, 16, 5, 6, 70), (true, false, false, false));
    // the residual-tail order: ReLU after the add
    check_both(&g, 4, shape(4, 9, 3, 5, 4), (true, true, true, false));
    // one slice and one row: half of each tile is outside
    check_both(&g, 5, shape(6, 5, 1, 1, 9), (true, true, false, false));
    // three output-channel blocks of 16 and more than two workgroups of tiles (17 x 5 x 4 = 340
    // tiles: the products' last workgroup only partly live)
    check_both(&g, 10, shape(7, 40, 8, 10, 33), (true, true, false, false));
}

#[test]
fn winograd_f16_storage() {
    let g = gpu();
    if !g.shader_f16 {
        // the f16 variants need SHADER_F16; the f32 tests above still run
        eprintln!("adapter without SHADER_F16: f16 variant not run");
        return;
    }
    check_both(&g, 6, shape(7, 10, 5, 7, 11), (true, true, false, true));
}

#[test]
fn winograd_every_tiling() {
    // one output slice pair of 4 channels x 5 x 7 is 560 B of f32 output and the input window of
    // 4 slices x 6 channels 3.4 KiB: from 64 KiB (one dispatch) down to one tile per dispatch
    let s = shape(6, 4, 9, 5, 7);
    let mut counts = Vec::new();
    for cap in [64 << 10, 8192, 6144, 4096] {
        counts.push(check(
            &gpu_with(Some(cap)),
            winograd::FORM,
            7,
            s,
            true,
            true,
            false,
            false,
        ));
    }
    assert_eq!(counts[0], 1, "{counts:?}");
    assert_eq!(
        *counts.last().unwrap(),
        5,
        "{counts:?}: one tile per dispatch"
    );
    assert!(counts.windows(2).all(|c| c[0] <= c[1]), "{counts:?}");
    // even D, unaligned window starts
    check(
        &gpu_with(Some(4096)),
        winograd::FORM,
        8,
        shape(3, 5, 8, 3, 9),
        true,
        false,
        false,
        false,
    );
}

#[test]
fn winograd_split_every_tiling() {
    // the three-pass form's slabs are runs of tile rows (5 D tiles x 3 H tiles = 15); its scratch per
    // row is 64 x 6 x 4 tiles x 4 B = 6 KiB of transformed input and 64 x 16 (4 channels padded to
    // 16) x 4 x 4 B = 16 KiB of products: from one dispatch per pass down to one tile row per slab
    let s = shape(6, 4, 9, 5, 7);
    let split = winograd_split::FORM;
    let mut counts = Vec::new();
    for cap in [1 << 20, 96 << 10, 48 << 10, 16 << 10] {
        counts.push(check(
            &gpu_with(Some(cap)),
            split,
            7,
            s,
            true,
            true,
            false,
            false,
        ));
    }
    assert_eq!(counts[0], 1, "{counts:?}");
    assert_eq!(
        *counts.last().unwrap(),
        15,
        "{counts:?}: one tile row per slab"
    );
    assert!(counts.windows(2).all(|c| c[0] <= c[1]), "{counts:?}");
    // slabs that start and end inside a D tile (rows of 3 H tiles; 2 rows a slab), even D, f16
    check(
        &gpu_with(Some(32 << 10)),
        split,
        8,
        shape(3, 5, 8, 5, 9),
        true,
        true,
        true,
        false,
    );
    let g = gpu_with(Some(32 << 10));
    if g.shader_f16 {
        check(&g, split, 9, shape(3, 5, 8, 5, 9), true, true, false, true);
    }
}

#[test]
fn winograd_f4_every_tiling() {
    // F(4,3) tiles: 3 D tiles x 2 H tiles = 6 tile rows of 4 tiles (W = 14: the last ragged); per
    // row 216 x 6 x 4 x 4 B = 20 KiB of transformed input and 216 x 16 (4 channels padded to 16) x
    // 4 x 4 B = 54 KiB of products: from one dispatch per pass down to one tile row per slab
    let s = shape(6, 4, 9, 5, 14);
    let f4 = winograd_split::FORM4;
    let counts: Vec<usize> = [1 << 20, 256 << 10, 128 << 10, 64 << 10]
        .into_iter()
        .map(|cap| check(&gpu_with(Some(cap)), f4, 7, s, true, true, false, false))
        .collect();
    assert_eq!(counts, [1, 2, 3, 6], "slabs per binding limit");
    // slabs of 3 rows (165 KiB of products) that start and end inside a D tile, ReLU after the add;
    // f16 storage
    let g = gpu_with(Some(192 << 10));
    assert_eq!(
        check(&g, f4, 8, shape(3, 5, 8, 5, 14), true, true, true, false),
        2
    );
    if g.shader_f16 {
        check(&g, f4, 9, shape(3, 5, 8, 5, 14), true, true, false, true);
    }
}

#[test]
fn winograd_multiply_count() {
    let s = shape(64, 64, 48, 32, 64);
    assert_eq!(Tile::F2.macs(&s) * 27, s.macs() * 8);
    // odd sizes count whole tiles
    let s = shape(2, 3, 3, 3, 3);
    assert_eq!(Tile::F2.macs(&s), 2 * 2 * 2 * 64 * 6);
    assert_eq!(Tile::F4.macs(&s), 216 * 6);
    let s = shape(64, 64, 48, 32, 64);
    assert_eq!(Tile::F4.macs(&s) * 8, s.macs());
}

#[test]
fn tuner_form_selects_winograd_only_for_stride1_stored_inputs() {
    let io = Default::default();
    let k = conv3d::tune_key(&shape(16, 16, 4, 8, 8), 16, io);
    assert!(k.candidates().contains(&winograd::FORM));
    assert!(k.candidates().contains(&winograd_split::FORM));
    assert!(k.candidates().contains(&winograd_split::FORM4));
    // untuned layers take the form winograd::default_form says: direct for this small one, the
    // three-pass form with F(4,3) tiles for a large one, with F(2,3) tiles for a wide one of few
    // tiles
    assert_eq!(winograd::default_form(16, 4, 8, 8), None);
    assert_eq!(k.default_row_block(), k.direct_row_block());
    let big = conv3d::tune_key(&shape(16, 16, 48, 32, 64), 16, io);
    assert_eq!(big.default_row_block(), winograd_split::FORM4);
    let wide = conv3d::tune_key(&shape(128, 128, 6, 4, 8), 16, io);
    assert_eq!(wide.default_row_block(), winograd_split::FORM);
    let s2 = conv3d::Conv3dShape {
        stride: 2,
        ..shape(16, 16, 4, 8, 8)
    };
    let cost = conv3d::Conv3dShape {
        cost: Some(8),
        ..shape(16, 16, 4, 8, 8)
    };
    for s in [s2, cost, shape(16, 16, 1, 8, 8)] {
        let k = conv3d::tune_key(&s, 16, io);
        assert!(!k.candidates().contains(&winograd::FORM), "{s:?}");
        assert!(!k.candidates().contains(&winograd_split::FORM), "{s:?}");
        assert!(!k.candidates().contains(&winograd_split::FORM4), "{s:?}");
        assert_ne!(k.default_row_block(), winograd::FORM, "{s:?}");
    }
    assert!(matches!(k, TuneKey::Conv3d { .. }));
}

/// conv2d 3x3 stride 1 in `form` against the CPU reference conv2d, both images of the batch, the
/// epilogue `ep` (ReLU, residual add, ReLU after the add); the number of slabs per image.
fn check_conv2d_form(
    g: &Kernels,
    form: conv2d::Form,
    seed: u64,
    s: conv2d::Conv2dShape,
    ep: conv2d::Epilogue,
) -> usize {
    let Conv2dCase { x, w, b, res, want } = conv2d_case(seed, &s, ep);
    let xb = g.upload("x", &x).unwrap();
    let rb = g.upload("res", &res).unwrap();
    let ob = poisoned(g, "out", want.len());
    let wts = conv2d::upload(g, "c", &s, &w, &b).unwrap();
    let steps = conv2d::record_in(
        g,
        "conv2d",
        &s,
        &wts,
        (&xb).into(),
        ep.residual.then_some((&rb).into()),
        (&ob).into(),
        ep,
        form,
        None,
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = g.read_f32(&ob, 0, want.len()).unwrap();
    assert_close(
        &format!("conv2d {form:?} {s:?}"),
        &got,
        &want,
        1e-4,
        1e-4,
        1e-5,
    );
    steps.len() / s.n as usize
}

#[test]
fn winograd_plane_conv2d_odd_sizes_every_epilogue() {
    let g = gpu();
    let sh = |cin, cout, hin, win| conv2d::Conv2dShape {
        n: 2,
        cin,
        cout,
        hin,
        win,
        k: 3,
        stride: 1,
        pad: 1,
    };
    let eps = [
        conv2d::Epilogue::default(),
        conv2d::Epilogue {
            relu: true,
            ..Default::default()
        },
        conv2d::Epilogue {
            residual: true,
            relu_after: true,
            ..Default::default()
        },
        conv2d::Epilogue {
            relu: true,
            residual: true,
            ..Default::default()
        },
    ];
    // ragged last tiles along H and W (19 = 4 * 4 + 3, 23 = 5 * 4 + 3), channels not a multiple
    // of 4 or 16, a frame of one tile, and one smaller than a tile
    let shapes = [
        sh(5, 13, 19, 23),
        sh(17, 32, 9, 14),
        sh(16, 16, 4, 4),
        sh(3, 6, 3, 2),
    ];
    for (i, s) in shapes.into_iter().enumerate() {
        for (j, ep) in eps.into_iter().enumerate() {
            let seed = 100 + 10 * i as u64 + j as u64;
            // three passes per image in the Winograd form, one dispatch per block of 16 output
            // channels in the direct form
            assert_eq!(check_conv2d_form(&g, conv2d::Form::Plane, seed, s, ep), 3);
            let blocks = s.cout.div_ceil(16) as usize;
            assert_eq!(
                check_conv2d_form(&g, conv2d::Form::Direct, seed, s, ep),
                blocks
            );
        }
    }
}

#[test]
fn winograd_plane_conv2d_every_tiling() {
    // 19 x 23: 5 tile rows of 6 tiles; per row 36 x 7 x 8 x 4 B = 8 KiB of transformed input and
    // 36 x 16 (13 channels padded) x 8 x 4 B = 18 KiB of products: from one slab down to one row
    let s = conv2d::Conv2dShape {
        n: 2,
        cin: 7,
        cout: 13,
        hin: 19,
        win: 23,
        k: 3,
        stride: 1,
        pad: 1,
    };
    let ep = conv2d::Epilogue {
        residual: true,
        relu_after: true,
        ..Default::default()
    };
    let slabs: Vec<usize> = [1 << 20, 48 << 10, 24 << 10]
        .into_iter()
        .map(|cap| check_conv2d_form(&gpu_with(Some(cap)), conv2d::Form::Plane, 7, s, ep) / 3)
        .collect();
    assert_eq!(slabs, [1, 2, 5], "slabs per binding limit");
}

#[test]
fn winograd_plane_only_where_switched_on() {
    // Form::Auto: the direct form unless the library has the 2D Winograd form on, and then only for
    // wide convs of enough tiles
    let g = gpu();
    let s = |cin, hin, win| conv2d::Conv2dShape {
        n: 2,
        cin,
        cout: 16,
        hin,
        win,
        k: 3,
        stride: 1,
        pad: 1,
    };
    let io = Default::default();
    for on in [false, true] {
        g.set_winograd_2d(on);
        for (sh, wide) in [
            (s(16, 32, 64), true),
            (s(8, 32, 64), false),
            (s(16, 8, 8), false),
        ] {
            let n = (sh.cout * sh.cin * 9) as usize;
            let wt = conv2d::upload(&g, "c", &sh, &vec![0.01; n], &[0.0; 16]).unwrap();
            let need = conv2d::scratch_need(&g, &sh, &wt, conv2d::Form::Auto, io).unwrap();
            assert_eq!(need > 0, on && wide, "{sh:?}, on {on}");
            assert_eq!(conv2d::winograd_plane(&sh), wide, "{sh:?}");
        }
        // and the Auto form computes the conv either way
        let ep = conv2d::Epilogue {
            relu: true,
            ..Default::default()
        };
        let dispatches = check_conv2d_form(&g, conv2d::Form::Auto, 3, s(16, 17, 19), ep);
        assert_eq!(dispatches, if on { 3 } else { 1 }, "on {on}");
    }
    g.set_winograd_2d(false);
}

#[test]
fn direct_kernel_runs_when_the_form_is_winograd() {
    // conv3d::record on a layer whose tuned form is Winograd takes the direct default row block
    for form in FORMS {
        direct_under_form(form);
    }
}

fn direct_under_form(form: u32) {
    let g = gpu();
    let s = shape(8, 5, 4, 3, 6);
    g.set_row_block(conv3d::tune_key(&s, 16, Default::default()), Some(form));
    let mut rg = rng(9);
    let x = randn(&mut rg, s.in_len() as usize, 1.0);
    let w = randn(&mut rg, (s.cout * s.cin * 27) as usize, 0.2);
    let b = randn(&mut rg, s.cout as usize, 0.5);
    let want = r::conv3d(&x, 8, 4, 3, 6, &w, &b, 5, 1).0;
    let xb = g.upload("x", &x).unwrap();
    let ob = poisoned(&g, "out", want.len());
    let wts = conv3d::Conv3dWeights::upload(&g, "c", &s, &w, &b).unwrap();
    let st = conv3d::record(
        &g,
        "direct",
        &s,
        &wts,
        (&xb).into(),
        None,
        (&ob).into(),
        Epilogue::new(false, None),
    )
    .unwrap();
    g.run(&st).unwrap();
    let got = g.read_f32(&ob, 0, want.len()).unwrap();
    assert_close("direct under FORM", &got, &want, 1e-4, 1e-4, 1e-5);
}

/// A sparse LiDAR disparity map with valid, invalid and out-of-range points.
fn lidar_map(seed: u64, h: usize, w: usize) -> Vec<f32> {
    let mut rg = rng(seed);
    (0..h * w)
        .map(|i| {
            let u: f32 = rg.random();
            if i % 97 < 20 {
                0.0 // an invalid patch
            } else if u < 0.2 {
                rg.random::<f32>() * 200.0
            } else if u < 0.22 {
                400.0
            } else {
                0.0
            }
        })
        .collect()
}

/// Winograd conv + CCVNorm (each mode) + ReLU + skip against the reference conv then the reference
/// CCVNorm.
fn check_ccv(g: &Kernels, form: u32, seed: u64, mode: ccv::Mode, c: usize, level: u32) {
    let mut rg = rng(seed);
    let (hf, wf, nlevel) = (40usize, 56usize, 96usize);
    let sd = lidar_map(seed, hf, wf);
    let case = ccv_case::CcvCase::new(&mut rg, &sd, (hf, wf, nlevel), mode, c, level);
    let (h, w, dc, ls) = (case.h, case.w, case.dc, &case.ls);
    let sdb = g.upload("sd", &sd).unwrap();
    let continuous = case.continuous();
    let cond = case.cond_buffer(g);
    let cin = 3usize;
    let s = shape(cin as u32, c as u32, dc as u32, h as u32, w as u32);
    let x = randn(&mut rg, s.in_len() as usize, 1.0);
    let wt = randn(&mut rg, c * cin * 27, 0.3);
    let bias = randn(&mut rg, c, 0.5);
    let conv = r::conv3d(&x, cin, dc, h, w, &wt, &bias, c, 1).0;
    let skip = randn(&mut rg, conv.len(), 1.0);
    let want = case.reference(&conv, &skip);
    let hier = mode == ccv::Mode::Hierarchical;
    let packed = case.packed();
    let tb = g
        .upload(
            "tables",
            &if hier {
                ccv::hoist_hier_tables(&packed)
            } else {
                packed.clone()
            },
        )
        .unwrap();
    let tb_raw = g.upload("tables.raw", &packed).unwrap();
    let sums = poisoned(
        g,
        "sums",
        (ccv::hier_sums_bytes(c as u32, (h * w) as u64) / 4) as usize,
    );
    let mut steps =
        vec![lidar::record(g, "lidar", ls, continuous, (&sdb).into(), (&cond).into()).unwrap()];
    if hier {
        steps.push(
            ccv::record_hier_prep(
                g,
                "binsums",
                c as u32,
                dc as u32,
                (h * w) as u32,
                ls.nw(),
                (&cond).into(),
                &tb_raw,
                (&sums).into(),
            )
            .unwrap(),
        );
    }
    let fz = ccv::Fused {
        mode,
        nw: if hier { (h * w) as u32 } else { ls.nw() },
        cond: if hier { (&sums).into() } else { (&cond).into() },
        tables: &tb,
    };
    let xb = g.upload("x", &x).unwrap();
    let sb = g.upload("skip", &skip).unwrap();
    let ob = poisoned(g, "out", want.len());
    let wts = upload_form(g, form, &s, &wt, &bias);
    steps.extend(
        record_form(
            form,
            g,
            "winograd+ccv",
            &s,
            &wts,
            (&xb).into(),
            Some((&sb).into()),
            (&ob).into(),
            true,
            Some(&fz),
            false,
        )
        .unwrap(),
    );
    g.run(&steps).unwrap();
    let got = g.read_f32(&ob, 0, want.len()).unwrap();
    assert_close(
        &format!("winograd form {form} + ccvnorm {mode:?} level {level} {s:?}"),
        &got,
        &want,
        1e-4,
        1e-4,
        1e-5,
    );
}

#[test]
fn winograd_fused_ccvnorm_each_mode() {
    let g = gpu();
    for form in FORMS {
        check_ccv(&g, form, 20, ccv::Mode::Categorical, 5, 2);
        check_ccv(&g, form, 21, ccv::Mode::Hierarchical, 9, 3);
        check_ccv(&g, form, 22, ccv::Mode::Continuous, 6, 2);
    }
}

/// The whole model (the authors' widths, hierarchical CCVNorm) with every stride-1 conv3d in the
/// Winograd form: the disparity within 1e-3 px of the PyTorch fixture, as the direct form is.
#[test]
fn model_in_winograd_form_matches_fixture() {
    model_in_form(winograd::FORM);
}

#[test]
fn model_in_three_pass_winograd_form_matches_fixture() {
    model_in_form(winograd_split::FORM);
}

#[test]
fn model_in_three_pass_f4_winograd_form_matches_fixture() {
    model_in_form(winograd_split::FORM4);
}

#[test]
fn model_with_the_2d_winograd_form_matches_fixture() {
    // the 2D tower's wide 3x3 convs in F(4x4, 3x3) (opt-in), the 3D layers in their defaults
    model_in(None, true);
}

fn model_in_form(form: u32) {
    model_in(Some(form), false);
}

/// The authors'-widths fixture (categorical_hier, 50x90) with every stride-1 conv3d in `form` (None:
/// the defaults) and the 2D tower's convs in the Winograd form or not, within 1e-3 px.
fn model_in(form: Option<u32>, plane: bool) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/categorical_hier");
    let src = ccvnorm::model::weights::SafetensorsFile::open(&dir.join("inputs_50x90.safetensors"))
        .unwrap();
    let get = |n: &str, c: usize| {
        read_f32(&src, n, &[Some(1), Some(c), Some(50), Some(90)])
            .unwrap()
            .data
    };
    let (l, rr, ls, rs) = (
        get("left_rgb", 3),
        get("right_rgb", 3),
        get("left_sd", 1),
        get("right_sd", 1),
    );
    let exp =
        ccvnorm::model::weights::SafetensorsFile::open(&dir.join("expected_50x90.safetensors"))
            .unwrap();
    let want = read_f32(&exp, "disparity", &[Some(1), Some(1), Some(50), Some(90)])
        .unwrap()
        .data;
    let g = gpu();
    g.set_winograd_2d(plane);
    let mut e = Engine::from_file(g.clone(), &dir.join("weights.safetensors")).unwrap();
    let shapes: Vec<conv3d::Conv3dShape> = Graph::build(
        &e.spec,
        50,
        90,
        GraphOptions {
            in_place: true,
            fused_tail: false,
            half: false,
        },
    )
    .ops
    .iter()
    .filter_map(|op| match op {
        Op::Conv3d { s, .. } => Some(*s),
        _ => None,
    })
    .collect();
    // l20, l22, l23, l25, l26, l28, l29, l31, l32 (l31 and l32 share a shape)
    if let Some(form) = form {
        assert_eq!(winograd::select(&g, shapes, Default::default(), form), 9);
    }
    let f = Frame {
        width: 90,
        height: 50,
        left_rgb: &l,
        right_rgb: &rr,
        left_sd: Some(&ls),
        right_sd: Some(&rs),
    };
    let got = e.infer(&f).unwrap();
    let max = got
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    eprintln!("winograd model (form {form:?}, 2D Winograd {plane}): max abs error {max:e} px");
    assert_close("winograd model disparity", &got, &want, 1e-3, 0.0, 1e-5);
}

/// Where not even one tile row of a three-pass layer fits, the error names the limit that fails:
/// the input window against the storage-binding limit, or the scratch against its budget (it once
/// reported the scratch size whichever limit it was).
#[test]
fn winograd_split_names_the_limit_one_tile_row_exceeds() {
    let cap = 256 << 10;
    let g = gpu_with(Some(cap));
    let too_large = |s: &conv3d::Conv3dShape| -> (String, f64, f64, String) {
        match winograd_split::scratch_need(&g, s, Tile::F4, 16, (4, 4)) {
            Err(ccvnorm::error::GpuError::TooLarge {
                what,
                needed_mib,
                available_mib,
                detail,
            }) => (what, needed_mib, available_mib, detail),
            other => panic!("{s:?}: expected TooLarge, got {other:?}"),
        }
    };
    // the first tile row reads slices 0..5 of 16 x 8 x 256 f32 (640 KiB): the input window is the first limit
    // it exceeds (its scratch, 864 KiB, would not fit either)
    let (what, need, avail, detail) = too_large(&shape(16, 16, 8, 8, 256));
    assert!(what.contains("input window"), "{what}");
    assert_eq!(detail, "max storage binding");
    assert_eq!(avail, 0.25);
    assert!((need - 0.625).abs() < 0.01, "{need} MiB");
    // a 4-row frame: the windows fit (at most 6 slices of 16 x 4 x 128 f32, 192 KiB), the transformed input
    // of one tile row (216 positions x 16 channels x 32 tiles f32, 432 KiB) does not
    let (what, need, avail, detail) = too_large(&shape(16, 16, 8, 4, 128));
    assert!(what.contains("transformed-input scratch"), "{what}");
    assert_eq!(detail, "Winograd scratch budget");
    assert_eq!(avail, 0.25);
    assert!(need > 0.25, "{need} MiB");
    // and a layer that fits plans without error
    assert!(
        winograd_split::scratch_need(&g, &shape(16, 16, 8, 4, 32), Tile::F4, 16, (4, 4)).is_ok()
    );
}
