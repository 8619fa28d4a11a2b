//! The engine's state across calls: a submitted frame stays collectable whatever happens to the plans
//! meanwhile (tuning a second frame size, switching storage), and a debug run's intermediates are the
//! tensors of its own keep-everything plan even with auto-tuning on.

mod common;

use std::path::{Path, PathBuf};

use ccvnorm::model::{Engine, Frame, Storage};
use common::*;

fn weights() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/categorical/weights.safetensors")
}

/// A seeded frame: RGB in [0, 1], sparse disparities (about one pixel in 8, 1 to 40 px).
struct Owned {
    h: u32,
    w: u32,
    l: Vec<f32>,
    r: Vec<f32>,
    ls: Vec<f32>,
    rs: Vec<f32>,
}

fn owned(h: u32, w: u32, seed: u64) -> Owned {
    let n = (h * w) as usize;
    let mut g = rng(seed);
    let rgb = |g: &mut rand::rngs::StdRng| -> Vec<f32> {
        randn(g, 3 * n, 0.5).iter().map(|v| v + 0.5).collect()
    };
    let sd = |g: &mut rand::rngs::StdRng| -> Vec<f32> {
        randn(g, n, 1.0)
            .iter()
            .map(|&v| {
                if v > 0.75 {
                    1.0 + 156.0 * (v - 0.75)
                } else {
                    0.0
                }
            })
            .collect()
    };
    Owned {
        h,
        w,
        l: rgb(&mut g),
        r: rgb(&mut g),
        ls: sd(&mut g),
        rs: sd(&mut g),
    }
}

impl Owned {
    fn frame(&self) -> Frame<'_> {
        Frame {
            width: self.w,
            height: self.h,
            left_rgb: &self.l,
            right_rgb: &self.r,
            left_sd: Some(&self.ls),
            right_sd: Some(&self.rs),
        }
    }
}

/// A frame in flight stays collectable while the engine tunes a frame of another size (which
/// re-records the plans) and while the storage is switched: tickets own their staging buffer and
/// submission, and a plan with a frame in flight is only retired once it is idle.
#[test]
fn a_frame_in_flight_survives_tuning_and_storage_changes() {
    let g = gpu();
    let a = owned(32, 64, 1);
    let b = owned(32, 96, 2);
    let mut plain = Engine::from_file(g.clone(), &weights()).unwrap();
    let want_a = plain.infer(&a.frame()).unwrap();
    let want_b = plain.infer(&b.frame()).unwrap();

    let mut e = Engine::from_file(g.clone(), &weights()).unwrap();
    e.set_auto_tune(true);
    let ta = e.submit(&a.frame()).unwrap();
    // the first frame of 32x96 tunes that size while the 32x64 frame is in flight
    let tb = e.submit(&b.frame()).unwrap();
    assert!(e.tune_report(32, 96).is_some(), "the second size was tuned");
    // switching storage with two frames in flight
    if g.shader_f16 {
        e.set_storage(Storage::F16).unwrap();
        e.set_storage(Storage::F32).unwrap();
    }
    let got_b = e.collect(tb).unwrap();
    let got_a = e.collect(ta).unwrap();
    // tuning changes the time, and the numbers only by the rounding of a Winograd form where it picks
    // one (both sizes are tuned: auto-tuning tunes the first frame of every size); a lost or
    // overwritten frame would be off by whole pixels
    assert_close("32x64 frame in flight", &got_a, &want_a, 1e-3, 0.0, 1e-5);
    assert_close("32x96 tuned frame", &got_b, &want_b, 1e-3, 0.0, 1e-5);
    // and the engine goes on working for both sizes
    let again = e.infer(&a.frame()).unwrap();
    assert_close("32x64 after", &again, &want_a, 1e-3, 0.0, 1e-5);
}

/// `debug_run` with auto-tuning on dumps the intermediates of its own plan: the same tensors as
/// without tuning (tuning never re-records the plan under it, so no later op overwrites a dumped
/// tensor), and the disparity of a production frame.
#[test]
fn debug_run_with_auto_tune_dumps_its_own_plan() {
    let g = gpu();
    let a = owned(32, 64, 3);
    let mut plain = Engine::from_file(g.clone(), &weights()).unwrap();
    let (want_disp, want) = plain.debug_run(&a.frame()).unwrap();

    let mut e = Engine::from_file(g, &weights()).unwrap();
    e.set_auto_tune(true);
    let (disp, dumps) = e.debug_run(&a.frame()).unwrap();
    assert_close("debug disparity", &disp, &want_disp, 1e-5, 0.0, 1e-7);
    assert_eq!(dumps.len(), want.len(), "dumped tensors");
    assert!(want.len() >= 20, "{} tensors dumped", want.len());
    for (d, w) in dumps.iter().zip(&want) {
        assert_eq!((&d.name, &d.shape), (&w.name, &w.shape));
        assert_close(&d.name, &d.data, &w.data, 1e-5, 1e-5, 1e-6);
    }
    // the next frame runs (and tunes) on the production plan, with the same disparity
    let prod = e.infer(&a.frame()).unwrap();
    assert!(
        e.tune_report(32, 64).is_some(),
        "auto-tune ran after the debug run"
    );
    assert_close("production after debug", &prod, &want_disp, 1e-3, 0.0, 1e-5);
}

/// `profile_steps` times every dispatch of the plan once: each op of `profile` appears, in plan
/// order, with its dispatches grouped by kernel, every time positive; a Winograd op shows its three
/// passes; and the engine's next frame is unchanged by it.
#[test]
fn profile_steps_shows_every_op_and_the_winograd_passes() {
    let g = gpu();
    let a = owned(32, 64, 4);
    let mut e = Engine::from_file(g, &weights()).unwrap();
    let want = e.infer(&a.frame()).unwrap();
    let ops: Vec<String> = e
        .profile(&a.frame())
        .unwrap()
        .into_iter()
        .map(|p| p.label)
        .collect();
    let rows = e.profile_steps(&a.frame()).unwrap();
    let mut seen: Vec<String> = Vec::new();
    for r in &rows {
        assert!(
            r.seconds > 0.0 && r.dispatches >= 1,
            "{} {}: {} s, {} dispatches",
            r.op,
            r.kernel,
            r.seconds,
            r.dispatches
        );
        if seen.last() != Some(&r.op) {
            seen.push(r.op.clone());
        }
    }
    assert_eq!(seen, ops, "every op once, in plan order");
    let kernels = |op: &str| -> Vec<&str> {
        rows.iter()
            .filter(|r| r.op == op)
            .map(|r| r.kernel.split(' ').next().unwrap())
            .collect()
    };
    let wino = ops
        .iter()
        .filter(|op| kernels(op) == ["WinoIn", "WinoGemm", "WinoOut"])
        .count();
    assert!(wino >= 1, "no op with the three Winograd passes: {rows:?}");
    let after = e.infer(&a.frame()).unwrap();
    assert_close("frame after profile_steps", &after, &want, 0.0, 0.0, 0.0);
}
