//! The `ccvnorm` binary end to end: `infer` (Velodyne + calibration, LiDAR maps), `eval` (a tiny Middlebury
//! folder with a broken frame), `demo`, and the errors for bad inputs. Small crops and the reduced-width
//! fixture models keep each inference to a few seconds on lavapipe.
//!
//! Needs an adapter: on a machine without a GPU set `VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.json`.

#[path = "../fuzz/src/seeds.rs"]
mod seeds;

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use ccvnorm::io::{
    colorized_size, parse_ply_header, project_depth, read_kitti_png, read_object_calib, read_pfm,
    read_ply, read_rgb, read_velodyne, write_kitti_png, write_pfm, write_rgb_png, Camera,
    ColorizeOptions, CropRect, DepthToDisparity, PlyFormat, ProjectionOptions,
};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn data(p: &str) -> PathBuf {
    root().join("data").join(p)
}

fn fixture(variant: &str) -> PathBuf {
    root()
        .join("tests/fixtures")
        .join(variant)
        .join("weights.safetensors")
}

fn run<S: AsRef<OsStr>>(args: &[S]) -> Output {
    run_in(&root(), args)
}

fn run_in<S: AsRef<OsStr>>(cwd: &Path, args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ccvnorm"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("running the ccvnorm binary")
}

/// A `ccvnorm` command line, built one option at a time, so that each test states only what it varies.
#[derive(Clone)]
struct Cli(Vec<OsString>);

impl Cli {
    fn new(subcommand: &str) -> Self {
        Cli(vec![subcommand.into()])
    }

    /// Appends `name value`.
    fn opt(mut self, name: &str, value: impl AsRef<OsStr>) -> Self {
        self.0.push(name.into());
        self.0.push(value.as_ref().to_owned());
        self
    }

    /// Appends arguments as they are: flags, `--name=value`, or pairs given as strings.
    fn args<S: AsRef<OsStr>>(mut self, args: &[S]) -> Self {
        self.0.extend(args.iter().map(|a| a.as_ref().to_owned()));
        self
    }

    fn run(&self) -> Output {
        run(&self.0)
    }

    fn run_in(&self, cwd: &Path) -> Output {
        run_in(cwd, &self.0)
    }

    /// Runs with one more environment variable set.
    fn run_env(&self, key: &str, value: &str) -> Output {
        Command::new(env!("CARGO_BIN_EXE_ccvnorm"))
            .args(&self.0)
            .current_dir(root())
            .env(key, value)
            .output()
            .expect("running the ccvnorm binary")
    }
}

/// `infer` on the shipped KITTI stereo pair, no LiDAR yet.
fn infer_kitti_pair() -> Cli {
    Cli::new("infer")
        .opt("--left", data("kitti/left.png"))
        .opt("--right", data("kitti/right.png"))
}

/// `infer` on the shipped KITTI pair with its Velodyne sweep and calibration.
fn infer_kitti_velodyne() -> Cli {
    infer_kitti_pair()
        .opt("--velodyne", data("kitti/velodyne.bin"))
        .opt("--calib", data("kitti/calib.txt"))
}

