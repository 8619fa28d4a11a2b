//! The whole model against fixtures from the PyTorch reference (tools/make_fixtures.py): the disparity
//! and sampled intermediates of every layer, for every variant, at 64x128 and at a size that is not a
//! multiple of 32. Also: plan reuse and tiling leave the numbers unchanged, and bad weights are refused.

mod common;

use std::path::{Path, PathBuf};

use ccvnorm::error::{GpuError, ModelError};
use ccvnorm::model::weights::{self, MemorySource, SafetensorsFile, WeightSource};
use ccvnorm::model::{Engine, Frame, Storage, Variant};
use ccvnorm::tensorfile::read_f32;
use common::*;

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

struct Inputs {
    h: usize,
    w: usize,
    l: Vec<f32>,
    r: Vec<f32>,
    ls: Vec<f32>,
    rs: Vec<f32>,
}

fn inputs(path: &Path) -> Inputs {
    let src = SafetensorsFile::open(path).unwrap();
    let l = read_f32(&src, "left_rgb", &[Some(1), Some(3), None, None]).unwrap();
    let (h, w) = (l.shape[2], l.shape[3]);
    let g = |n: &str, c: usize| {
        read_f32(&src, n, &[Some(1), Some(c), Some(h), Some(w)])
            .unwrap()
            .data
    };
    Inputs {
        h,
        w,
        r: g("right_rgb", 3),
        ls: g("left_sd", 1),
        rs: g("right_sd", 1),
        l: l.data,
    }
}

impl Inputs {
    fn frame(&self) -> Frame<'_> {
        Frame {
            width: self.w as u32,
            height: self.h as u32,
            left_rgb: &self.l,
            right_rgb: &self.r,
            left_sd: Some(&self.ls),
            right_sd: Some(&self.rs),
        }
    }
}

fn i64s(src: &SafetensorsFile, name: &str) -> Vec<i64> {
    let (_, _, b) = src
        .get(name)
        .unwrap_or_else(|| panic!("fixture lacks {name}"));
    bytemuck::pod_collect_to_vec(b)
}

/// The fixture's sampled values of intermediate `name` and the engine's dump at the same indices:
/// (got, want).
fn sampled(exp: &SafetensorsFile, name: &str, dump: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let idx = i64s(exp, &format!("{name}.idx"));
    let val = read_f32(exp, &format!("{name}.val"), &[Some(idx.len())])
        .unwrap()
        .data;
    (idx.iter().map(|&i| dump[i as usize]).collect(), val)
}

/// Runs one fixture size; returns (max abs error px, relative L2) of the disparity.
fn check_case(variant: &str, size: &str, want_variant: Variant) -> (f32, f64) {
    let dir = fixtures().join(variant);
    let g = gpu();
    let mut engine = Engine::from_file(g.clone(), &dir.join("weights.safetensors")).unwrap();
    assert_eq!(engine.spec.variant, want_variant);
    let inp = inputs(&dir.join(format!("inputs_{size}.safetensors")));
    let exp = SafetensorsFile::open(&dir.join(format!("expected_{size}.safetensors"))).unwrap();
    let want = read_f32(
        &exp,
        "disparity",
        &[Some(1), Some(1), Some(inp.h), Some(inp.w)],
    )
    .unwrap()
    .data;
    let (disp, dumps) = engine.debug_run(&inp.frame()).unwrap();

    // every captured intermediate first, so a failure points at the first wrong layer
    let mut names: Vec<String> = exp
        .names()
        .into_iter()
        .filter_map(|n| n.strip_suffix(".shape").map(String::from))
        .collect();
    names.sort_by_key(|n| {
        (
            n.trim_start_matches(|c: char| !c.is_ascii_digit())
                .parse::<u32>()
                .unwrap_or(0),
            n.clone(),
        )
    });
    assert!(
        names.len() >= 20,
        "{variant}/{size}: only {} intermediates in the fixture",
        names.len()
    );
    for name in &names {
        let shape: Vec<usize> = i64s(&exp, &format!("{name}.shape"))
            .into_iter()
            .map(|v| v as usize)
            .collect();
        let d = dumps
            .iter()
            .find(|d| &d.name == name)
            .unwrap_or_else(|| panic!("engine has no intermediate {name}"));
        assert_eq!(d.shape, shape, "{variant}/{size} {name}: shape");
        let (got, val) = sampled(&exp, name, &d.data);
        let scale = val.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
        assert_close(
            &format!("{variant}/{size} {name}"),
            &got,
            &val,
            2e-5 * scale,
            1e-4,
            2e-5,
        );
    }
    let max_abs = disp
        .iter()
        .zip(&want)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert_close(
        &format!("{variant}/{size} disparity"),
        &disp,
        &want,
        1e-3,
        0.0,
        1e-5,
    );
    let num: f64 = disp
        .iter()
        .zip(&want)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum();
    let den: f64 = want.iter().map(|b| (*b as f64).powi(2)).sum();

    // the production plan (buffer reuse, l37 fused with the soft-argmin) meets the same bounds, and
    // gives the same bits frame after frame
    let a = engine.infer(&inp.frame()).unwrap();
    let b = engine.infer(&inp.frame()).unwrap();
    assert_close(
        &format!("{variant}/{size} production-plan disparity"),
        &a,
        &want,
        1e-3,
        0.0,
        1e-5,
    );
    assert!(a == b, "{variant}/{size}: repetition changed the output");
    let fused_max = a
        .iter()
        .zip(&want)
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    let (me, rl2) = (max_abs, (num / den).sqrt());
    eprintln!("{variant}/{size}: max abs error {me:e} px (production plan {fused_max:e} px), relative L2 {rl2:e}");
    (me, rl2)
}

