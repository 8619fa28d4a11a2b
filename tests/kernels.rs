//! Every kernel against its plain CPU reference on lavapipe (or the GPU present): seeded random inputs,
//! odd sizes, outputs poisoned with NaN, tolerance per element plus relative L2.

mod common;

use ccvnorm::kernels::conv3d::Epilogue;
use ccvnorm::kernels::Kernels;
use ccvnorm::kernels::{
    ccvnorm as ccv, conv2d, conv3d, costconv, deconv3d, lidar, peak, soft_argmin,
};
use ccvnorm::reference as r;
use common::ccv as ccv_case;
use common::*;
use rand::Rng;

fn check_conv2d(g: &Kernels, seed: u64, s: conv2d::Conv2dShape, ep: conv2d::Epilogue) {
    let Conv2dCase { x, w, b, res, want } = conv2d_case(seed, &s, ep);
    let xb = g.upload("x", &x).unwrap();
    let rb = g.upload("res", &res).unwrap();
    let ob = poisoned(g, "out", want.len());
    let wts = conv2d::upload(g, "c", &s, &w, &b).unwrap();
    let step = conv2d::record(
        g,
        "conv2d",
        &s,
        &wts,
        (&xb).into(),
        ep.residual.then_some((&rb).into()),
        (&ob).into(),
        ep,
    )
    .unwrap();
    g.run(&step).unwrap();
    let got = g.read_f32(&ob, 0, want.len()).unwrap();
    assert_close("conv2d", &got, &want, 1e-4, 1e-4, 1e-5);
}

#[test]
fn conv2d_5x5_stride2_fused_bn_relu() {
    let g = gpu();
    let s = conv2d::Conv2dShape {
        n: 2,
        cin: 4,
        cout: 13,
        hin: 19,
        win: 23,
        k: 5,
        stride: 2,
        pad: 2,
    };
    check_conv2d(
        &g,
        1,
        s,
        conv2d::Epilogue {
            relu: true,
            ..Default::default()
        },
    );
}

#[test]
fn conv2d_3x3_wide_rows_two_images_unaligned() {
    // 3x3 stride 1 runs as a one-slice conv3d per image: 37 columns take 8-wide rows (ragged), and the
    // second image starts at an unaligned offset (7*5*37*4 bytes)
    let g = gpu();
    let s = conv2d::Conv2dShape {
        n: 2,
        cin: 7,
        cout: 18,
        hin: 5,
        win: 37,
        k: 3,
        stride: 1,
        pad: 1,
    };
    assert!(conv2d::via_conv3d(&s));
    check_conv2d(
        &g,
        4,
        s,
        conv2d::Epilogue {
            relu: true,
            ..Default::default()
        },
    );
}

#[test]
fn conv2d_3x3_residual_block_tail() {
    let g = gpu();
    let s = conv2d::Conv2dShape {
        n: 2,
        cin: 10,
        cout: 10,
        hin: 11,
        win: 29,
        k: 3,
        stride: 1,
        pad: 1,
    };
    check_conv2d(
        &g,
        2,
        s,
        conv2d::Epilogue {
            relu: false,
            residual: true,
            relu_after: true,
        },
    );
    let s = conv2d::Conv2dShape {
        n: 1,
        cin: 3,
        cout: 5,
        hin: 7,
        win: 9,
        k: 3,
        stride: 1,
        pad: 1,
    };
    check_conv2d(&g, 3, s, conv2d::Epilogue::default());
}

fn check_conv3d(g: &Kernels, seed: u64, s: conv3d::Conv3dShape, relu: bool, with_skip: bool) {
    check_conv3d_t(g, seed, s, relu, with_skip, false);
}