/// The number in `text` between the first `after` and the next `until`.
fn number_after(text: &str, after: &str, until: &str) -> Option<f64> {
    let rest = text.split(after).nth(1)?;
    rest.split(until).next()?.parse().ok()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[track_caller]
fn assert_ok(o: &Output) -> (String, String) {
    let (out, err) = text(o);
    assert!(
        o.status.success(),
        "ccvnorm failed ({:?})\nstdout:\n{out}\nstderr:\n{err}",
        o.status
    );
    (out, err)
}

/// Fails with a non-zero exit, no panic, and every `needles` in stderr.
#[track_caller]
fn assert_fails(o: &Output, needles: &[&str]) -> String {
    let (out, err) = text(o);
    assert!(
        !o.status.success(),
        "ccvnorm succeeded but should have failed\nstdout:\n{out}\nstderr:\n{err}"
    );
    assert_ne!(o.status.code(), Some(101), "a panic:\n{err}");
    assert!(!err.contains("panicked"), "a panic:\n{err}");
    for n in needles {
        assert!(err.contains(n), "stderr lacks {n:?}:\n{err}");
    }
    err
}

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// Checks the outputs of `infer` in `dir` for a `w x h` run: every file parses with the library's readers.
fn check_outputs(dir: &Path, w: u32, h: u32, with_depth: bool, with_ply: bool) {
    let disp = read_kitti_png(dir.join("disparity.png")).unwrap();
    assert_eq!((disp.width, disp.height), (w, h));
    assert!(
        disp.valid_count() > (w * h / 2) as usize,
        "a dense prediction"
    );
    let pfm = read_pfm(dir.join("disparity.pfm")).unwrap();
    assert_eq!((pfm.width, pfm.height), (w, h));
    for (a, b) in pfm.data.iter().zip(&disp.data) {
        if *b > 0.0 {
            assert!((a - b).abs() <= 1.0 / 512.0 + 1e-6, "pfm {a} vs png {b}");
        }
    }
    let color = read_rgb(dir.join("disparity_color.png")).unwrap();
    assert_eq!(
        (color.width, color.height),
        colorized_size(w, h, &ColorizeOptions::default())
    );
    let (cw, ch, conf) = ccvnorm::confidence::read_png(dir.join("confidence.png")).unwrap();
    assert_eq!((cw, ch), (w, h));
    assert!(conf.iter().all(|c| (0.0..=1.0).contains(c)));
    let depth = dir.join("depth.png");
    assert_eq!(depth.exists(), with_depth, "depth.png");
    if with_depth {
        let d = read_kitti_png(&depth).unwrap();
        assert_eq!((d.width, d.height), (w, h));
        assert!(d.valid_count() > 0);
    }
    let ply = dir.join("points.ply");
    assert_eq!(ply.exists(), with_ply, "points.ply");
    if with_ply {
        let bytes = std::fs::read(&ply).unwrap();
        let head = parse_ply_header(&bytes, &ply).unwrap();
        assert_eq!(head.format, PlyFormat::BinaryLittleEndian);
        let pts = read_ply(&ply).unwrap();
        assert_eq!(pts.len(), head.vertex_count);
        assert!(!pts.is_empty());
        assert!(pts.iter().all(|p| p.z > 0.0 && p.z <= 100.0));
    }
    let leftovers: Vec<_> = files_in(dir)
        .into_iter()
        .filter(|n| n.starts_with(".ccvnorm-tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[test]
fn infer_velodyne_and_calib_end_to_end() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("new/out"); // created, parents too
    let small = infer_kitti_velodyne()
        .opt("--crop", "96x64")
        .opt("--weights", fixture("categorical"));
    let o = small.clone().opt("--out", &out).run();
    let (stdout, _) = assert_ok(&o);
    assert!(stdout.contains("first frame"), "timing printed:\n{stdout}");
    assert!(
        stdout.contains("rows 311..375"),
        "crop described:\n{stdout}"
    );
    for n in [
        "disparity.png",
        "disparity.pfm",
        "disparity_color.png",
        "depth.png",
        "points.ply",
    ] {
        assert!(
            stdout.contains(&out.join(n).display().to_string()),
            "{n} listed"
        );
    }
    check_outputs(&out, 96, 64, true, true);
    // --scale: the model runs at 48x32, the outputs are still 96x64
    let half = tmp.path().join("half");
    let (stdout, _) = assert_ok(&small.opt("--scale", "0.5").opt("--out", &half).run());
    assert!(
        stdout.contains("the model runs at 48x32"),
        "scale described:\n{stdout}"
    );
    check_outputs(&half, 96, 64, true, true);
    // depth.png is f*B / disparity with the calibration's f*B
    let calib = read_object_calib(data("kitti/calib.txt")).unwrap();
    let disp = read_pfm(out.join("disparity.pfm")).unwrap();
    let depth = read_kitti_png(out.join("depth.png")).unwrap();
    for (d, z) in disp.data.iter().zip(&depth.data) {
        let want = (calib.fb() / *d as f64) as f32;
        assert!((z - want).abs() <= 1.0 / 256.0, "depth {z} vs {want}");
    }
}

/// `infer` at a fixed `--scale` whose reach (192 px / scale) the left LiDAR's 99th percentile passes
/// says so on stderr, with the scale `auto` would choose; within reach it says nothing.
#[test]
fn infer_notes_lidar_beyond_the_reach_of_a_fixed_scale() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |scale: &str| {
        let o = infer_kitti_velodyne()
            .opt("--weights", fixture("categorical"))
            .opt("--crop", "128x64")
            .opt("--scale", scale)
            .opt("--out", tmp.path().join(scale))
            .run();
        assert_ok(&o).1
    };
    // the bottom-left 128x64 of the KITTI frame: LiDAR to about 58 px; at 4 the model reaches 48
    let stderr = run("4");
    assert!(
        stderr.contains("the left LiDAR's 99th percentile")
            && stderr.contains("lies beyond what the model reaches at --scale 4 (48 px)")
            && stderr.contains("--scale auto would run this frame at 2"),
        "{stderr}"
    );
    let stderr = run("1");
    assert!(
        !stderr.contains("lies beyond what the model reaches"),
        "{stderr}"
    );
}

/// LiDAR as KITTI 16-bit depth maps, converted with the authors' 0.54*f table (no calibration: no point
/// cloud); the inputs sit in the output folder, which is fine as long as no input is overwritten.
#[test]
fn infer_lidar_depth_maps_authors_convention_into_the_input_folder() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    for f in ["left.png", "right.png", "lidar_depth.png"] {
        std::fs::copy(data(&format!("kitti/{f}")), dir.join(f)).unwrap();
    }
    let calib = read_object_calib(data("kitti/calib.txt")).unwrap();
    let pts = read_velodyne(data("kitti/velodyne.bin")).unwrap();
    let right = project_depth(
        &pts,
        &calib,
        Camera::Right,
        1242,
        375,
        &ProjectionOptions::default(),
    );
    write_kitti_png(dir.join("lidar_depth_right.png"), &right).unwrap();
    let before = files_in(dir);
    let o = Cli::new("infer")
        .opt("--left", dir.join("left.png"))
        .opt("--right", dir.join("right.png"))
        .opt("--lidar-left", dir.join("lidar_depth.png"))
        .opt("--lidar-right", dir.join("lidar_depth_right.png"))
        .opt("--lidar-format", "depth")
        .opt("--focal-convention", "authors")
        .opt("--crop", "64x64")
        .opt("--weights", fixture("continuous"))
        .opt("--out", dir)
        .run();
    let (stdout, stderr) = assert_ok(&o);
    assert!(stdout.contains("0.54*f"), "{stdout}");
    assert!(stderr.contains("points.ply skipped"), "{stderr}");
    check_outputs(dir, 64, 64, true, false);
    // the inputs are untouched
    for f in ["left.png", "right.png", "lidar_depth.png"] {
        assert_eq!(
            std::fs::read(dir.join(f)).unwrap(),
            std::fs::read(data(&format!("kitti/{f}"))).unwrap(),
            "{f} changed"
        );
    }
    let after = files_in(dir);
    // disparity.png, .pfm, _color.png, confidence.png, depth.png (no calibration: no point cloud)
    assert_eq!(after.len(), before.len() + 5, "{after:?}");
    // depth.png uses the same convention: 0.54 * 721.5377 / disparity
    let conv = DepthToDisparity::authors_for_width(1242).unwrap();
    let disp = read_pfm(dir.join("disparity.pfm")).unwrap();
    let depth = read_kitti_png(dir.join("depth.png")).unwrap();
    for (d, z) in disp.data.iter().zip(&depth.data) {
        let want = conv.disp_to_depth(*d);
        assert!((z - want).abs() <= 1.0 / 256.0, "depth {z} vs {want}");
    }
}

#[test]
fn infer_refuses_to_overwrite_an_input_named_like_an_output() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let lidar = dir.join("disparity.png"); // an input with an output's name
    std::fs::copy(data("kitti/lidar_disp.png"), &lidar).unwrap();
    let o = infer_kitti_pair()
        .opt("--lidar-left", &lidar)
        .opt("--lidar-right", &lidar)
        .opt("--crop", "64x64")
        .opt("--weights", fixture("categorical"))
        .opt("--out", dir)
        .run();
    assert_fails(&o, &["refusing to overwrite an input", "disparity.png"]);
    assert_eq!(
        std::fs::read(&lidar).unwrap(),
        std::fs::read(data("kitti/lidar_disp.png")).unwrap()
    );
    assert_eq!(files_in(dir), vec!["disparity.png"], "nothing written");
}

#[test]
fn infer_with_gcnet_ignores_lidar_politely() {
    // Both runs stop on purpose before inference (a 16x16 crop is below the network's minimum), after the
    // LiDAR handling: GC-Net weights need no LiDAR argument, and LiDAR arguments only get a note.
    let tmp = tempfile::tempdir().unwrap();
    let tail = |cli: Cli| {
        cli.opt("--crop", "16x16")
            .opt("--weights", fixture("gcnet"))
            .opt("--out", tmp.path().join("o"))
            .run()
    };
    let o = tail(infer_kitti_pair());
    // 16x16 is below the network's minimum: a clear error, not a LiDAR complaint
    let err = assert_fails(&o, &["at least 32x32"]);
    assert!(!err.contains("LiDAR"), "{err}");
    assert!(
        !tmp.path().join("o").exists(),
        "no output folder on failure"
    );
    // and with LiDAR arguments, a note says they are ignored
    let o = tail(infer_kitti_velodyne());
    assert_fails(
        &o,
        &["GC-Net weights, which use no LiDAR", "at least 32x32"],
    );
}