#[test]
fn fixture_categorical_hier_full_width() {
    check_case("categorical_hier", "64x128", Variant::CategoricalHier);
    check_case("categorical_hier", "50x90", Variant::CategoricalHier);
}

#[test]
fn fixture_categorical() {
    check_case("categorical", "64x128", Variant::Categorical);
    check_case("categorical", "50x90", Variant::Categorical);
}

#[test]
fn fixture_continuous() {
    check_case("continuous", "64x128", Variant::Continuous);
    check_case("continuous", "50x90", Variant::Continuous);
}

#[test]
fn fixture_gcnet() {
    check_case("gcnet", "64x128", Variant::GcNet);
    check_case("gcnet", "50x90", Variant::GcNet);
}

#[test]
fn tiled_model_matches_untiled() {
    // 1 MiB bindings split the large 3D layers of the reduced model into many slabs (the 2D maps,
    // 256 KiB here, are bound whole)
    let dir = fixtures().join("categorical");
    let inp = inputs(&dir.join("inputs_64x128.safetensors"));
    let mut a = Engine::from_file(gpu(), &dir.join("weights.safetensors")).unwrap();
    let mut b =
        Engine::from_file(gpu_with(Some(1 << 20)), &dir.join("weights.safetensors")).unwrap();
    let da = a.infer(&inp.frame()).unwrap();
    let db = b.infer(&inp.frame()).unwrap();
    // every conv gives the same bits in slabs; the soft-argmin's running max is rescaled between slabs,
    // which reorders its f32 sums (differences of ~1e-6 relative)
    assert_close("tiled vs untiled", &db, &da, 5e-4, 0.0, 1e-6);
    // every op that touches a tensor larger than one binding is split into more dispatches, and no op
    // gets fewer
    let (ra, rb) = (
        a.recorded_ops(64, 128).unwrap(),
        b.recorded_ops(64, 128).unwrap(),
    );
    assert_eq!(ra.len(), rb.len(), "same ops");
    let mut split = 0;
    for ((label, na, bytes), (_, nb, _)) in ra.iter().zip(&rb) {
        assert!(nb >= na, "{label}: {nb} tiled dispatches < {na} untiled");
        if *bytes > 1 << 20 {
            assert!(
                nb > na,
                "{label} ({bytes} B): not split under 1 MiB bindings"
            );
            split += 1;
        }
    }
    assert!(split >= 10, "only {split} ops touch tensors over 1 MiB");
}

/// The fixture's state_dict in memory, to corrupt.
fn memory_copy(variant: &str) -> MemorySource {
    let f = SafetensorsFile::open(&fixtures().join(variant).join("weights.safetensors")).unwrap();
    let mut m = MemorySource::new("mem.safetensors");
    for n in f.names() {
        let (d, s, b) = f.get(&n).unwrap();
        m.tensors.insert(n, (d, s, b.to_vec()));
    }
    m
}