/// `half`: the 3D input, skip and output are stored as f16 (the gathered cost-volume input, the 2D
/// features, stays f32).
fn check_conv3d_t(
    g: &Kernels,
    seed: u64,
    s: conv3d::Conv3dShape,
    relu: bool,
    with_skip: bool,
    half: bool,
) {
    let mut rg = rng(seed);
    let hin = half && s.cost.is_none();
    let x = f16_round(hin, randn(&mut rg, s.in_len() as usize, 1.0));
    let w = randn(&mut rg, (s.cout * s.cin * 27) as usize, 0.2);
    let b = randn(&mut rg, s.cout as usize, 0.5);
    let (vol, din) = match s.cost {
        Some(f) => (
            r::cost_volume(
                &x,
                f as usize,
                s.din as usize,
                s.hin as usize,
                s.win as usize,
            ),
            s.din,
        ),
        None => (x.clone(), s.din),
    };
    let (mut want, _, _, _) = r::conv3d(
        &vol,
        s.cin as usize,
        din as usize,
        s.hin as usize,
        s.win as usize,
        &w,
        &b,
        s.cout as usize,
        s.stride as usize,
    );
    let skip = f16_round(half, randn(&mut rg, want.len(), 1.0));
    for (i, v) in want.iter_mut().enumerate() {
        if relu {
            *v = v.max(0.0);
        }
        if with_skip {
            *v += skip[i];
        }
    }
    let xb = upload_t(g, "x", &x, hin);
    let sb = upload_t(g, "skip", &skip, half);
    let ob = poisoned_t(g, "out", want.len(), half);
    let wts = conv3d::Conv3dWeights::upload(g, "c", &s, &w, &b).unwrap();
    let steps = conv3d::record(
        g,
        "conv3d",
        &s,
        &wts,
        tref(&xb, hin),
        with_skip.then_some(tref(&sb, half)),
        tref(&ob, half),
        Epilogue::new(relu, None),
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = read_t(g, &ob, want.len(), half);
    assert_close(
        &format!("conv3d {s:?} f16 {half} ({} slabs)", steps.len()),
        &got,
        &want,
        1e-4,
        rtol_t(half, 1e-4),
        if half { 1e-3 } else { 1e-5 },
    );
}

#[test]
fn conv3d_stride1_relu_skip() {
    let g = gpu();
    let s = conv3d::Conv3dShape {
        cin: 5,
        cout: 11,
        din: 7,
        hin: 9,
        win: 13,
        stride: 1,
        cost: None,
    };
    check_conv3d(&g, 10, s, true, true);
    check_conv3d(&g, 11, conv3d::Conv3dShape { cout: 3, ..s }, false, false);
}

#[test]
fn conv3d_stride2_odd_sizes() {
    let g = gpu();
    let s = conv3d::Conv3dShape {
        cin: 6,
        cout: 9,
        din: 7,
        hin: 11,
        win: 15,
        stride: 2,
        cost: None,
    };
    check_conv3d(&g, 12, s, true, false);
}

#[test]
fn conv3d_row_blocked_wide_planes() {
    // stride 1 over 37 columns: 8 x positions per invocation (ragged last block); stride 2 with 20
    // output columns: 8 per invocation too (ragged: 8, 8, 4)
    let g = gpu();
    let s = conv3d::Conv3dShape {
        cin: 5,
        cout: 18,
        din: 3,
        hin: 4,
        win: 37,
        stride: 1,
        cost: None,
    };
    assert_eq!(conv3d::row_block(37), 8);
    check_conv3d(&g, 40, s, true, true);
    let s = conv3d::Conv3dShape {
        win: 39,
        stride: 2,
        ..s
    };
    assert_eq!(conv3d::row_block(20), 8);
    check_conv3d(&g, 41, s, true, false);
}

/// Planes with fewer blocks than one 64-lane workgroup run in workgroups of 8 to 32 lanes
/// (`kernels::plane_wg`): every output of such planes is written and right, for conv3d of both strides
/// and the transposed conv, at plane block counts of 1 to 33 (row blocks 1 to 8, ragged rows), into
/// poisoned outputs.
#[test]
fn small_planes_in_small_workgroups() {
    let g = gpu();
    for (i, &(hin, win)) in [
        (1u32, 1u32),
        (1, 2),
        (2, 5),
        (3, 7),
        (5, 9),
        (4, 16),
        (9, 11),
        (2, 33),
    ]
    .iter()
    .enumerate()
    {
        for stride in [1u32, 2] {
            let s = conv3d::Conv3dShape {
                cin: 5,
                cout: 7,
                din: 3,
                hin,
                win,
                stride,
                cost: None,
            };
            check_conv3d(&g, 700 + 10 * i as u64 + stride as u64, s, true, true);
        }
        let s = deconv3d::Deconv3dShape {
            cin: 6,
            cout: 5,
            din: 2,
            hin,
            win,
        };
        check_deconv(&g, 800 + i as u64, s, true, true);
    }
    assert_eq!(ccvnorm::kernels::plane_wg(1), 8);
    assert_eq!(ccvnorm::kernels::plane_wg(9), 16);
    assert_eq!(ccvnorm::kernels::plane_wg(33), 64);
    assert_eq!(ccvnorm::kernels::plane_wg(5000), 64);
}

#[test]
fn conv3d_cost_volume_gather() {
    let g = gpu();
    // D larger than W exercises the x < d border; stride 1 (l19) and stride 2 (l21)
    let s = conv3d::Conv3dShape {
        cin: 6,
        cout: 7,
        din: 19,
        hin: 5,
        win: 13,
        stride: 1,
        cost: Some(3),
    };
    check_conv3d(&g, 13, s, true, false);
    check_conv3d(
        &g,
        14,
        conv3d::Conv3dShape {
            stride: 2,
            cout: 10,
            ..s
        },
        true,
        false,
    );
}

#[test]
fn conv3d_weight_blocks_as_uniform_and_as_storage() {
    // one dispatch per block of 16 output channels; a block of up to 64 KiB (cin <= 37) is bound as
    // a uniform buffer, a larger one as a storage window of the same packing: both strides, both
    // against the CPU reference, the cost-volume gather too (cin = 2 feat)
    let g = gpu();
    let blk = |cin: u32| {
        conv3d::Conv3dWeights::upload(
            &g,
            "w",
            &conv3d::Conv3dShape {
                cin,
                cout: 20,
                din: 1,
                hin: 1,
                win: 1,
                stride: 1,
                cost: None,
            },
            &vec![0.5; (cin * 20 * 27) as usize],
            &[0.0; 20],
        )
        .unwrap()
        .block(&g, cin, 27, 1)
        .1
    };
    assert!(blk(37));
    assert!(!blk(38));
    for (i, cin) in [37u32, 38, 41].into_iter().enumerate() {
        for stride in [1u32, 2] {
            let s = conv3d::Conv3dShape {
                cin,
                cout: 20,
                din: 3,
                hin: 4,
                win: 6,
                stride,
                cost: None,
            };
            check_conv3d(
                &g,
                900 + 10 * i as u64 + stride as u64,
                s,
                stride == 1,
                true,
            );
        }
    }
    let s = conv3d::Conv3dShape {
        cin: 40,
        cout: 18,
        din: 7,
        hin: 3,
        win: 9,
        stride: 1,
        cost: Some(20),
    };
    check_conv3d(&g, 950, s, true, false);
}

#[test]
fn conv3d_tiled_under_small_binding_limit() {
    // 4 KiB bindings force many D slabs with unaligned starts
    let g = gpu_with(Some(4096));
    let s = conv3d::Conv3dShape {
        cin: 4,
        cout: 5,
        din: 9,
        hin: 5,
        win: 7,
        stride: 1,
        cost: None,
    };
    check_conv3d(&g, 15, s, true, true);
    check_conv3d(&g, 16, conv3d::Conv3dShape { stride: 2, ..s }, true, true);
    check_conv3d(
        &g,
        17,
        conv3d::Conv3dShape {
            cin: 4,
            din: 9,
            cost: Some(2),
            ..s
        },
        true,
        false,
    );
}

/// The factored cost-volume conv (l19 / l21 form) against the dense reference conv over the explicit
/// cost volume of spec §4.
fn check_costconv(g: &Kernels, seed: u64, s: conv3d::Conv3dShape, relu: bool) {
    check_costconv_t(g, seed, s, relu, false);
}

/// `half`: the output volume is stored as f16 (the features and maps stay f32).
fn check_costconv_t(g: &Kernels, seed: u64, s: conv3d::Conv3dShape, relu: bool, half: bool) {
    let f = s.cost.unwrap();
    let mut rg = rng(seed);
    let x = randn(&mut rg, s.in_len() as usize, 1.0);
    let w = randn(&mut rg, (s.cout * s.cin * 27) as usize, 0.2);
    let b = randn(&mut rg, s.cout as usize, 0.5);
    let vol = r::cost_volume(
        &x,
        f as usize,
        s.din as usize,
        s.hin as usize,
        s.win as usize,
    );
    let (mut want, _, _, _) = r::conv3d(
        &vol,
        s.cin as usize,
        s.din as usize,
        s.hin as usize,
        s.win as usize,
        &w,
        &b,
        s.cout as usize,
        s.stride as usize,
    );
    if relu {
        want.iter_mut().for_each(|v| *v = v.max(0.0));
    }
    assert!(costconv::fits(g, &s), "{s:?} fits the test device");
    let xb = g.upload("x", &x).unwrap();
    let maps = poisoned(g, "maps", costconv::maps_len(&s) as usize);
    let ob = poisoned_t(g, "out", want.len(), half);
    let wts = costconv::CostWeights::upload(g, "c", s.cout, f, &w, &b).unwrap();
    let steps = costconv::record(
        g,
        "costconv",
        &s,
        &wts,
        (&xb).into(),
        (&maps).into(),
        tref(&ob, half),
        Epilogue::new(relu, None),
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = read_t(g, &ob, want.len(), half);
    assert_close(
        &format!("costconv {s:?} f16 {half} ({} steps)", steps.len()),
        &got,
        &want,
        1e-4,
        rtol_t(half, 1e-4),
        if half { 1e-3 } else { 1e-5 },
    );
}

#[test]
fn costconv_matches_dense_conv_over_cost_volume() {
    let g = gpu();
    // D larger than W (the x < d border), odd H and W, cout not a multiple of 4
    let s = conv3d::Conv3dShape {
        cin: 10,
        cout: 7,
        din: 19,
        hin: 5,
        win: 13,
        stride: 1,
        cost: Some(5),
    };
    check_costconv(&g, 30, s, true);
    check_costconv(
        &g,
        31,
        conv3d::Conv3dShape {
            stride: 2,
            cout: 18,
            ..s
        },
        false,
    );
    // even sizes as in the model, D < W, odd D with stride 2
    let s = conv3d::Conv3dShape {
        cin: 6,
        cout: 16,
        din: 9,
        hin: 8,
        win: 22,
        stride: 2,
        cost: Some(3),
    };
    check_costconv(&g, 32, s, true);
    check_costconv(
        &g,
        33,
        conv3d::Conv3dShape {
            stride: 1,
            cout: 5,
            ..s
        },
        true,
    );
}

#[test]
fn costconv_weight_blocks_as_uniform_and_as_storage() {
    // one prep dispatch per (tap row, sub-map, block of 16 output channels): its weights as a
    // uniform window up to 113 channels per view, as a storage window beyond
    let g = gpu();
    assert!(costconv::uniform_blocks(&g, 113, 16));
    assert!(!costconv::uniform_blocks(&g, 114, 16));
    for (seed, f) in [(36, 113u32), (37, 114)] {
        let s = conv3d::Conv3dShape {
            cin: 2 * f,
            cout: 20,
            din: 6,
            hin: 3,
            win: 5,
            stride: 1,
            cost: Some(f),
        };
        check_costconv(&g, seed, s, true);
    }
}

#[test]
fn costconv_tiled_under_small_binding_limit() {
    // 8 KiB bindings: the output in many D slabs, map windows with unaligned starts
    let g = gpu_with(Some(8192));
    let s = conv3d::Conv3dShape {
        cin: 4,
        cout: 5,
        din: 11,
        hin: 5,
        win: 7,
        stride: 1,
        cost: Some(2),
    };
    check_costconv(&g, 34, s, true);
    check_costconv(&g, 35, conv3d::Conv3dShape { stride: 2, ..s }, true);
}

fn check_deconv(g: &Kernels, seed: u64, s: deconv3d::Deconv3dShape, relu: bool, with_skip: bool) {
    check_deconv_t(g, seed, s, relu, with_skip, false);
}

/// `half`: input, skip and output stored as f16.
fn check_deconv_t(
    g: &Kernels,
    seed: u64,
    s: deconv3d::Deconv3dShape,
    relu: bool,
    with_skip: bool,
    half: bool,
) {
    check_deconv_blocked(g, seed, s, (relu, with_skip, half), None);
}

/// `block`: the output-channel block of the weights (`deconv3d::upload_blocked`), else the default.
fn check_deconv_blocked(
    g: &Kernels,
    seed: u64,
    s: deconv3d::Deconv3dShape,
    (relu, with_skip, half): (bool, bool, bool),
    block: Option<u32>,
) {
    let mut rg = rng(seed);
    let x = f16_round(half, randn(&mut rg, s.in_len() as usize, 1.0));
    let w = randn(&mut rg, (s.cout * s.cin * 27) as usize, 0.3);
    let b = randn(&mut rg, s.cout as usize, 0.5);
    let mut want = r::deconv3d(
        &x,
        s.cin as usize,
        s.din as usize,
        s.hin as usize,
        s.win as usize,
        &w,
        &b,
        s.cout as usize,
    );
    let skip = f16_round(half, randn(&mut rg, want.len(), 1.0));
    for (i, v) in want.iter_mut().enumerate() {
        if relu {
            *v = v.max(0.0);
        }
        if with_skip {
            *v += skip[i];
        }
    }
    let xb = upload_t(g, "x", &x, half);
    let sb = upload_t(g, "skip", &skip, half);
    let ob = poisoned_t(g, "out", want.len(), half);
    let wts = deconv3d::upload_blocked(g, "d", &s, &w, &b, block).unwrap();
    let steps = deconv3d::record(
        g,
        "deconv3d",
        &s,
        &wts,
        tref(&xb, half),
        with_skip.then_some(tref(&sb, half)),
        tref(&ob, half),
        Epilogue::new(relu, None),
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = read_t(g, &ob, want.len(), half);
    assert_close(
        &format!("deconv3d {s:?} f16 {half} ({} slabs)", steps.len()),
        &got,
        &want,
        1e-4,
        rtol_t(half, 1e-4),
        if half { 1e-3 } else { 1e-5 },
    );
}

#[test]
fn deconv3d_gather_matches_scatter() {
    let g = gpu();
    let s = deconv3d::Deconv3dShape {
        cin: 6,
        cout: 5,
        din: 3,
        hin: 5,
        win: 7,
    };
    check_deconv(&g, 20, s, true, true);
    check_deconv(
        &g,
        21,
        deconv3d::Deconv3dShape { cout: 1, ..s },
        false,
        false,
    );
    check_deconv(
        &g,
        22,
        deconv3d::Deconv3dShape {
            cin: 9,
            cout: 12,
            din: 1,
            hin: 1,
            win: 3,
        },
        true,
        false,
    );
}

#[test]
fn deconv3d_row_blocked_wide_planes() {
    // win >= 16 takes the 8-wide row blocking; 18 and 21 leave ragged blocks at the right edge
    let g = gpu();
    check_deconv(
        &g,
        24,
        deconv3d::Deconv3dShape {
            cin: 5,
            cout: 6,
            din: 2,
            hin: 3,
            win: 18,
        },
        true,
        true,
    );
    check_deconv(
        &g,
        25,
        deconv3d::Deconv3dShape {
            cin: 3,
            cout: 17,
            din: 3,
            hin: 2,
            win: 21,
        },
        false,
        false,
    );
}

#[test]
fn deconv3d_eight_wide_blocks_for_halving_layers() {
    // win >= 32 takes 8 x positions per invocation in blocks of 16 output channels (the default) and
    // of 8; 35 leaves a ragged block, cout 10 a partial channel block
    let g = gpu();
    let s = deconv3d::Deconv3dShape {
        cin: 12,
        cout: 10,
        din: 2,
        hin: 3,
        win: 35,
    };
    assert_eq!(deconv3d::row_block(8, s.win), 8);
    assert_eq!(deconv3d::row_block(16, s.win), 8);
    check_deconv(&g, 26, s, true, true);
    check_deconv_blocked(&g, 31, s, (true, false, false), Some(8));
    // 16-channel blocks (cout >= cin) over >= 32 columns take 8 x positions too
    let s = deconv3d::Deconv3dShape {
        cin: 5,
        cout: 18,
        din: 2,
        hin: 2,
        win: 33,
    };
    assert_eq!(deconv3d::row_block(16, s.win), 8);
    check_deconv(&g, 30, s, true, false);
}

#[test]
fn deconv3d_weight_blocks_as_uniform_and_as_storage() {
    // weight blocks of up to 64 KiB are bound as uniform buffers (16-channel blocks: cin <= 128);
    // beyond that, as storage windows of the same packing; both against the CPU reference
    let g = gpu();
    assert!(deconv3d::uniform_weights(&g, 128, 16));
    assert!(!deconv3d::uniform_weights(&g, 129, 16));
    assert!(deconv3d::uniform_weights(&g, 256, 8));
    let s = deconv3d::Deconv3dShape {
        cin: 131,
        cout: 20,
        din: 2,
        hin: 3,
        win: 5,
    };
    check_deconv(&g, 32, s, true, true);
    check_deconv(
        &g,
        33,
        deconv3d::Deconv3dShape { cin: 128, ..s },
        false,
        true,
    );
    check_deconv_blocked(&g, 34, s, (true, false, false), Some(8));
    // the one-output-channel kernel: all its weights in one window, up to 604 input channels
    assert!(deconv3d::c1_uniform(&g, 604));
    assert!(!deconv3d::c1_uniform(&g, 608));
    for (seed, cin) in [(35, 604), (36, 608)] {
        let s = deconv3d::Deconv3dShape {
            cin,
            cout: 1,
            din: 1,
            hin: 2,
            win: 9,
        };
        check_deconv(&g, seed, s, false, false);
    }
}

#[test]
fn deconv3d_one_output_channel() {
    // l37's form: one output channel, cin a multiple of 4 (vec4 over input channels); 19 columns take
    // 4-wide rows with a ragged block, 7 columns one per invocation, and 3 KiB bindings force slabs
    assert_eq!(deconv3d::row_block(1, 19), 4);
    assert_eq!(deconv3d::row_block(1, 7), 1);
    let s = deconv3d::Deconv3dShape {
        cin: 8,
        cout: 1,
        din: 3,
        hin: 4,
        win: 19,
    };
    check_deconv(&gpu(), 27, s, false, false);
    check_deconv(
        &gpu(),
        28,
        deconv3d::Deconv3dShape { win: 7, ..s },
        true,
        false,
    );
    check_deconv(
        &gpu_with(Some(3072)),
        29,
        deconv3d::Deconv3dShape { hin: 2, ..s },
        false,
        false,
    );
}

#[test]
fn deconv3d_tiled_under_small_binding_limit() {
    let g = gpu_with(Some(4096));
    check_deconv(
        &g,
        23,
        deconv3d::Deconv3dShape {
            cin: 4,
            cout: 6,
            din: 5,
            hin: 3,
            win: 5,
        },
        true,
        true,
    );
}

/// A sparse disparity map with the spec's edge cases.
fn lidar_map(seed: u64, h: usize, w: usize) -> Vec<f32> {
    let mut rg = rng(seed);
    let mut sd = vec![0f32; h * w];
    for v in sd.iter_mut() {
        let u: f32 = rg.random();
        *v = if u < 0.15 {
            rg.random::<f32>() * 200.0 // sub-pixel valid values
        } else if u < 0.17 {
            (2 * rg.random_range(0..100) + 1) as f32 // exactly odd integers: binless
        } else if u < 0.18 {
            383.0 + rg.random::<f32>() * 50.0 // beyond the last bin
        } else if u < 0.19 {
            (2 * rg.random_range(0..100)) as f32 // exactly even: bin centre
        } else if u < 0.20 {
            -rg.random::<f32>() // negative = invalid
        } else {
            0.0
        };
    }
    // an all-invalid 32x32 block
    for y in 0..32.min(h) {
        for x in 0..32.min(w) {
            sd[y * w + x] = 0.0;
        }
    }
    // a 4x4 block of only odd integers (binless cell) and a multi-hot block
    for y in 32..36 {
        for x in 0..4 {
            sd[y * w + x] = if (x + y) % 2 == 0 { 5.0 } else { 0.0 };
            sd[y * w + x + 4] = [3.0, 40.2, 41.0, 120.7][x] * if y % 2 == 0 { 1.0 } else { 0.0 };
        }
    }
    sd
}

#[test]
fn lidar_maps_match_cascaded_maxpool() {
    let g = gpu();
    let (h, w, nlevel) = (64usize, 96usize, 192u32);
    let sd = lidar_map(30, h, w);
    let sdb = g.upload("sd", &sd).unwrap();
    for level in 1..=5u32 {
        let s = lidar::LevelShape {
            h: h as u32,
            w: w as u32,
            f: 1 << level,
            nlevel,
        };
        let cb = g.storage("cond", s.categorical_words() * 4).unwrap();
        g.write(&cb, 0, &vec![0xAAu8; (s.categorical_words() * 4) as usize])
            .unwrap();
        let step = lidar::record(&g, "lidar", &s, false, (&sdb).into(), (&cb).into()).unwrap();
        g.run(&[step]).unwrap();
        let got = g.read_u32(&cb, 0, s.categorical_words() as usize).unwrap();
        let (cells, hc, wc) = r::lidar_categorical(&sd, h, w, nlevel as usize, level);
        assert_eq!((hc, wc), (s.cells().0 as usize, s.cells().1 as usize));
        let nw = s.nw() as usize;
        let mut multi = 0;
        let mut binless = 0;
        for (i, c) in cells.iter().enumerate() {
            let base = i * (1 + nw);
            assert_eq!(
                got[base] & 1 == 1,
                c.invalid,
                "level {level} cell {i}: invalid flag"
            );
            if !c.invalid {
                let n: usize = c.bins.iter().filter(|&&b| b).count();
                multi += (n > 1) as usize;
                binless += (n == 0) as usize;
            }
            for (k, &on) in c.bins.iter().enumerate() {
                let bit = got[base + 1 + k / 32] >> (k % 32) & 1 == 1;
                assert_eq!(bit, on, "level {level} cell {i} bin {k}");
            }
        }
        if level == 2 {
            assert!(
                multi > 0 && binless > 0,
                "test map lacks multi-hot ({multi}) or binless ({binless}) cells"
            );
        }
        // continuous
        let cc = poisoned(&g, "cont", hc * wc);
        let step = lidar::record(&g, "lidar_cont", &s, true, (&sdb).into(), (&cc).into()).unwrap();
        g.run(&[step]).unwrap();
        let got = g.read_f32(&cc, 0, hc * wc).unwrap();
        assert_close(
            "continuous pool",
            &got,
            &r::lidar_continuous(&sd, h, w, level),
            0.0,
            0.0,
            0.0,
        );
    }
}

/// CCVNorm + ReLU + skip against the reference: as its own pass (`fused = false`) or fused into the
/// epilogue of a conv3d whose weights are the identity (center tap 1 from channel o to o, so the conv
/// output is exactly x).
fn check_ccv(g: &Kernels, seed: u64, mode: ccv::Mode, c: usize, level: u32, fused: bool) {
    check_ccv_t(g, seed, mode, c, level, fused, false);
}

/// `half`: the volume, skip and output stored as f16.
fn check_ccv_t(
    g: &Kernels,
    seed: u64,
    mode: ccv::Mode,
    c: usize,
    level: u32,
    fused: bool,
    half: bool,
) {
    let mut rg = rng(seed);
    let (hf, wf, nlevel) = (64usize, 96usize, 192usize);
    let sd = lidar_map(seed, hf, wf);
    let case = ccv_case::CcvCase::new(&mut rg, &sd, (hf, wf, nlevel), mode, c, level);
    let (h, w, dc, ls) = (case.h, case.w, case.dc, &case.ls);
    let sdb = g.upload("sd", &sd).unwrap();
    let continuous = case.continuous();
    let cond = case.cond_buffer(g);
    let x = f16_round(half, randn(&mut rg, dc * c * h * w, 2.0));
    let skip = f16_round(half, randn(&mut rg, x.len(), 1.0));
    let want = case.reference(&x, &skip);
    let packed = case.packed();
    let tb = g.upload("tables", &packed).unwrap();
    let xb = upload_t(g, "x", &x, half);
    let sb = upload_t(g, "skip", &skip, half);
    let mut steps =
        vec![lidar::record(g, "lidar", ls, continuous, (&sdb).into(), (&cond).into()).unwrap()];
    let s = ccv::CcvShape {
        c: c as u32,
        dc: dc as u32,
        h: h as u32,
        w: w as u32,
        nw: ls.nw(),
    };
    let ob = poisoned_t(g, "out", x.len(), half);
    let sums = poisoned(
        g,
        "sums",
        (ccv::hier_sums_bytes(c as u32, (h * w) as u64) / 4) as usize,
    );
    let tbh = if mode == ccv::Mode::Hierarchical {
        g.upload("tables.hoisted", &ccv::hoist_hier_tables(&packed))
            .unwrap()
    } else {
        g.upload("unused", &[0.0]).unwrap()
    };
    if fused {
        let cs = conv3d::Conv3dShape {
            cin: c as u32,
            cout: c as u32,
            din: dc as u32,
            hin: h as u32,
            win: w as u32,
            stride: 1,
            cost: None,
        };
        let mut wt = vec![0.0f32; c * c * 27];
        for o in 0..c {
            wt[(o * c + o) * 27 + 13] = 1.0;
        }
        let wts = conv3d::Conv3dWeights::upload(g, "id", &cs, &wt, &vec![0.0; c]).unwrap();
        // the hierarchical epilogue reads the layer's per-cell bin sums
        let hier = mode == ccv::Mode::Hierarchical;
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
                    &tb,
                    (&sums).into(),
                )
                .unwrap(),
            );
        }
        let f = ccv::Fused {
            mode,
            nw: if hier { (h * w) as u32 } else { ls.nw() },
            cond: if hier { (&sums).into() } else { (&cond).into() },
            tables: if hier { &tbh } else { &tb },
        };
        steps.extend(
            conv3d::record(
                g,
                "conv+ccv",
                &cs,
                &wts,
                tref(&xb, half),
                Some(tref(&sb, half)),
                tref(&ob, half),
                Epilogue::new(true, Some(&f)),
            )
            .unwrap(),
        );
    } else {
        steps.extend(
            ccv::record(
                g,
                "ccv",
                mode,
                &s,
                (&cond).into(),
                &tb,
                Some(tref(&sb, half)),
                tref(&xb, half),
                true,
            )
            .unwrap(),
        );
    }
    g.run(&steps).unwrap();
    let got = read_t(g, if fused { &ob } else { &xb }, x.len(), half);
    assert_close(
        &format!("ccvnorm {mode:?} level {level} fused {fused} f16 {half}"),
        &got,
        &want,
        1e-5,
        rtol_t(half, 1e-5),
        if half { 1e-3 } else { 1e-6 },
    );
}