#[test]
fn bad_inputs_fail_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let out = dir.join("out");
    let base = |left: &Path, right: &Path, velo: &Path, calib: &Path, weights: &Path| {
        Cli::new("infer")
            .opt("--left", left)
            .opt("--right", right)
            .opt("--velodyne", velo)
            .opt("--calib", calib)
            .opt("--crop", "64x64")
            .opt("--weights", weights)
            .opt("--out", &out)
            .run()
    };
    let (l, r, v, c, w) = (
        data("kitti/left.png"),
        data("kitti/right.png"),
        data("kitti/velodyne.bin"),
        data("kitti/calib.txt"),
        fixture("categorical"),
    );
    let s = |p: &Path| p.display().to_string();

    // missing left image
    let missing = dir.join("no_such_left.png");
    assert_fails(&base(&missing, &r, &v, &c, &w), &[&s(&missing)]);

    // left/right of different sizes: both named
    let other = data("middlebury-motorcycle/right.png");
    assert_fails(
        &base(&l, &other, &v, &c, &w),
        &[&s(&l), &s(&other), "1242x375", "741x500"],
    );

    // a Velodyne file whose length is not a multiple of 16
    let bad_velo = dir.join("short.bin");
    std::fs::write(&bad_velo, [0u8; 17]).unwrap();
    assert_fails(
        &base(&l, &r, &bad_velo, &c, &w),
        &[&s(&bad_velo), "multiple of 16"],
    );

    // a calibration without P2
    let text = std::fs::read_to_string(&c).unwrap();
    let no_p2: String = text
        .lines()
        .filter(|l| !l.starts_with("P2:"))
        .map(|l| format!("{l}\n"))
        .collect();
    let bad_calib = dir.join("calib_no_p2.txt");
    std::fs::write(&bad_calib, no_p2).unwrap();
    assert_fails(&base(&l, &r, &v, &bad_calib, &w), &[&s(&bad_calib), "P2"]);

    // a corrupt weights file
    let bad_w = dir.join("corrupt.safetensors");
    std::fs::write(&bad_w, b"this is not a safetensors file at all").unwrap();
    assert_fails(&base(&l, &r, &v, &c, &bad_w), &[&s(&bad_w)]);

    // a missing weights file, with the hint
    let no_w = dir.join("absent.safetensors");
    assert_fails(
        &base(&l, &r, &v, &c, &no_w),
        &[&s(&no_w), "weights/README.md"],
    );

    // a LiDAR map of the wrong size
    let small = dir.join("small_lidar.png");
    std::fs::copy(data("middlebury-motorcycle/disp_gt.png"), &small).unwrap();
    let o = infer_kitti_pair()
        .opt("--lidar-left", &small)
        .opt("--lidar-right", &small)
        .opt("--weights", &w)
        .opt("--out", &out)
        .run();
    assert_fails(&o, &[&s(&small), "size mismatch"]);

    // a LiDAR model without LiDAR
    let o = infer_kitti_pair()
        .opt("--weights", &w)
        .opt("--out", &out)
        .run();
    assert_fails(&o, &["--velodyne"]);

    // depth maps without any focal*baseline
    let o = infer_kitti_pair()
        .opt("--lidar-left", data("kitti/lidar_depth.png"))
        .opt("--lidar-right", data("kitti/lidar_depth.png"))
        .opt("--lidar-format", "depth")
        .opt("--weights", &w)
        .opt("--out", &out)
        .run();
    assert_fails(&o, &["lidar_depth.png", "--calib"]);

    // a crop larger than the image
    let o = infer_kitti_velodyne()
        .opt("--crop", "2000x64")
        .opt("--weights", &w)
        .opt("--out", &out)
        .run();
    assert_fails(&o, &[&s(&l), "does not fit"]);

    // --velodyne without --calib is a usage error
    let o = infer_kitti_pair()
        .opt("--velodyne", &v)
        .opt("--out", &out)
        .run();
    assert_fails(&o, &["--calib"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        !out.exists(),
        "no output folder after any of these failures"
    );
}

/// Writes a `w x h` crop at (x, y) of the Middlebury Motorcycle pair as a scene folder in the Middlebury
/// layout (im0.png, im1.png, disp0GT.pfm).
fn middlebury_scene(dir: &Path, x: u32, y: u32, w: u32, h: u32) {
    std::fs::create_dir_all(dir).unwrap();
    let rect = CropRect {
        x,
        y,
        width: w,
        height: h,
    };
    let src = |f: &str| data(&format!("middlebury-motorcycle/{f}"));
    let l = read_rgb(src("left.png")).unwrap();
    let r = read_rgb(src("right.png")).unwrap();
    let gt = read_pfm(src("disp_gt.pfm")).unwrap();
    write_rgb_png(dir.join("im0.png"), &l.crop(&rect, dir).unwrap()).unwrap();
    write_rgb_png(dir.join("im1.png"), &r.crop(&rect, dir).unwrap()).unwrap();
    write_pfm(dir.join("disp0GT.pfm"), &gt.crop(&rect, dir).unwrap()).unwrap();
}

#[test]
fn eval_middlebury_reports_and_skips_a_broken_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("middlebury");
    middlebury_scene(&ds.join("a_good"), 300, 200, 64, 64);
    middlebury_scene(&ds.join("b_broken"), 300, 200, 64, 64);
    // the broken frame's right image has another size
    let r = read_rgb(data("middlebury-motorcycle/right.png")).unwrap();
    let small = CropRect {
        x: 0,
        y: 0,
        width: 48,
        height: 40,
    };
    let broken_right = ds.join("b_broken/im1.png");
    write_rgb_png(&broken_right, &r.crop(&small, &ds).unwrap()).unwrap();

    let out = tmp.path().join("eval");
    let o = Cli::new("eval")
        .opt("--dataset", &ds)
        .opt("--layout", "middlebury")
        .opt("--weights", fixture("categorical"))
        .opt("--out", &out)
        .run();
    let stderr = assert_fails(
        &o,
        &[
            "b_broken",
            &broken_right.display().to_string(),
            "1 of 2 frames failed",
        ],
    );
    let (stdout, _) = text(&o);
    assert!(stdout.contains("a_good"), "table:\n{stdout}\n{stderr}");

    // metrics.csv: the good frame and the mean row, not the broken one
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3, "{csv}");
    assert!(lines[0]
        .starts_with("frame,frames,disp_valid_px,err_1px,err_2px,err_3px,d1,rmse_px,mae_px"));
    assert!(lines[1].starts_with("a_good,1,"), "{csv}");
    assert!(lines[2].starts_with("mean,1,"), "{csv}");
    assert!(!csv.contains("b_broken"));
    let row: Vec<&str> = lines[1].split(',').collect();
    let valid: u64 = row[2].parse().unwrap();
    assert!(valid > 2000, "GT pixels of a 64x64 crop: {valid}");
    for v in &row[3..9] {
        let x: f64 = v.parse().unwrap();
        assert!(x.is_finite() && x >= 0.0);
    }

    // metrics.json: the same numbers plus the failure
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(json["layout"], "middlebury");
    assert_eq!(json["frames"].as_array().unwrap().len(), 1);
    assert_eq!(json["frames"][0]["frame"], "a_good");
    assert_eq!(json["mean"]["frames"], 1);
    assert_eq!(json["failed"][0]["frame"], "b_broken");
    assert!(json["failed"][0]["error"]
        .as_str()
        .unwrap()
        .contains("im1.png"));
    let e1: f64 = row[3].parse().unwrap();
    assert!((json["frames"][0]["err_1px"].as_f64().unwrap() - e1).abs() < 1e-12);

    // the error map: the frame's size plus the scale bar
    let em = read_rgb(out.join("error_maps/a_good.png")).unwrap();
    assert_eq!(
        (em.width, em.height),
        colorized_size(64, 64, &ColorizeOptions::default())
    );
    assert!(!out.join("error_maps/b_broken.png").exists());
}

