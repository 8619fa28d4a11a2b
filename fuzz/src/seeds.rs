//! Small valid (and a few deliberately wrong) samples of every input format, for the fuzz corpora
//! (`cargo run --bin make_corpus`) and the CI smoke run (`tests/fuzz_smoke.rs` includes this file).
//!
//! Real data is used where the repository ships it (cut down so that each sample stays a few KiB: the fuzzer's
//! speed falls with input size), synthetic samples elsewhere.
#![allow(dead_code)]

use std::io::Cursor;
use std::path::{Path, PathBuf};

use ccvnorm::io::{self, DispMap, PlyFormat, PlyPoint, RgbImage, VeloPoint};
use ccvnorm::model::weights::ModelSpec;
use ccvnorm::model::Variant;

/// The samples for fuzz target `name` (see `harness::TARGETS`); `root` is the repository root.
pub fn seeds(name: &str, root: &Path) -> Vec<Vec<u8>> {
    let data = |p: &str| root.join("data").join(p);
    match name {
        "rgb_image" => rgb_seeds(&data("kitti/left.png")),
        "kitti_png" => kitti_seeds(&data("kitti/lidar_disp.png")),
        "pfm" => pfm_seeds(&data("middlebury-motorcycle/disp_gt.pfm")),
        "velodyne" => velodyne_seeds(&data("kitti/velodyne.bin")),
        "object_calib" => vec![read(&data("kitti/calib.txt"))],
        "raw_calib" => {
            let (cam, velo) =
                raw_calib_pair(&String::from_utf8(read(&data("kitti/calib.txt"))).unwrap());
            let mut v = cam.into_bytes();
            v.push(0);
            v.extend_from_slice(velo.as_bytes());
            vec![v]
        }
        "ply" => ply_seeds(),
        "safetensors" => safetensors_seeds(&root.join("tests/fixtures")),
        other => panic!("unknown fuzz target {other}"),
    }
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("seed {}: {e}", p.display()))
}

fn png<P: ::image::PixelWithColorType>(img: &::image::ImageBuffer<P, Vec<P::Subpixel>>) -> Vec<u8>
where
    [P::Subpixel]: ::image::EncodableLayout,
{
    let mut out = Vec::new();
    img.write_with_encoder(::image::codecs::png::PngEncoder::new(&mut out))
        .unwrap();
    out
}

fn rgb_seeds(left: &Path) -> Vec<Vec<u8>> {
    let full = ::image::load_from_memory(&read(left)).unwrap().to_rgb8();
    // a 16x12 patch from the road area of the KITTI frame
    let patch = ::image::imageops::crop_imm(&full, 600, 300, 16, 12).to_image();
    let mut out = vec![png(&patch)];
    out.push(png(
        &::image::DynamicImage::ImageRgb8(patch.clone()).to_rgba8()
    ));
    out.push(png(
        &::image::DynamicImage::ImageRgb8(patch.clone()).to_rgb16()
    ));
    out.push(png(
        &::image::DynamicImage::ImageRgb8(patch.clone()).to_luma8()
    ));
    let mut jpg = Vec::new();
    ::image::codecs::jpeg::JpegEncoder::new_with_quality(&mut Cursor::new(&mut jpg), 85)
        .encode_image(&patch)
        .unwrap();
    out.push(jpg);
    // 1x1, through the crate's own writer
    let one = RgbImage::new(1, 1, vec![0.25, 0.5, 1.0], Path::new("seed")).unwrap();
    out.push(io::encode_rgb_png(&one, Path::new("seed")).unwrap());
    out
}

fn kitti_seeds(disp: &Path) -> Vec<Vec<u8>> {
    let full = ::image::load_from_memory(&read(disp)).unwrap().to_luma16();
    // 24x8 from the bottom rows, where the projected LiDAR has points
    let (w, h) = full.dimensions();
    let patch = ::image::imageops::crop_imm(&full, w / 2, h - 40, 24, 8).to_image();
    let mut out = vec![png(&patch)];
    let map = DispMap::new(
        3,
        2,
        vec![0.0, 1.0, 2.5, 65535.0 / 256.0, 0.0, 100.25],
        Path::new("seed"),
    )
    .unwrap();
    out.push(io::encode_kitti_png(&map, Path::new("seed")).unwrap());
    // wrong: 8-bit gray, 16-bit RGB
    out.push(png(
        &::image::DynamicImage::ImageLuma16(patch.clone()).to_luma8()
    ));
    out.push(png(&::image::DynamicImage::ImageLuma16(patch).to_rgb16()));
    out
}

fn pfm_seeds(pfm: &Path) -> Vec<Vec<u8>> {
    let full = io::decode_pfm(&read(pfm), pfm).unwrap();
    let rect = io::CropRect {
        x: 300,
        y: 200,
        width: 12,
        height: 6,
    };
    let patch = full.crop(&rect, pfm).unwrap();
    let mut out = vec![io::encode_pfm(&patch, Path::new("seed")).unwrap()];
    // big-endian 3-channel PF with identical channels and an inf, with a comment line
    let (w, h) = (3u32, 2u32);
    let vals = [1.5f32, f32::INFINITY, 0.0, 7.25, 3.0, 192.0];
    let mut pf = format!("PF\n# seed\n{w} {h}\n1.0\n").into_bytes();
    for row in vals.chunks(w as usize).rev() {
        for v in row {
            for _ in 0..3 {
                pf.extend_from_slice(&v.to_be_bytes());
            }
        }
    }
    out.push(pf);
    out
}