#[test]
fn ccvnorm_categorical() {
    let g = gpu();
    check_ccv(&g, 40, ccv::Mode::Categorical, 5, 2, false);
    check_ccv(&g, 140, ccv::Mode::Categorical, 5, 2, true);
    check_ccv(&g, 41, ccv::Mode::Categorical, 3, 4, false);
    check_ccv(&g, 141, ccv::Mode::Categorical, 3, 4, true);
}

#[test]
fn ccvnorm_hierarchical() {
    let g = gpu();
    check_ccv(&g, 42, ccv::Mode::Hierarchical, 5, 2, false);
    check_ccv(&g, 142, ccv::Mode::Hierarchical, 5, 2, true);
    check_ccv(&g, 43, ccv::Mode::Hierarchical, 7, 5, false);
    check_ccv(&g, 143, ccv::Mode::Hierarchical, 7, 5, true);
}

#[test]
fn ccvnorm_continuous() {
    let g = gpu();
    check_ccv(&g, 44, ccv::Mode::Continuous, 5, 2, false);
    check_ccv(&g, 144, ccv::Mode::Continuous, 5, 2, true);
    check_ccv(&g, 45, ccv::Mode::Continuous, 6, 3, false);
    check_ccv(&g, 145, ccv::Mode::Continuous, 6, 3, true);
}