/// The two KITTI layouts, one small frame each (the sample frame stands in for every file; its LiDAR depth
/// map doubles as ground truth).
#[test]
fn eval_kitti_layouts() {
    let tmp = tempfile::tempdir().unwrap();
    let k = |f: &str| data(&format!("kitti/{f}"));
    let put = |dst: PathBuf, src: PathBuf| {
        std::fs::create_dir_all(dst.parent().unwrap()).unwrap();
        std::fs::copy(src, dst).unwrap();
    };

    // kitti2015: training/ with an object-format calib/, LiDAR as the authors copy it (velodyne_2/NNNNNN.png);
    // the second frame has no LiDAR and is left out, as in the paper
    let t = tmp.path().join("kitti2015/training");
    for id in ["000000", "000001"] {
        put(t.join(format!("image_2/{id}_10.png")), k("left.png"));
        put(t.join(format!("image_3/{id}_10.png")), k("right.png"));
        put(
            t.join(format!("disp_noc_0/{id}_10.png")),
            k("lidar_disp.png"),
        );
    }
    put(t.join("velodyne_2/000000.png"), k("lidar_depth.png"));
    put(t.join("velodyne_3/000000.png"), k("lidar_depth.png"));
    put(t.join("calib/000000.txt"), k("calib.txt"));
    let out = tmp.path().join("out2015");
    let small = |dataset: &Path, layout: &str| {
        Cli::new("eval")
            .opt("--dataset", dataset)
            .opt("--layout", layout)
            .opt("--crop", "64x64")
            .args(&["--score-input-pixels"])
            .opt("--weights", fixture("categorical"))
    };
    let o = small(&tmp.path().join("kitti2015"), "kitti2015")
        .opt("--out", &out)
        .run();
    let (stdout, stderr) = assert_ok(&o);
    assert!(stderr.contains("1 frame has no velodyne_2"), "{stderr}");
    assert!(stdout.contains("from the calibration"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(csv.lines().nth(1).unwrap().starts_with("000000_10,1,"));
    assert!(out.join("error_maps/000000_10.png").exists());

    // kitti-depth-completion: a date folder with two drives, raw images under image_0x/data/, the authors'
    // focal table (no calibration); --limit 1 takes the first drive only
    let date = tmp.path().join("2011_09_26");
    for drive in ["drive_a_sync", "drive_b_sync"] {
        let d = date.join(drive);
        let n = "0000000005.png";
        put(d.join("image_02/data").join(n), k("left.png"));
        put(d.join("image_03/data").join(n), k("right.png"));
        put(
            d.join("proj_depth/velodyne_raw/image_02").join(n),
            k("lidar_depth.png"),
        );
        put(
            d.join("proj_depth/velodyne_raw/image_03").join(n),
            k("lidar_depth.png"),
        );
        put(
            d.join("proj_depth/groundtruth/image_02").join(n),
            k("lidar_depth.png"),
        );
    }
    let out = tmp.path().join("outkdc");
    let o = small(&date, "kitti-depth-completion")
        .opt("--limit", "1")
        .opt("--out", &out)
        .run();
    let (stdout, _) = assert_ok(&o);
    assert!(stdout.contains("1 of 2 frames"), "{stdout}");
    assert!(stdout.contains("0.54*f"), "{stdout}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let f = &json["frames"][0];
    assert_eq!(f["frame"], "drive_a_sync/0000000005");
    for key in [
        "err_3px",
        "d1",
        "rmse_px",
        "rmse_mm",
        "mae_mm",
        "irmse_1km",
        "imae_1km",
        "mre",
    ] {
        assert!(f[key].as_f64().unwrap().is_finite(), "{key}: {f}");
    }
    assert_eq!(f["depth_valid_px"], f["disp_valid_px"]);
    assert!(out.join("error_maps/drive_a_sync_0000000005.png").exists());
}

fn eval_json(cli: Cli, out: &Path) -> serde_json::Value {
    assert_ok(&cli.opt("--out", out).run());
    serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap()
}

/// The honest comparison: the LiDAR-only fill, another method's disparity files and a model are scored on
/// exactly the same pixels (the held-out area, never an input point), on the KITTI frame with its sweep split
/// by area.
#[test]
fn eval_baselines_and_model_score_the_same_held_out_pixels() {
    let tmp = tempfile::tempdir().unwrap();
    let kitti = |holdout: &str| {
        Cli::new("eval")
            .opt("--dataset", data("kitti"))
            .opt("--layout", "kitti-velodyne")
            .opt("--crop", "160x96")
            .opt("--holdout", holdout)
    };
    let common = || kitti("tiles:32:1");
    let near = eval_json(
        common().opt("--method", "lidar-nearest"),
        &tmp.path().join("near"),
    );
    // a constant 12 px disparity map at the frame's full size
    let files = tmp.path().join("files");
    std::fs::create_dir_all(&files).unwrap();
    let mut c = ccvnorm::io::DispMap::zeros(1242, 375);
    c.data.iter_mut().for_each(|v| *v = 12.0);
    write_kitti_png(files.join("kitti.png"), &c).unwrap();
    let fil = eval_json(
        common()
            .opt("--method", "files")
            .opt("--disparity-dir", &files)
            .args(&["--save-disparity"]),
        &tmp.path().join("fil"),
    );
    let model = eval_json(
        common().opt("--weights", fixture("categorical")),
        &tmp.path().join("model"),
    );
    let px = near["mean"]["disp_valid_px"].as_u64().unwrap();
    assert!(px > 100, "scored pixels: {px}");
    assert_eq!(fil["mean"]["disp_valid_px"].as_u64(), Some(px));
    assert_eq!(model["mean"]["disp_valid_px"].as_u64(), Some(px));
    for j in [&near, &fil, &model] {
        assert_eq!(j["holdout"], "tiles:32:1");
        assert_eq!(j["score_input_pixels"], false);
    }
    assert_eq!(near["method"], "lidar-nearest");
    assert_eq!(fil["method"], "files");
    assert_eq!(model["method"], "model");
    // the nearest fill reproduces every input point exactly; held-out points are not all that close
    assert_eq!(near["mean"]["input_bad_3px"].as_f64(), Some(0.0));
    assert_eq!(near["mean"]["input_mae_px"].as_f64(), Some(0.0));
    assert!(near["mean"]["mae_px"].as_f64().unwrap() > 0.0);
    // the constant map: its MAE is the mean |12 - gt| over the scored pixels, so it differs from the fill's
    let (m_near, m_fil) = (
        near["mean"]["mae_px"].as_f64().unwrap(),
        fil["mean"]["mae_px"].as_f64().unwrap(),
    );
    assert!((m_near - m_fil).abs() > 1e-6, "{m_near} vs {m_fil}");
    // --save-disparity writes the scored pixels: exactly disp_valid_px of them, and the constant map's MAE
    // recomputed from them is the one reported
    let gt = ccvnorm::io::read_disparity(tmp.path().join("fil/ground_truth/kitti.png")).unwrap();
    assert_eq!((gt.width, gt.height), (160, 96));
    let scored: Vec<f32> = gt.data.iter().copied().filter(|&v| v > 0.0).collect();
    assert_eq!(scored.len() as u64, px);
    let mae = scored.iter().map(|&g| (12.0 - g as f64).abs()).sum::<f64>() / px as f64;
    assert!((mae - m_fil).abs() < 2e-3, "{mae} vs {m_fil}");
    let pred = ccvnorm::io::read_disparity(tmp.path().join("fil/disparity/kitti.png")).unwrap();
    assert!(pred.data.iter().all(|&v| v == 12.0));
    // plain bad-N beside the authors' err_Npx
    for k in ["bad_1px", "bad_2px", "bad_3px", "err_3px", "input_bad_3px"] {
        let v = model["mean"][k].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{k} = {v}");
    }
    // a thinner input is scored on the same pixels, with about half the input points
    let half = eval_json(
        common()
            .opt("--method", "lidar-nearest")
            .opt("--input-fraction", "0.5"),
        &tmp.path().join("half"),
    );
    assert_eq!(half["mean"]["disp_valid_px"].as_u64(), Some(px));
    let (n1, n5) = (
        near["mean"]["input_px"].as_f64().unwrap(),
        half["mean"]["input_px"].as_f64().unwrap(),
    );
    assert!(
        (0.35..0.65).contains(&(n5 / n1)),
        "{n5} of {n1} input points kept"
    );
    // complementary phases score disjoint points: together, more than either
    let other = eval_json(
        kitti("tiles:32:0").opt("--method", "lidar-nearest"),
        &tmp.path().join("near0"),
    );
    assert_ne!(other["mean"]["disp_valid_px"].as_u64(), Some(px));
}

#[test]
fn eval_method_and_holdout_errors_are_clear() {
    let tmp = tempfile::tempdir().unwrap();
    let base = |extra: &[&str]| -> Output {
        Cli::new("eval")
            .opt("--dataset", data("kitti"))
            .opt("--layout", "kitti-velodyne")
            .opt("--crop", "64x64")
            .opt("--out", tmp.path().join("o"))
            .args(extra)
            .run()
    };
    assert_fails(&base(&["--holdout", "tiles:2"]), &["tiles:2", "tiles:N"]);
    assert_fails(
        &base(&["--holdout", "none", "--method", "lidar-nearest"]),
        &["--holdout must be"],
    );
    assert_fails(&base(&["--method", "files"]), &["--disparity-dir"]);
    assert_fails(
        &base(&["--method", "lidar-nearest", "--input-fraction", "0"]),
        &["--input-fraction must be in (0, 1]"],
    );
    let empty = tmp.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = empty.display().to_string();
    assert_fails(
        &base(&["--method", "files", "--disparity-dir", &e]),
        &["kitti.png", "1 of 1 frames failed"],
    );
    assert_fails(
        &base(&["--method", "lidar-nearest", "--disparity-dir", &e]),
        &["only used with --method files"],
    );
    for bad in ["0", "4.5", "-0.5", "half"] {
        let arg = format!("--scale={bad}");
        assert_fails(&base(&[&arg]), &[&format!("--scale {bad}:")]);
    }
    assert_fails(
        &base(&["--method", "lidar-nearest", "--scale", "0.5"]),
        &["--scale is only used with --method model"],
    );
}

/// `eval --layout middlebury --save-disparity` of the test's categorical model on `ds`, `extra` after
/// `--out`; asserts success and returns the output and metrics.json.
fn eval_middlebury_scene(ds: &Path, extra: &[&str], out: &Path) -> (Output, serde_json::Value) {
    let o = Cli::new("eval")
        .opt("--dataset", ds)
        .opt("--layout", "middlebury")
        .opt("--weights", fixture("categorical"))
        .args(&["--save-disparity"])
        .opt("--out", out)
        .args(extra)
        .run();
    assert_ok(&o);
    let json = serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap());
    (o, json.unwrap())
}

/// `eval --scale`: the model runs on a shrunk frame and is scored at the frame's size, on exactly the
/// pixels a full-size run scores; ground truth beyond the model's 192 px gets a note that names a
/// scale which brings it within reach; `auto` shrinks such a frame by its LiDAR.
#[test]
fn eval_scale_scores_the_same_pixels_and_flags_out_of_reach_ground_truth() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("far");
    // a Motorcycle crop with its ground truth times 4: disparities up to about 240 px
    middlebury_scene(&ds, 300, 200, 128, 64);
    let mut gt = read_pfm(ds.join("disp0GT.pfm")).unwrap();
    for d in gt.data.iter_mut().filter(|d| d.is_finite()) {
        *d *= 4.0;
    }
    write_pfm(ds.join("disp0GT.pfm"), &gt).unwrap();
    let over = gt
        .data
        .iter()
        .filter(|d| d.is_finite() && **d >= 192.0)
        .count();
    assert!(
        over * 100 > gt.data.len(),
        "the test needs GT beyond 192 px: {over}"
    );
    let eval = |extra: &[&str], out: &Path| eval_middlebury_scene(&ds, extra, out);
    let (full, jf) = eval(&["--scale", "1"], &tmp.path().join("full"));
    let (_, stderr) = text(&full);
    assert!(
        stderr.contains("beyond the model's 192 px") && stderr.contains("--scale 0.5"),
        "note on out-of-reach ground truth:\n{stderr}"
    );
    let (half, jh) = eval(&["--scale", "0.5"], &tmp.path().join("half"));
    let (stdout, stderr) = text(&half);
    assert!(!stderr.contains("beyond the model's"), "{stderr}");
    assert_eq!(jh["scale"], "0.5");
    assert_eq!(jf["scale"], "1");
    assert_eq!(jh["scales"][0]["scale"], 0.5);
    let px = |j: &serde_json::Value| j["frames"][0]["disp_valid_px"].as_u64().unwrap();
    assert_eq!(px(&jf), px(&jh), "the same scored pixels:\n{stdout}");
    // the saved disparity is at the frame's size, and its scored ground truth is the same file
    let d = read_kitti_png(tmp.path().join("half/disparity/far.png")).unwrap();
    assert_eq!((d.width, d.height), (128, 64));
    assert_eq!(
        std::fs::read(tmp.path().join("half/ground_truth/far.png")).unwrap(),
        std::fs::read(tmp.path().join("full/ground_truth/far.png")).unwrap()
    );
    // the shrunk run's disparity is in the frame's pixels: it reaches past 192 px where the
    // full-size run cannot (its soft-argmin ends at 191)
    let dmax = d.data.iter().copied().fold(0.0f32, f32::max);
    let f = read_kitti_png(tmp.path().join("full/disparity/far.png")).unwrap();
    let fmax = f.data.iter().copied().fold(0.0f32, f32::max);
    assert!(fmax < 192.0, "full size: {fmax}");
    assert!(dmax > 192.0, "at --scale 0.5 the output reaches {dmax} px");
    // `auto` (the default) shrinks this frame, whose LiDAR reaches beyond the range, just enough to
    // bring its 99th percentile within it, and scores the same pixels
    let (auto, ja) = eval(&[], &tmp.path().join("auto"));
    let (stdout, _) = text(&auto);
    assert_eq!(ja["scale"], "auto");
    let s = ja["scales"][0]["scale"].as_f64().unwrap();
    let top = number_after(
        &stdout,
        "99th percentile of the left LiDAR's points: ",
        " px",
    )
    .unwrap_or_else(|| panic!("the choice is said:\n{stdout}"));
    assert!(top > 192.0, "the LiDAR reaches beyond the range: {top}");
    assert!(
        s < 1.0 && s * top <= 192.05 && (s + 0.05) * top > 191.95,
        "auto {s} for a 99th percentile of {top} px"
    );
    assert!(stdout.contains(&format!("scale auto: {s} ")), "{stdout}");
    assert_eq!(px(&jf), px(&ja));
    // and it is the run a fixed --scale of that value makes
    let (_, js) = eval(&["--scale", &s.to_string()], &tmp.path().join("fixed"));
    assert_eq!(js["scales"][0]["scale"].as_f64(), Some(s));
    let read = |d: &str| read_kitti_png(tmp.path().join(d).join("disparity/far.png")).unwrap();
    assert_eq!(read("auto").data, read("fixed").data);
    assert_ne!(read("auto").data, read("full").data);
}

/// `--scale auto` on a device with too little memory for the scale it asks for: lowered, in steps,
/// to one that fits (said), or, where none does, the engine's error with what it needs.
#[test]
fn eval_scale_auto_lowers_the_scale_to_what_the_memory_holds() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("near");
    middlebury_scene(&ds, 300, 200, 128, 64);
    let eval = |limit: &str, out: &Path| {
        Cli::new("eval")
            .opt("--dataset", &ds)
            .opt("--layout", "middlebury")
            .opt("--weights", fixture("categorical"))
            .opt("--out", out)
            .run_env("CCVNORM_MEMORY_LIMIT", limit)
    };
    // 2 (the rule's choice for this frame) needs about 150 MiB on lavapipe
    let out = tmp.path().join("tight");
    let o = eval("100M", &out);
    let (stdout, _) = assert_ok(&o);
    let j: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let s = j["scales"][0]["scale"].as_f64().unwrap();
    assert!(s < 2.0, "{stdout}");
    assert!(
        stdout.contains("lowered from 2: at ")
            && stdout.contains(
                "would not fit the device's memory (--storage f16 halves the activations)"
            ),
        "{stdout}"
    );
    // nothing fits: the frame fails with the engine's memory error, and the note says so
    let o = eval("4M", &tmp.path().join("none"));
    let (stdout, stderr) = text(&o);
    assert!(!o.status.success());
    assert!(
        stdout.contains("no scale down to 0.25 fits the device's memory"),
        "{stdout}"
    );
    let all = format!("{stdout}{stderr}");
    assert!(all.contains("does not fit the device: needs"), "{all}");
}