fn velodyne_seeds(bin: &Path) -> Vec<Vec<u8>> {
    let all = read(bin);
    let mut out = vec![all[..64 * 16].to_vec()];
    out.push(io::encode_velodyne(&[VeloPoint {
        x: 10.0,
        y: -1.5,
        z: -1.7,
        reflectance: 0.3,
    }]));
    out
}

/// The KITTI raw pair (`calib_cam_to_cam.txt`, `calib_velo_to_cam.txt`) holding the values of an object
/// calibration text.
pub fn raw_calib_pair(object: &str) -> (String, String) {
    let line = |key: &str| -> Vec<String> {
        object
            .lines()
            .find(|l| l.starts_with(&format!("{key}:")))
            .unwrap()
            .split_once(':')
            .unwrap()
            .1
            .split_whitespace()
            .map(String::from)
            .collect()
    };
    let cam = format!(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nS_00: 1.392000e+03 5.120000e+02\n\
         R_rect_00: {}\nP_rect_00: {}\nP_rect_02: {}\nP_rect_03: {}\n",
        line("R0_rect").join(" "),
        line("P0").join(" "),
        line("P2").join(" "),
        line("P3").join(" ")
    );
    let tr = line("Tr_velo_to_cam");
    let r = [0, 1, 2, 4, 5, 6, 8, 9, 10]
        .map(|i| tr[i].clone())
        .join(" ");
    let t = [3, 7, 11].map(|i| tr[i].clone()).join(" ");
    let velo = format!(
        "calib_time: 15-Mar-2012 11:37:16\nR: {r}\nT: {t}\n\
         delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"
    );
    (cam, velo)
}

fn ply_seeds() -> Vec<Vec<u8>> {
    let pts = [
        PlyPoint {
            x: 1.5,
            y: -0.25,
            z: 10.0,
            rgb: [255, 0, 7],
        },
        PlyPoint {
            x: -3.125,
            y: 1e-3,
            z: 79.36,
            rgb: [1, 2, 3],
        },
    ];
    vec![
        io::encode_ply(&pts, PlyFormat::Ascii),
        io::encode_ply(&pts, PlyFormat::BinaryLittleEndian),
        io::encode_ply(&[], PlyFormat::Ascii),
    ]
}

/// A complete, valid state_dict of `variant` with every width 1 and maximum disparity 32: the same names,
/// ranks and dtypes as a real checkpoint in a few tens of KiB (mostly header), so the fuzzer reaches
/// `weights::load`'s per-tensor checks.
pub fn tiny_weights(variant: Variant) -> Vec<u8> {
    weights_of(&ModelSpec {
        variant,
        cin: if variant == Variant::GcNet { 3 } else { 4 },
        f: 1,
        c1: 1,
        c2: 1,
        c3: 1,
        maxdisp: 32,
    })
}

/// A safetensors file with every tensor `spec` expects (0.5 everywhere, running variances 1, counters 0).
pub fn weights_of(spec: &ModelSpec) -> Vec<u8> {
    let tensors: Vec<(String, Vec<usize>, Vec<u8>, bool)> = spec
        .expected()
        .into_iter()
        .map(|(name, shape, is_int)| {
            let n: usize = shape.iter().product();
            let bytes = if is_int {
                vec![0u8; 8 * n]
            } else {
                let v = if name.ends_with("running_var") {
                    1.0f32
                } else {
                    0.5
                };
                (0..n).flat_map(|_| v.to_le_bytes()).collect()
            };
            (name, shape, bytes, is_int)
        })
        .collect();
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(n, s, b, is_int)| {
            let dt = if *is_int {
                safetensors::Dtype::I64
            } else {
                safetensors::Dtype::F32
            };
            (
                n.clone(),
                safetensors::tensor::TensorView::new(dt, s.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::tensor::serialize(views, None).unwrap()
}

fn safetensors_seeds(fixtures: &Path) -> Vec<Vec<u8>> {
    let mut out: Vec<Vec<u8>> = [
        Variant::GcNet,
        Variant::CategoricalHier,
        Variant::Categorical,
        Variant::Continuous,
    ]
    .into_iter()
    .map(tiny_weights)
    .collect();
    // every width 0: all tensors but the counters are empty, so the fuzzer can grow one dimension of a shape
    // to any size without breaking the data offsets (the shape still has a 0)
    out.push(weights_of(&ModelSpec {
        variant: Variant::CategoricalHier,
        cin: 4,
        f: 0,
        c1: 0,
        c2: 0,
        c3: 0,
        maxdisp: 32,
    }));
    // the real fixture inputs (4 f32 tensors, 144 KB) and a truncated real weights file
    out.push(read(&fixtures.join("gcnet/inputs_50x90.safetensors")));
    let w = read(&fixtures.join("gcnet/weights.safetensors"));
    out.push(w[..w.len().min(48 * 1024)].to_vec());
    out
}

/// The repository root when running from the fuzz crate or the main crate's tests.
pub fn repo_root(manifest_dir: &str) -> PathBuf {
    let p = PathBuf::from(manifest_dir);
    if p.join("data").is_dir() {
        p
    } else {
        p.parent().unwrap().to_path_buf()
    }
}