#[test]
fn weights_detect_variant_and_widths() {
    for (v, want, f, c2) in [
        ("categorical_hier", Variant::CategoricalHier, 32, 64),
        ("categorical", Variant::Categorical, 16, 24),
        ("continuous", Variant::Continuous, 16, 24),
        ("gcnet", Variant::GcNet, 16, 24),
    ] {
        let sd = weights::load(&memory_copy(v), 192).unwrap();
        assert_eq!(
            (sd.spec.variant, sd.spec.f, sd.spec.c2, sd.spec.maxdisp),
            (want, f, c2, 192),
            "{v}"
        );
        let n = if want == Variant::GcNet { 233 } else { 0 };
        if n > 0 {
            assert_eq!(sd.spec.expected().len(), n);
        }
    }
    // the full model's key count is the authors' 275
    let sd = weights::load(&memory_copy("categorical_hier"), 192).unwrap();
    assert_eq!(sd.spec.expected().len(), 275);
}

#[test]
fn weights_errors_name_the_tensor() {
    let mut m = memory_copy("categorical");
    m.tensors.remove("layer3d.l25.1.running_var");
    match weights::load(&m, 192) {
        Err(ModelError::Missing { name, .. }) => assert_eq!(name, "layer3d.l25.1.running_var"),
        other => panic!("missing tensor: {:?}", other.err()),
    }
    let mut m = memory_copy("categorical");
    m.insert_f32("layer3d.l99.weight", &[1], &[0.0]);
    assert!(
        matches!(weights::load(&m, 192), Err(ModelError::Unexpected { name, .. }) if name == "layer3d.l99.weight")
    );
    let mut m = memory_copy("categorical");
    m.insert_f32("layer3d.l22.0.bias", &[5], &[0.0; 5]);
    assert!(
        matches!(weights::load(&m, 192), Err(ModelError::Shape { name, .. }) if name == "layer3d.l22.0.bias")
    );
    let mut m = memory_copy("categorical");
    let e = m.tensors.get_mut("layer3d.l22.0.bias").unwrap();
    e.0 = safetensors::Dtype::F16;
    assert!(
        matches!(weights::load(&m, 192), Err(ModelError::Dtype { name, .. }) if name == "layer3d.l22.0.bias")
    );
    let mut m = memory_copy("categorical");
    let e = m.tensors.get_mut("layer2d.conv2.bias").unwrap();
    e.2[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(
        matches!(weights::load(&m, 192), Err(ModelError::NonFinite { name, .. }) if name == "layer2d.conv2.bias")
    );
    let mut m = memory_copy("categorical");
    m.tensors.retain(|k, _| !k.starts_with("layer3d.l21"));
    assert!(matches!(
        weights::load(&m, 192),
        Err(ModelError::Variant { .. })
    ));
}

#[test]
fn bad_frames_are_refused() {
    let dir = fixtures().join("categorical");
    let mut e = Engine::from_file(gpu(), &dir.join("weights.safetensors")).unwrap();
    let rgb = vec![0.5f32; 3 * 20 * 20];
    let sd = vec![0f32; 20 * 20];
    let tiny = Frame {
        width: 20,
        height: 20,
        left_rgb: &rgb,
        right_rgb: &rgb,
        left_sd: Some(&sd),
        right_sd: Some(&sd),
    };
    assert!(matches!(e.infer(&tiny), Err(ModelError::Input(m)) if m.contains("at least 32")));
    let inp = inputs(&dir.join("inputs_64x128.safetensors"));
    let mut neg = inp.ls.clone();
    neg[7] = -1.0;
    let f = Frame {
        left_sd: Some(&neg),
        ..inp.frame()
    };
    assert!(matches!(e.infer(&f), Err(ModelError::Input(m)) if m.contains("left_sd")));
    let f = Frame {
        right_sd: None,
        ..inp.frame()
    };
    assert!(matches!(e.infer(&f), Err(ModelError::Input(m)) if m.contains("right_sd")));
}

#[test]
fn frames_too_large_for_the_memory_budget_are_refused_before_allocating() {
    use ccvnorm::error::GpuError;
    use ccvnorm::gpu::{DeviceChoice, Gpu, GpuOptions};
    let dir = fixtures().join("categorical");
    let inp = inputs(&dir.join("inputs_64x128.safetensors"));
    let spec = weights::load(&memory_copy("categorical"), 192)
        .unwrap()
        .spec;
    let open = |budget: u64| {
        let g = Gpu::new(&GpuOptions {
            choice: DeviceChoice::from_env().unwrap(),
            memory_budget: Some(budget),
            ..Default::default()
        })
        .unwrap();
        Engine::from_file(g, &dir.join("weights.safetensors")).unwrap()
    };
    let need = Engine::planned_peak_bytes(&spec, 64, 128, u64::MAX, Storage::F32);
    match open(need / 2).infer(&inp.frame()) {
        Err(ModelError::Gpu(GpuError::TooLarge {
            needed_mib,
            available_mib,
            ..
        })) => {
            assert!(
                needed_mib > available_mib,
                "{needed_mib} vs {available_mib}"
            );
            let msg = open(need / 2).infer(&inp.frame()).unwrap_err().to_string();
            assert!(msg.contains("needs") && msg.contains("available"), "{msg}");
        }
        other => panic!("expected a memory refusal, got {:?}", other.map(|_| ())),
    }
    // with room for the plan it runs
    open(need + (64 << 20)).infer(&inp.frame()).unwrap();
}

#[test]
fn a_lost_device_gives_an_error_not_a_hang_or_panic() {
    let dir = fixtures().join("categorical");
    let inp = inputs(&dir.join("inputs_64x128.safetensors"));
    let g = gpu();
    let mut e = Engine::from_file(g.clone(), &dir.join("weights.safetensors")).unwrap();
    e.infer(&inp.frame()).unwrap();
    g.device.destroy();
    let t = std::time::Instant::now();
    let err = e
        .infer(&inp.frame())
        .expect_err("a destroyed device must fail");
    assert!(t.elapsed().as_secs() < 60, "took {:?}", t.elapsed());
    assert!(
        matches!(err, ModelError::Gpu(GpuError::DeviceLost(_))),
        "expected a lost-device error, got {err}"
    );
}

/// f16 activation storage against the f32 PyTorch fixtures: every 3D intermediate within f16's
/// accumulated rounding (relative L2), and the disparity within a small fraction of a pixel.
/// Returns (max abs, mean abs) disparity error in px.
fn check_f16(variant: &str, size: &str) -> (f32, f64) {
    let dir = fixtures().join(variant);
    let g = gpu();
    let mut engine = Engine::from_file(g.clone(), &dir.join("weights.safetensors")).unwrap();
    engine.set_storage(Storage::F16).unwrap();
    let inp = inputs(&dir.join(format!("inputs_{size}.safetensors")));
    let exp = SafetensorsFile::open(&dir.join(format!("expected_{size}.safetensors"))).unwrap();
    let want = read_f32(
        &exp,
        "disparity",
        &[Some(1), Some(1), Some(inp.h), Some(inp.w)],
    )
    .unwrap()
    .data;
    let (_, dumps) = engine.debug_run(&inp.frame()).unwrap();
    let mut worst = (0f64, String::new());
    let mut layers = 0;
    for d in dumps.iter().filter(|d| d.shape.len() == 5) {
        let name = &d.name;
        if exp.get(&format!("{name}.idx")).is_none() {
            continue;
        }
        let (got, val) = sampled(&exp, name, &d.data);
        let num: f64 = got
            .iter()
            .zip(&val)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum();
        let den: f64 = val.iter().map(|b| (*b as f64).powi(2)).sum();
        let rel = (num / den.max(1e-30)).sqrt();
        assert!(
            got.iter().all(|v| v.is_finite()),
            "{variant}/{size} {name}: non-finite f16 value"
        );
        if rel > worst.0 {
            worst = (rel, name.clone());
        }
        layers += 1;
    }
    assert!(
        layers >= 15,
        "{variant}/{size}: only {layers} 3D intermediates compared"
    );
    let disp = engine.infer(&inp.frame()).unwrap();
    let diffs: Vec<f32> = disp.iter().zip(&want).map(|(a, b)| (a - b).abs()).collect();
    let max = diffs.iter().fold(0f32, |m, &d| m.max(d));
    let mean = diffs.iter().map(|&d| d as f64).sum::<f64>() / diffs.len() as f64;
    eprintln!(
        "{variant}/{size} f16 storage: worst 3D intermediate {} relative L2 {:e}; disparity max {max:e} px, mean {mean:e} px",
        worst.1, worst.0
    );
    assert!(
        worst.0 < 3e-3,
        "{variant}/{size}: f16 intermediate {} off by relative L2 {:e}",
        worst.1,
        worst.0
    );
    (max, mean)
}

#[test]
fn f16_storage_tracks_the_f32_reference() {
    // measured on lavapipe: intermediates within 8e-4 relative L2; disparity mean error 0.011 to
    // 0.016 px, max 0.22 to 0.78 px (the fixtures' random weights give flat, sensitive cost volumes).
    // The categorical and continuous modes' f16 kernels are covered in tests/kernels.rs.
    for v in ["categorical_hier", "gcnet"] {
        let (max, mean) = check_f16(v, "64x128");
        assert!(
            max < 1.5 && mean < 0.03,
            "{v}: f16 disparity max {max} px, mean {mean} px"
        );
    }
}

/// Tuning changes the time, not the numbers: after `Engine::tune` the disparity equals the untuned
/// one up to rounding (the tuner's picks depend on the timings, so which layers run in the Winograd
/// form or with other row blocks varies with the machine's load: 2.9e-4 px at a 134-px pixel was seen
/// on a loaded 2-core VM, so the bound is the tiled-vs-untiled test's 5e-4 px, half the bound against
/// the PyTorch reference), and the device's table holds only candidates the kernels support.
#[test]
fn tuning_keeps_the_output() {
    let dir = fixtures().join("categorical");
    let inp = inputs(&dir.join("inputs_50x90.safetensors"));
    let g = gpu();
    let mut e = Engine::from_file(g.clone(), &dir.join("weights.safetensors")).unwrap();
    let before = e.infer(&inp.frame()).unwrap();
    let rows = e.tune(&inp.frame()).unwrap();
    assert!(rows.len() >= 8, "{} layer shapes tuned", rows.len());
    for r in &rows {
        // the choice follows the rule: the default unless another row block is >3% faster, and no
        // row block tried beats the chosen one by more than that margin
        let t = |xb: u32| r.tried.iter().find(|(x, _)| *x == xb).map(|t| t.1);
        assert_eq!(t(r.default_xb), Some(r.default_ms), "{r:?}");
        assert_eq!(t(r.best_xb), Some(r.best_ms), "{r:?}");
        if r.best_xb != r.default_xb {
            assert!(r.best_ms < 0.97 * r.default_ms, "{r:?}");
        }
        assert!(
            r.tried.iter().all(|&(_, ms)| ms >= 0.97 * r.best_ms),
            "{r:?}"
        );
    }
    // the device's table holds exactly the non-default choices
    let changed = rows.iter().filter(|r| r.best_xb != r.default_xb).count();
    assert_eq!(g.tuned_row_blocks().len(), changed, "{rows:?}");
    // the wide layers have several candidates, and the climb tries more than the default there
    assert!(
        rows.iter().filter(|r| r.tried.len() >= 2).count() >= 4,
        "{rows:?}"
    );
    for (k, xb) in g.tuned_row_blocks() {
        assert!(k.candidates().contains(&xb), "{k:?} {xb}");
    }
    assert!(e.tune_report(50, 90).is_some());
    let after = e.infer(&inp.frame()).unwrap();
    assert_close("tuned vs untuned", &after, &before, 5e-4, 0.0, 1e-6);
    // the auto-tuning path of a second engine on the same device: tunes its first frame, same output
    let mut e2 = Engine::from_file(g, &dir.join("weights.safetensors")).unwrap();
    e2.set_auto_tune(true);
    let auto = e2.infer(&inp.frame()).unwrap();
    assert!(e2.tune_report(50, 90).is_some(), "auto-tune ran");
    assert_close("auto-tuned vs untuned", &auto, &before, 5e-4, 0.0, 1e-6);
}