/// `eval --scale auto` enlarges a frame whose LiDAR uses little of the model's range (a quarter-size
/// Middlebury crop: 7-60 px) and scores it at the frame's size, on the pixels a run at 1 scores;
/// `--max-scale` caps it; a fixed scale above 1 works the same way.
#[test]
fn eval_scale_auto_enlarges_a_frame_of_small_disparities() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = tmp.path().join("near");
    middlebury_scene(&ds, 300, 200, 128, 64);
    let eval = |extra: &[&str], out: &Path| eval_middlebury_scene(&ds, extra, out);
    let (_, j1) = eval(&["--scale", "1"], &tmp.path().join("one"));
    let (auto, ja) = eval(&[], &tmp.path().join("auto"));
    let (stdout, _) = text(&auto);
    assert_eq!(ja["scales"][0]["scale"], 2.0, "{stdout}");
    assert!(
        stdout.contains("the model runs at 256x128"),
        "the size is said:\n{stdout}"
    );
    let (_, jc) = eval(&["--max-scale", "1.5"], &tmp.path().join("capped"));
    assert_eq!(jc["scales"][0]["scale"], 1.5);
    let (_, j2) = eval(&["--scale", "2"], &tmp.path().join("two"));
    assert_eq!(j2["scales"][0]["scale"], 2.0);
    let px = |j: &serde_json::Value| j["frames"][0]["disp_valid_px"].as_u64().unwrap();
    assert_eq!(px(&j1), px(&ja));
    // the enlarged runs come back at the frame's size and in its pixels; auto at 2 is --scale 2
    let read = |d: &str| read_kitti_png(tmp.path().join(d).join("disparity/near.png")).unwrap();
    let (one, a, two) = (read("one"), read("auto"), read("two"));
    assert_eq!((a.width, a.height), (128, 64));
    assert_eq!(a.data, two.data);
    assert_ne!(a.data, one.data);
    let mean = |m: &ccvnorm::io::DispMap| {
        m.data.iter().map(|&v| v as f64).sum::<f64>() / m.data.len() as f64
    };
    assert!(
        (mean(&a) - mean(&one)).abs() < 0.5 * mean(&one),
        "in the frame's pixels: mean {} at 2, {} at 1",
        mean(&a),
        mean(&one)
    );
    for bad in ["0.5", "4.5", "x"] {
        let o = Cli::new("eval")
            .opt("--dataset", &ds)
            .opt("--layout", "middlebury")
            .opt("--weights", fixture("categorical"))
            .opt("--out", tmp.path().join("bad"))
            .opt("--max-scale", bad)
            .run();
        assert_fails(&o, &[&format!("--max-scale {bad}")]);
    }
}