#[test]
fn ccvnorm_tiled_under_small_binding_limit() {
    // one slice is 7.5 KiB: 12 KiB bindings force one-slice slabs at unaligned starts
    let g = gpu_with(Some(12288));
    check_ccv(&g, 46, ccv::Mode::Hierarchical, 5, 2, false);
    // fused: the conv binds three input slices (22.5 KiB); 40 KiB bindings give slabs of a few slices
    check_ccv(
        &gpu_with(Some(40 << 10)),
        146,
        ccv::Mode::Hierarchical,
        5,
        2,
        true,
    );
}

#[allow(clippy::too_many_arguments)]
fn check_soft_argmin(
    g: &Kernels,
    seed: u64,
    d: usize,
    h: usize,
    w: usize,
    ho: usize,
    wo: usize,
    scale: f32,
) {
    check_soft_argmin_t(g, seed, d, h, w, ho, wo, scale, false);
}

/// `half`: the cost volume is stored as f16 (the reference reads the same rounded values).
#[allow(clippy::too_many_arguments)]
fn check_soft_argmin_t(
    g: &Kernels,
    seed: u64,
    d: usize,
    h: usize,
    w: usize,
    ho: usize,
    wo: usize,
    scale: f32,
    half: bool,
) {
    let mut rg = rng(seed);
    let cost = randn(&mut rg, d * h * w, scale);
    check_soft_argmin_cost(g, &format!("scale {scale}"), cost, d, h, w, ho, wo, half);
}