#[test]
fn eval_refuses_a_missing_or_foreign_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    for layout in [
        "kitti2015",
        "kitti-depth-completion",
        "middlebury",
        "kitti-velodyne",
    ] {
        let o = Cli::new("eval")
            .opt("--dataset", tmp.path())
            .opt("--layout", layout)
            .opt("--weights", fixture("categorical"))
            .opt("--out", tmp.path().join("out"))
            .run();
        assert_fails(&o, &[&tmp.path().display().to_string()]);
    }
    assert!(!tmp.path().join("out").exists());
}

#[test]
fn demo_runs_the_shipped_frame_with_given_weights() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    // no subcommand: the demo, with its options at the top level
    let o = Cli(Vec::new())
        .opt("--weights", fixture("categorical"))
        .opt("--crop", "64x64")
        .opt("--out", &out)
        .run_in(tmp.path());
    let (stdout, _) = assert_ok(&o);
    assert!(stdout.contains("demo:"), "{stdout}");
    assert!(stdout.contains("first frame"), "{stdout}");
    check_outputs(&out, 64, 64, true, true);
}

#[test]
fn demo_without_weights_says_which_file_and_where_to_read() {
    let tmp = tempfile::tempdir().unwrap();
    let absent = tmp.path().join("ccvnorm_full.safetensors");
    let o = Cli::new("demo")
        .opt("--weights", &absent)
        .opt("--out", tmp.path().join("o"))
        .run_in(tmp.path());
    assert_fails(&o, &[&absent.display().to_string(), "weights/README.md"]);
    assert!(
        !tmp.path().join("o").exists(),
        "no output folder for a failed demo"
    );
}

#[test]
fn devices_and_run_tensors_still_work() {
    let o = run(&["devices"]);
    let (stdout, _) = assert_ok(&o);
    assert!(stdout.contains("max_buffer_size"), "{stdout}");
    // run-tensors keeps its own input guard
    let w = fixture("gcnet");
    let o = Cli::new("run-tensors")
        .opt("--weights", &w)
        .opt("--inputs", &w)
        .opt("--out", &w)
        .run();
    assert_fails(&o, &["refusing to write an output over an input"]);
}

/// `--storage f16` runs end to end (stating it and its halved plan), agrees with f32 to a fraction of
/// a pixel on the real KITTI crop, and a bad CCVNORM_STORAGE is an error that names the setting.
#[test]
fn infer_with_f16_storage() {
    let tmp = tempfile::tempdir().unwrap();
    let mut disp = Vec::new();
    let mut mib = Vec::new();
    for storage in ["f32", "f16"] {
        let out = tmp.path().join(storage);
        let o = infer_kitti_velodyne()
            .opt("--crop", "160x96")
            .opt("--weights", root().join("weights/ccvnorm_full.safetensors"))
            .opt("--storage", storage)
            .opt("--out", &out)
            .run();
        let (stdout, _) = assert_ok(&o);
        assert!(
            stdout.contains(&format!("({storage} activations")),
            "storage stated:\n{stdout}"
        );
        let plan = stdout.lines().find(|l| l.starts_with("plan:")).unwrap();
        let m =
            number_after(plan, "about ", " ").unwrap_or_else(|| panic!("planned MiB in {plan:?}"));
        // the activations only: the Winograd scratch (f32 in either storage) is stated apart
        let scratch: f64 = plan
            .split(", ")
            .find(|p| p.ends_with("MiB Winograd scratch)"))
            .and_then(|p| p.split(' ').next())
            .map_or(0.0, |s| s.parse().unwrap());
        mib.push(m - scratch);
        disp.push(read_pfm(out.join("disparity.pfm")).unwrap().data);
    }
    assert!(
        mib[1] < 0.6 * mib[0],
        "f16 plan {} MiB of activations vs f32 {} MiB",
        mib[1],
        mib[0]
    );
    let n = disp[0].len();
    let diffs: Vec<f32> = disp[0]
        .iter()
        .zip(&disp[1])
        .map(|(a, b)| (a - b).abs())
        .collect();
    let max = diffs.iter().fold(0f32, |m, &d| m.max(d));
    let mean = diffs.iter().sum::<f32>() / n as f32;
    assert!(
        max < 1.0 && mean < 0.05,
        "f16 vs f32: max {max} px, mean {mean} px"
    );
    let bad = infer_kitti_pair()
        .opt("--weights", fixture("gcnet"))
        .opt("--out", tmp.path().join("bad"));
    let o = Command::new(env!("CARGO_BIN_EXE_ccvnorm"))
        .args(&bad.0)
        .env("CCVNORM_STORAGE", "f8")
        .output()
        .unwrap();
    assert_fails(&o, &["'f8'", "CCVNORM_STORAGE"]);
    assert!(
        !tmp.path().join("bad").exists(),
        "no output for a refused run"
    );
}

/// `infer` writes confidence.png (16-bit, value/65535), and `--min-confidence C` invalidates exactly the
/// less confident pixels of disparity.png and depth.png; a C outside [0, 1] is refused.
#[test]
fn infer_confidence_and_min_confidence() {
    let tmp = tempfile::tempdir().unwrap();
    let infer = |out: &Path, extra: &[&str]| {
        infer_kitti_velodyne()
            .opt("--crop", "96x64")
            .opt("--weights", fixture("categorical"))
            .opt("--out", out)
            .args(extra)
            .run()
    };
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let (stdout, _) = assert_ok(&infer(&a, &[]));
    assert!(stdout.contains("confidence: mean"), "{stdout}");
    assert!(stdout.contains(&a.join("confidence.png").display().to_string()));
    let (w, h, conf) = ccvnorm::confidence::read_png(a.join("confidence.png")).unwrap();
    assert_eq!((w, h), (96, 64));
    assert!(conf.iter().all(|c| (0.0..=1.0).contains(c)));
    let mut sorted = conf.clone();
    sorted.sort_by(f32::total_cmp);
    let min = sorted[sorted.len() / 2]; // the median: about half the pixels go
    let (stdout, _) = assert_ok(&infer(&b, &["--min-confidence", &format!("{min}")]));
    assert!(stdout.contains("invalidated"), "{stdout}");
    let full = read_kitti_png(a.join("disparity.png")).unwrap();
    let masked = read_kitti_png(b.join("disparity.png")).unwrap();
    let depth = read_kitti_png(b.join("depth.png")).unwrap();
    let q = 0.5 / 65535.0; // confidence.png's rounding
    let (mut kept, mut dropped) = (0, 0);
    for (i, &c) in conf.iter().enumerate() {
        if c > min + q {
            assert_eq!(masked.data[i], full.data[i], "pixel {i} kept");
            kept += 1;
        } else if c < min - q {
            assert_eq!(masked.data[i], 0.0, "pixel {i} invalidated");
            assert_eq!(depth.data[i], 0.0, "pixel {i} invalidated in depth.png");
            dropped += 1;
        }
    }
    assert!(
        kept > 1000 && dropped > 1000,
        "{kept} kept, {dropped} dropped"
    );
    assert_fails(
        &infer(&tmp.path().join("c"), &["--min-confidence", "1.5"]),
        &["--min-confidence 1.5", "[0, 1]"],
    );
}

/// A folder of `n` numbered frames (`left/`, `right/`, `velodyne/NNNNNN.bin`, `calib.txt`), each the
/// shipped KITTI pair with the sweep `velodyne`.
fn numbered_frames(dir: &Path, n: usize, velodyne: &Path) {
    for d in ["left", "right", "velodyne"] {
        std::fs::create_dir_all(dir.join(d)).unwrap();
    }
    std::fs::copy(data("kitti/calib.txt"), dir.join("calib.txt")).unwrap();
    for i in 0..n {
        let f = format!("{i:06}");
        std::fs::copy(data("kitti/left.png"), dir.join(format!("left/{f}.png"))).unwrap();
        std::fs::copy(data("kitti/right.png"), dir.join(format!("right/{f}.png"))).unwrap();
        std::fs::copy(velodyne, dir.join(format!("velodyne/{f}.bin"))).unwrap();
    }
}

/// `infer --sequence` on a 21-frame KITTI raw drive made from the shipped frame (odd frames with half
/// the LiDAR points, so neighbouring frames differ; frame 7's sweep truncated): 20 frames run through
/// one engine with the latency summary, the bad one is reported and skipped (non-zero exit naming it),
/// and each frame's outputs are what a single `infer` of that frame writes.
#[test]
fn infer_sequence_kitti_raw_drive() {
    let tmp = tempfile::tempdir().unwrap();
    let date = tmp.path().join("2011_09_26");
    let drive = date.join("2011_09_26_drive_0001_sync");
    for d in ["image_02/data", "image_03/data", "velodyne_points/data"] {
        std::fs::create_dir_all(drive.join(d)).unwrap();
    }
    let (cam, velo) =
        seeds::raw_calib_pair(&std::fs::read_to_string(data("kitti/calib.txt")).unwrap());
    std::fs::write(date.join("calib_cam_to_cam.txt"), cam).unwrap();
    std::fs::write(date.join("calib_velo_to_cam.txt"), velo).unwrap();
    let sweep = std::fs::read(data("kitti/velodyne.bin")).unwrap();
    let half: Vec<u8> = sweep
        .chunks_exact(16)
        .step_by(2)
        .flatten()
        .copied()
        .collect();
    let half_path = tmp.path().join("half.bin");
    std::fs::write(&half_path, &half).unwrap();
    for i in 0..21 {
        let n = format!("{i:010}");
        std::fs::copy(
            data("kitti/left.png"),
            drive.join(format!("image_02/data/{n}.png")),
        )
        .unwrap();
        std::fs::copy(
            data("kitti/right.png"),
            drive.join(format!("image_03/data/{n}.png")),
        )
        .unwrap();
        let v: &[u8] = match i {
            7 => &sweep[..sweep.len() - 5],
            _ if i % 2 == 1 => &half,
            _ => &sweep,
        };
        std::fs::write(drive.join(format!("velodyne_points/data/{n}.bin")), v).unwrap();
    }
    let out = tmp.path().join("out");
    // `infer` with the test's crop and weights: a sequence folder, or one frame (left/right of the
    // shipped pair, a sweep, a calibration); `extra` before `--out`
    let common = |cli: Cli, extra: &[&str], out: &Path| {
        cli.opt("--crop", "64x64")
            .opt("--weights", fixture("categorical"))
            .args(extra)
            .opt("--out", out)
            .run()
    };
    let sequence = |dir: &Path, extra: &[&str], out: &Path| {
        common(Cli::new("infer").opt("--sequence", dir), extra, out)
    };
    let single = |velodyne: &Path, calib: &Path, extra: &[&str], out: &Path| {
        let cli = infer_kitti_pair()
            .opt("--velodyne", velodyne)
            .opt("--calib", calib);
        common(cli, extra, out)
    };
    let o = sequence(&drive, &[], &out);
    let err = assert_fails(
        &o,
        &[
            "frame 0000000007: FAILED (skipped)",
            "1 of 21 frames failed",
        ],
    );
    assert!(
        err.contains("VelodyneLength") || err.contains("multiple of 16"),
        "{err}"
    );
    let (stdout, _) = text(&o);
    assert!(stdout.contains("KITTI raw drive"), "{stdout}");
    assert!(stdout.contains("20 of 21 frames in"), "{stdout}");
    assert!(stdout.contains("frames/s"), "{stdout}");
    for k in [
        "latency (submit to result)",
        "interval (between results)",
        "p50",
        "p90",
        "max",
    ] {
        assert!(stdout.contains(k), "{k}:\n{stdout}");
    }
    for sub in ["disparity", "confidence", "depth"] {
        let files = files_in(&out.join(sub));
        assert_eq!(files.len(), 20, "{sub}: {files:?}");
        assert!(!files.contains(&"0000000007.png".to_string()));
    }
    // frames 0 (whole sweep) and 1 (half) against single-frame runs of the same inputs
    for (i, v) in [(0, data("kitti/velodyne.bin")), (1, half_path.clone())] {
        let one_out = tmp.path().join(format!("single{i}"));
        assert_ok(&single(&v, &date, &[], &one_out));
        let n = format!("{i:010}.png");
        for (seq, one) in [
            ("disparity", "disparity.png"),
            ("confidence", "confidence.png"),
            ("depth", "depth.png"),
        ] {
            assert_eq!(
                std::fs::read(out.join(seq).join(&n)).unwrap(),
                std::fs::read(one_out.join(one)).unwrap(),
                "frame {i} {seq}"
            );
        }
    }
    assert_ne!(
        std::fs::read(out.join("disparity/0000000000.png")).unwrap(),
        std::fs::read(out.join("disparity/0000000001.png")).unwrap(),
        "neighbouring frames differ"
    );
    // a folder of numbered frames (left/, right/, velodyne/, calib.txt): every frame runs, exit 0
    let num = tmp.path().join("numbered");
    numbered_frames(&num, 3, &half_path);
    let nout = tmp.path().join("nout");
    let (stdout, _) = assert_ok(&sequence(&num, &[], &nout));
    assert!(
        stdout.contains("numbered frames") && stdout.contains("3 of 3 frames"),
        "{stdout}"
    );
    // the same inputs as frame 1 of the drive (half the sweep): the same disparity
    assert_eq!(
        std::fs::read(nout.join("disparity/000001.png")).unwrap(),
        std::fs::read(out.join("disparity/0000000001.png")).unwrap()
    );
    // --scale in a sequence: the same outputs as a single-frame run at the same scale, at the crop's size
    let sout = tmp.path().join("sout");
    assert_ok(&sequence(&num, &["--scale", "0.5"], &sout));
    let s1 = tmp.path().join("scaled_single");
    assert_ok(&single(
        &half_path,
        &num.join("calib.txt"),
        &["--scale", "0.5"],
        &s1,
    ));
    let d = read_kitti_png(sout.join("disparity/000001.png")).unwrap();
    assert_eq!((d.width, d.height), (64, 64));
    assert_eq!(
        std::fs::read(sout.join("disparity/000001.png")).unwrap(),
        std::fs::read(s1.join("disparity.png")).unwrap()
    );
    assert_ne!(
        std::fs::read(sout.join("disparity/000001.png")).unwrap(),
        std::fs::read(nout.join("disparity/000001.png")).unwrap(),
        "the scale changes the result"
    );
    // --scale auto in a sequence: chosen once, from the first frame, said once, outputs at the crop's size
    let aout = tmp.path().join("aout");
    let o = sequence(&num, &["--scale", "auto"], &aout);
    let (stdout, _) = assert_ok(&o);
    assert_eq!(
        stdout.matches("for the whole sequence").count(),
        1,
        "the choice is said once:\n{stdout}"
    );
    let d = read_kitti_png(aout.join("disparity/000001.png")).unwrap();
    assert_eq!((d.width, d.height), (64, 64));
    // not a sequence folder
    assert_fails(&sequence(tmp.path(), &[], &out), &["not a sequence folder"]);
}