/// Disparity and confidence of the soft-argmin of `cost` (`[d][h][w]`) against the reference, with
/// the state and both outputs poisoned.
#[allow(clippy::too_many_arguments)]
fn check_soft_argmin_cost(
    g: &Kernels,
    what: &str,
    cost: Vec<f32>,
    d: usize,
    h: usize,
    w: usize,
    ho: usize,
    wo: usize,
    half: bool,
) {
    let cost = f16_round(half, cost);
    let want = r::soft_argmin(&cost, d, h, w, ho, wo);
    let want_conf = r::soft_argmin_confidence(&cost, d, h, w, ho, wo, soft_argmin::CONF_RADIUS);
    let s = soft_argmin::SoftArgminShape {
        d: d as u32,
        h: h as u32,
        w: w as u32,
        ho: ho as u32,
        wo: wo as u32,
    };
    let cb = upload_t(g, "cost", &cost, half);
    let st = poisoned(g, "state", (soft_argmin::state_bytes(&s) / 4) as usize);
    let ob = poisoned(g, "out", ho * wo);
    let cfb = poisoned(g, "conf", ho * wo);
    let steps = soft_argmin::record(
        g,
        "softargmin",
        &s,
        tref(&cb, half),
        (&st).into(),
        (&ob).into(),
        (&cfb).into(),
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = g.read_f32(&ob, 0, ho * wo).unwrap();
    assert_close(
        &format!("soft-argmin {what} f16 {half} ({} slabs)", steps.len()),
        &got,
        &want,
        2e-4,
        1e-5,
        1e-5,
    );
    let got = g.read_f32(&cfb, 0, ho * wo).unwrap();
    assert_close(
        &format!(
            "soft-argmin confidence {what} f16 {half} ({} slabs)",
            steps.len()
        ),
        &got,
        &want_conf,
        1e-5,
        1e-4,
        1e-5,
    );
}

/// Costs with one peak per pixel at every level in turn (the edges 0, 1, d-2, d-1 included, and so
/// the first levels of every slab), of varying width, plus noise: the confidence's window then holds
/// most of the mass or little of it, and the mode moves across slab boundaries.
fn peaked_costs(seed: u64, d: usize, h: usize, w: usize) -> Vec<f32> {
    let mut rg = rng(seed);
    let noise = randn(&mut rg, d * h * w, 0.3);
    let mut cost = vec![0f32; d * h * w];
    for p in 0..h * w {
        let c = (p * 7) % d;
        let width = 0.5 + (p % 5) as f32;
        for k in 0..d {
            let z = (k as f32 - c as f32) / width;
            cost[k * h * w + p] = 4.0 * (1.0 - (-0.5 * z * z).exp()) + noise[k * h * w + p];
        }
    }
    cost
}

#[test]
fn reference_erf() {
    for (x, want) in [
        (0.0, 0.0),
        (0.5, 0.520_499_877_813_046_5),
        (1.0, 0.842_700_792_949_714_9),
        (2.0, 0.995_322_265_018_952_7),
        (2.9, 0.999_958_902_121_900_3),
        (3.5, 0.999_999_256_901_627_7),
        (-1.0, -0.842_700_792_949_714_9),
    ] {
        assert!((r::erf(x) - want).abs() < 1e-13, "erf({x}) = {}", r::erf(x));
    }
}

#[test]
fn soft_argmin_confidence_peaked() {
    let (d, h, w) = (192, 5, 11);
    for (g, f16) in [(gpu(), false), (gpu_with(Some(4096)), false), (gpu(), true)] {
        assert!(!f16 || g.shader_f16, "the test adapter has no SHADER_F16");
        let cost = peaked_costs(53, d, h, w);
        check_soft_argmin_cost(&g, "peaked", cost, d, h, w, 4, 9, f16);
    }
}

#[test]
fn soft_argmin_stable_and_cropped() {
    let g = gpu();
    check_soft_argmin(&g, 50, 192, 7, 13, 5, 11, 3.0);
    // huge costs: a naive exp would overflow
    check_soft_argmin(&g, 51, 192, 3, 9, 3, 9, 2000.0);
    let g = gpu_with(Some(4096));
    check_soft_argmin(&g, 52, 192, 7, 13, 7, 12, 3.0);
}

fn check_fused(g: &Kernels, seed: u64, s: soft_argmin::FusedShape) {
    check_fused_t(g, seed, s, false);
}

/// `half`: l36's output (the input) stored as f16.
fn check_fused_t(g: &Kernels, seed: u64, s: soft_argmin::FusedShape, half: bool) {
    let mut rg = rng(seed);
    let (ci, d, h, w) = (
        s.cin as usize,
        s.din as usize,
        s.hin as usize,
        s.win as usize,
    );
    let x = f16_round(half, randn(&mut rg, d * ci * h * w, 1.0));
    let wt = randn(&mut rg, ci * 27, 1.0);
    let b = randn(&mut rg, 1, 1.0);
    let cost = r::deconv3d(&x, ci, d, h, w, &wt, &b, 1);
    let (ho, wo) = (s.ho as usize, s.wo as usize);
    let want = r::soft_argmin(&cost, 2 * d, 2 * h, 2 * w, ho, wo);
    let want_conf =
        r::soft_argmin_confidence(&cost, 2 * d, 2 * h, 2 * w, ho, wo, soft_argmin::CONF_RADIUS);
    let xb = upload_t(g, "x", &x, half);
    let wb = g.upload("w", &wt).unwrap();
    let bb = g.upload("b", &b).unwrap();
    let st = poisoned(g, "state", (s.state_bytes() / 4) as usize);
    let ob = poisoned(g, "out", (s.ho * s.wo) as usize);
    let cfb = poisoned(g, "conf", (s.ho * s.wo) as usize);
    let steps = soft_argmin::record_fused(
        g,
        "fused",
        &s,
        tref(&xb, half),
        &wb,
        &bb,
        (&st).into(),
        (&ob).into(),
        (&cfb).into(),
    )
    .unwrap();
    g.run(&steps).unwrap();
    let got = g.read_f32(&ob, 0, want.len()).unwrap();
    assert_close(
        &format!(
            "deconv+soft-argmin {s:?} f16 {half} ({} slabs)",
            steps.len()
        ),
        &got,
        &want,
        2e-4,
        1e-5,
        1e-5,
    );
    let got = g.read_f32(&cfb, 0, want.len()).unwrap();
    assert_close(
        &format!(
            "deconv+soft-argmin confidence {s:?} f16 {half} ({} slabs)",
            steps.len()
        ),
        &got,
        &want_conf,
        1e-5,
        1e-4,
        1e-5,
    );
}

#[test]
fn deconv_soft_argmin_fused_matches_reference() {
    let g = gpu();
    check_fused(
        &g,
        60,
        soft_argmin::FusedShape {
            cin: 5,
            din: 9,
            hin: 5,
            win: 7,
            ho: 9,
            wo: 13,
        },
    );
    check_fused(
        &g,
        61,
        soft_argmin::FusedShape {
            cin: 3,
            din: 4,
            hin: 3,
            win: 3,
            ho: 6,
            wo: 6,
        },
    );
    let g = gpu_with(Some(1024));
    check_fused(
        &g,
        62,
        soft_argmin::FusedShape {
            cin: 4,
            din: 12,
            hin: 3,
            win: 5,
            ho: 6,
            wo: 10,
        },
    );
}

#[test]
fn deconv3d_in_place_skip() {
    // the skip tensor is the output buffer itself (l36 adding onto x20), also across slabs
    for g in [gpu(), gpu_with(Some(4096))] {
        let s = deconv3d::Deconv3dShape {
            cin: 4,
            cout: 6,
            din: 5,
            hin: 3,
            win: 5,
        };
        let mut rg = rng(70);
        let x = randn(&mut rg, s.in_len() as usize, 1.0);
        let w = randn(&mut rg, (s.cout * s.cin * 27) as usize, 0.3);
        let b = randn(&mut rg, s.cout as usize, 0.5);
        let skip = randn(&mut rg, s.out_len() as usize, 1.0);
        let mut want = r::deconv3d(&x, 4, 5, 3, 5, &w, &b, 6);
        for (v, k) in want.iter_mut().zip(&skip) {
            *v = v.max(0.0) + k;
        }
        let xb = g.upload("x", &x).unwrap();
        let ob = g.upload("skip-and-out", &skip).unwrap();
        let wts = deconv3d::upload(&g, "d", &s, &w, &b).unwrap();
        let steps = deconv3d::record(
            &g,
            "deconv3d",
            &s,
            &wts,
            (&xb).into(),
            None,
            (&ob).into(),
            Epilogue {
                in_place_skip: true,
                ..Epilogue::new(true, None)
            },
        )
        .unwrap();
        g.run(&steps).unwrap();
        let got = g.read_f32(&ob, 0, want.len()).unwrap();
        assert_close(
            &format!("in-place deconv ({} slabs)", steps.len()),
            &got,
            &want,
            1e-4,
            1e-4,
            1e-5,
        );
    }
}

#[test]
fn peak_microbenchmarks_compute_what_they_claim() {
    // the fma recurrence against its f64 reference (odd invocation count), the copy exactly, and the
    // device timer (where there is one) gives a positive time for the copy
    let g = gpu();
    let (n, iters) = (1000u32, 37u32);
    let out = poisoned(&g, "out", 4 * n as usize);
    g.run(&[peak::record_fma(&g, n, iters, &out).unwrap()])
        .unwrap();
    let got = g.read_f32(&out, 0, 4 * n as usize).unwrap();
    let want: Vec<f32> = (0..n).flat_map(|i| peak::fma_reference(i, iters)).collect();
    assert_close("peak fma", &got, &want, 1e-4, 1e-4, 1e-5);
    let mut rg = rng(60);
    let src = randn(&mut rg, 4 * 777, 1.0);
    let sb = g.upload("src", &src).unwrap();
    let db = poisoned(&g, "dst", src.len());
    let st = peak::record_copy(&g, 777, &sb, &db).unwrap();
    let t = g.time_steps(std::slice::from_ref(&st)).unwrap();
    if g.timestamps {
        assert!(t.is_some_and(|t| t > 0.0), "timestamp time {t:?}");
    } else {
        assert!(t.is_none());
        g.run(&[st]).unwrap();
    }
    g.wait().unwrap();
    assert_eq!(g.read_f32(&db, 0, src.len()).unwrap(), src);
}

/// f16 activation storage: every kernel that touches the cost-volume network's tensors, with its
/// inputs rounded to f16 as stored, f32 arithmetic, and outputs rounded once on store. Odd sizes,
/// both strides, the cost gather (f32 features in, f16 out), row-blocked and one-channel transposed
/// convs, the three CCVNorm modes standalone and fused, tiling with unaligned window starts.
#[test]
fn f16_storage_matches_reference() {
    let g = gpu();
    assert!(
        g.shader_f16,
        "the test adapter has no SHADER_F16 (lavapipe and every current desktop GPU have it)"
    );
    let s = conv3d::Conv3dShape {
        cin: 5,
        cout: 11,
        din: 7,
        hin: 9,
        win: 13,
        stride: 1,
        cost: None,
    };
    check_conv3d_t(&g, 210, s, true, true, true);
    check_conv3d_t(
        &g,
        211,
        conv3d::Conv3dShape { stride: 2, ..s },
        false,
        false,
        true,
    );
    check_conv3d_t(
        &g,
        212,
        conv3d::Conv3dShape {
            cin: 6,
            cout: 16,
            din: 3,
            hin: 5,
            win: 67,
            ..s
        },
        true,
        false,
        true,
    );
    check_conv3d_t(
        &g,
        213,
        conv3d::Conv3dShape {
            cin: 6,
            cout: 7,
            din: 9,
            hin: 5,
            win: 11,
            stride: 1,
            cost: Some(3),
        },
        true,
        false,
        true,
    );
    check_costconv_t(
        &g,
        214,
        conv3d::Conv3dShape {
            cin: 10,
            cout: 7,
            din: 19,
            hin: 5,
            win: 13,
            stride: 2,
            cost: Some(5),
        },
        true,
        true,
    );
    let d = deconv3d::Deconv3dShape {
        cin: 6,
        cout: 5,
        din: 3,
        hin: 4,
        win: 35,
    };
    check_deconv_t(&g, 215, d, true, true, true);
    check_deconv_t(
        &g,
        216,
        deconv3d::Deconv3dShape {
            cin: 8,
            cout: 1,
            ..d
        },
        false,
        false,
        true,
    );
    for (i, mode) in [
        ccv::Mode::Categorical,
        ccv::Mode::Hierarchical,
        ccv::Mode::Continuous,
    ]
    .into_iter()
    .enumerate()
    {
        check_ccv_t(&g, 220 + i as u64, mode, 5, 2, false, true);
        check_ccv_t(&g, 230 + i as u64, mode, 5, 2, true, true);
    }
    check_soft_argmin_t(&g, 240, 192, 7, 13, 5, 11, 3.0, true);
    check_fused_t(
        &g,
        241,
        soft_argmin::FusedShape {
            cin: 5,
            din: 9,
            hin: 5,
            win: 7,
            ho: 9,
            wo: 13,
        },
        true,
    );
    // tiled: slabs whose windows start at unaligned f16 elements
    let t = gpu_with(Some(12 << 10));
    check_conv3d_t(&t, 250, s, true, true, true);
    check_deconv_t(&t, 251, d, true, true, true);
    check_soft_argmin_t(&t, 252, 192, 7, 13, 7, 12, 3.0, true);
}

/// Every row block the tuner may choose ([`ccvnorm::kernels::TuneKey::candidates`]) computes the same
/// conv: conv3d (both strides), the transposed conv (16- and 8-channel blocks) and the one-channel
/// transposed conv, each forced to each candidate on the device's tuning table.
#[test]
fn every_tunable_row_block_matches_reference() {
    use ccvnorm::kernels::Io;
    let g = gpu();
    for (i, stride) in [1u32, 2].into_iter().enumerate() {
        let s = conv3d::Conv3dShape {
            cin: 5,
            cout: 11,
            din: 5,
            hin: 5,
            win: 37,
            stride,
            cost: None,
        };
        let key = conv3d::tune_key(&s, ccvnorm::kernels::ocb_for(s.cout), Io::default());
        let cands = key.candidates();
        assert!(cands.len() >= 3, "{cands:?}");
        for xb in cands {
            g.set_row_block(key, Some(xb));
            check_conv3d(&g, 300 + i as u64 * 10 + xb as u64, s, true, true);
        }
        g.set_row_block(key, None);
    }
    for (i, (cin, cout)) in [(6u32, 5u32), (16, 8), (8, 1)].into_iter().enumerate() {
        let s = deconv3d::Deconv3dShape {
            cin,
            cout,
            din: 3,
            hin: 3,
            win: 19,
        };
        let ocb = deconv3d::upload(
            &g,
            "probe",
            &s,
            &vec![0.0; (cin * cout * 27) as usize],
            &vec![0.0; cout as usize],
        )
        .unwrap()
        .ocb;
        let key = deconv3d::tune_key(&s, ocb, Io::default());
        for xb in key.candidates() {
            g.set_row_block(key, Some(xb));
            check_deconv(&g, 400 + i as u64 * 10 + xb as u64, s, true, cout > 1);
        }
        g.set_row_block(key, None);
    }
}

/// An f16 store saturates at f16's largest finite value instead of overflowing to inf (which the next
/// layers would turn into NaN): a conv whose outputs are ±1e6 stores ±65504; in f32 it stores ±1e6.
#[test]
fn f16_stores_saturate_instead_of_overflowing() {
    let g = gpu();
    let s = conv3d::Conv3dShape {
        cin: 3,
        cout: 5,
        din: 3,
        hin: 4,
        win: 9,
        stride: 1,
        cost: None,
    };
    let bias = [1e6f32, -1e6, 3.0, 7e4, -7e4];
    let w = vec![0.0f32; (s.cout * s.cin * 27) as usize];
    let wts = conv3d::Conv3dWeights::upload(&g, "sat", &s, &w, &bias).unwrap();
    let x = vec![1.0f32; s.in_len() as usize];
    for half in [true, false] {
        let xb = upload_t(&g, "x", &x, half);
        let ob = poisoned_t(&g, "out", s.out_len() as usize, half);
        let steps = conv3d::record(
            &g,
            "sat",
            &s,
            &wts,
            tref(&xb, half),
            None,
            tref(&ob, half),
            Epilogue::new(false, None),
        )
        .unwrap();
        g.run(&steps).unwrap();
        let got = read_t(&g, &ob, s.out_len() as usize, half);
        let plane = (s.hin * s.win) as usize;
        for (i, v) in got.iter().enumerate() {
            let b = bias[(i / plane) % s.cout as usize];
            let want = if half { b.clamp(-65504.0, 65504.0) } else { b };
            assert_eq!(*v, want, "f16 {half}: element {i}");
        }
    }
}

/// A buffer over the adapter's max_buffer_size is refused before wgpu sees it, with an error that
/// names it, both sizes, and what needs less.
#[test]
fn a_buffer_over_the_device_limit_is_refused_with_its_sizes() {
    let g = gpu();
    let limit = g.limits.max_buffer_size;
    match g.storage("huge", limit + 1) {
        Err(e @ ccvnorm::error::GpuError::BufferTooLarge { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("tensor huge needs")
                    && msg.contains(&format!("max_buffer_size of {limit} bytes"))
                    && msg.contains("a smaller frame, or f16 activation storage, needs less"),
                "{msg}"
            );
        }
        other => panic!("expected BufferTooLarge, got {:?}", other.map(|_| ())),
    }
}