/// `--scale auto` on a device with too little memory, in the two places that choose without `eval`:
/// a sequence chooses once, on its first frame, lowered to what fits (said once, every frame the run a
/// single `infer` at that fixed scale makes), and a model without LiDAR whose frame would not fit at 1
/// makes its first pass at the largest scale below 1 that does instead of failing.
#[test]
fn scale_auto_memory_fallback_in_a_sequence_and_for_a_first_pass() {
    let tmp = tempfile::tempdir().unwrap();
    let num = tmp.path().join("numbered");
    numbered_frames(&num, 2, &data("kitti/velodyne.bin"));
    let run = |cli: Cli, weights: &str, extra: &[&str], out: &Path, limit: &str| {
        cli.opt("--crop", "128x64")
            .opt("--weights", fixture(weights))
            .args(extra)
            .opt("--out", out)
            .run_env("CCVNORM_MEMORY_LIMIT", limit)
    };
    let sequence = |extra: &[&str], out: &Path, limit: &str| {
        run(
            Cli::new("infer").opt("--sequence", &num),
            "categorical",
            extra,
            out,
            limit,
        )
    };
    // with room, auto enlarges this crop (LiDAR to about 58 px) to 2
    let (roomy, _) = assert_ok(&sequence(
        &["--scale", "auto"],
        &tmp.path().join("roomy"),
        "1000M",
    ));
    assert_eq!(
        number_after(&roomy, "scale: auto: ", " ("),
        Some(2.0),
        "{roomy}"
    );
    // at 60 MiB, 2 does not fit: lowered, said once for the whole sequence
    let tight = tmp.path().join("tight");
    let (stdout, _) = assert_ok(&sequence(&["--scale", "auto"], &tight, "60M"));
    let s = number_after(&stdout, "scale: auto: ", " (").unwrap_or_else(|| panic!("{stdout}"));
    assert!(s < 2.0, "{stdout}");
    assert_eq!(
        stdout.matches("for the whole sequence").count(),
        1,
        "{stdout}"
    );
    assert!(
        stdout.contains("lowered from 2: at 2 the model would run at 256x128")
            && stdout.contains("2 of 2 frames"),
        "{stdout}"
    );
    // each frame is what a single run at that fixed scale writes
    let single = tmp.path().join("single");
    let cli = infer_kitti_velodyne();
    assert_ok(&run(
        cli,
        "categorical",
        &["--scale", &s.to_string()],
        &single,
        "1000M",
    ));
    for f in ["000000", "000001"] {
        assert_eq!(
            std::fs::read(tight.join(format!("disparity/{f}.png"))).unwrap(),
            std::fs::read(single.join("disparity.png")).unwrap(),
            "frame {f}"
        );
    }
    // GC-Net: at 1 this crop needs more than 30 MiB, so the first pass runs lower, and the frame runs
    let gout = tmp.path().join("gcnet");
    let o = run(
        infer_kitti_pair(),
        "gcnet",
        &["--scale", "auto"],
        &gout,
        "30M",
    );
    let (stdout, _) = assert_ok(&o);
    let first = number_after(&stdout, "a first pass at scale ", " (")
        .unwrap_or_else(|| panic!("the first pass's scale is said:\n{stdout}"));
    assert!(
        first < 1.0 && stdout.contains("at 1 the frame would not fit the device's memory"),
        "{stdout}"
    );
    let s = number_after(&stdout, "scale: auto: ", " (").unwrap();
    assert!(s <= first, "{stdout}");
    let gfixed = tmp.path().join("gcnet_fixed");
    let o = run(
        infer_kitti_pair(),
        "gcnet",
        &["--scale", &s.to_string()],
        &gfixed,
        "1000M",
    );
    assert_ok(&o);
    assert_eq!(
        std::fs::read(gout.join("disparity.png")).unwrap(),
        std::fs::read(gfixed.join("disparity.png")).unwrap()
    );
    // and the same frame with room runs its first pass at 1
    let o = run(
        infer_kitti_pair(),
        "gcnet",
        &["--scale", "auto"],
        &tmp.path().join("g1"),
        "1000M",
    );
    let (stdout, _) = assert_ok(&o);
    assert!(stdout.contains("a first pass at scale 1:"), "{stdout}");
}

/// `run-tensors` writes the confidence beside the disparity: `[1,1,H,W]`, in [0, 1], and the same
/// disparity as before the confidence existed (the fixture's PyTorch disparity, to its tolerance).
#[test]
fn run_tensors_writes_confidence() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = root().join("tests/fixtures/categorical");
    let out = tmp.path().join("out.safetensors");
    let o = Cli::new("run-tensors")
        .opt("--weights", dir.join("weights.safetensors"))
        .opt("--inputs", dir.join("inputs_50x90.safetensors"))
        .opt("--out", &out)
        .run();
    assert_ok(&o);
    let f = ccvnorm::tensorfile::open(&out).unwrap();
    let shape = [Some(1), Some(1), Some(50), Some(90)];
    let c = ccvnorm::tensorfile::read_f32(&f, "confidence", &shape).unwrap();
    assert!(c.data.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(c.data.iter().any(|v| *v < 0.999), "not all saturated");
    let d = ccvnorm::tensorfile::read_f32(&f, "disparity", &shape).unwrap();
    let e = ccvnorm::tensorfile::open(&dir.join("expected_50x90.safetensors")).unwrap();
    let want = ccvnorm::tensorfile::read_f32(&e, "disparity", &shape).unwrap();
    let worst = d
        .data
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(
        worst < 1e-2,
        "disparity differs from the fixture by {worst}"
    );
}
