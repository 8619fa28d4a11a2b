//! One-input checks for every file parser of ccvnorm, shared by the cargo-fuzz targets (`fuzz/fuzz_targets/`)
//! and the CI smoke run (`tests/fuzz_smoke.rs`, which includes this file with `#[path]`).
//!
//! Each `check_*` function feeds one byte string to a parser and panics (= a fuzz crash / test failure) when
//! - the parser panics (an index out of bounds, an arithmetic overflow with debug assertions, ...);
//! - it returns an error whose message does not name the file path it was given, or whose `path()` is not it;
//! - it returns `Ok` with an inconsistent value (data length not matching the size, non-finite values where
//!   the reader promises finite ones).
//!
//! Depends only on `ccvnorm`, `safetensors` and `std`, so it compiles both inside the fuzz crate and as a
//! module of an integration test of the main crate.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use ccvnorm::error::ModelError;
use ccvnorm::io::{self, IoError};
use ccvnorm::model::weights::{self, SafetensorsFile, WeightSource};

/// The parsers under test, by fuzz target name.
pub const TARGETS: &[&str] = &[
    "rgb_image",
    "kitti_png",
    "pfm",
    "velodyne",
    "object_calib",
    "raw_calib",
    "ply",
    "safetensors",
];

/// Runs the check of target `name` on `data`.
pub fn check(name: &str, data: &[u8]) {
    match name {
        "rgb_image" => check_rgb_image(data),
        "kitti_png" => check_kitti_png(data),
        "pfm" => check_pfm(data),
        "velodyne" => check_velodyne(data),
        "object_calib" => check_object_calib(data),
        "raw_calib" => check_raw_calib(data),
        "ply" => check_ply(data),
        "safetensors" => check_safetensors(data),
        other => panic!("unknown fuzz target {other}"),
    }
}

/// Asserts that an I/O error names `path`, both in `path()` and in its message.
#[track_caller]
pub fn assert_io_names(e: &IoError, path: &Path) {
    let msg = e.to_string();
    assert_eq!(e.path(), path, "error path() is not the input: {msg}");
    assert!(
        msg.contains(&path.display().to_string()),
        "error message does not name {}: {msg}",
        path.display()
    );
}

/// Asserts that a model error names `path` in its message.
#[track_caller]
pub fn assert_model_names(e: &ModelError, path: &Path) {
    let msg = e.to_string();
    assert!(
        msg.contains(&path.display().to_string()),
        "error message does not name {}: {msg}",
        path.display()
    );
}

/// PNG chunks carry a CRC that the decoder checks, so almost every mutation of a PNG dies there. The image
/// targets therefore decode each input twice: as given, and (when it is a PNG whose CRCs do not all match)
/// with every chunk CRC recomputed, which lets mutations reach the IHDR/IDAT handling behind the check.
pub fn with_fixed_png_crcs(data: &[u8], f: impl Fn(&[u8])) {
    f(data);
    if let Some(fixed) = fix_png_crcs(data) {
        f(&fixed);
    }
}

/// `data` with each complete chunk's CRC recomputed; `None` when it is not a PNG or nothing changed.
pub fn fix_png_crcs(data: &[u8]) -> Option<Vec<u8>> {
    const SIG: &[u8] = b"\x89PNG\r\n\x1a\n";
    if !data.starts_with(SIG) {
        return None;
    }
    let mut out = data.to_vec();
    let mut pos = SIG.len();
    let mut changed = false;
    while pos + 12 <= out.len() {
        let len = u32::from_be_bytes(out[pos..pos + 4].try_into().unwrap()) as usize;
        let Some(end) = (pos + 8).checked_add(len).filter(|&e| e + 4 <= out.len()) else {
            break;
        };
        let crc = crc32(&out[pos + 4..end]).to_be_bytes();
        if out[end..end + 4] != crc {
            out[end..end + 4].copy_from_slice(&crc);
            changed = true;
        }
        pos = end + 4;
    }
    changed.then_some(out)
}

/// CRC-32 (IEEE, as in PNG and zlib), bitwise: inputs are small.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

pub fn check_rgb_image(data: &[u8]) {
    with_fixed_png_crcs(data, check_rgb_image_once);
}

pub fn check_kitti_png(data: &[u8]) {
    with_fixed_png_crcs(data, check_kitti_png_once);
}

fn check_rgb_image_once(data: &[u8]) {
    let path = Path::new("fuzz/inputs/left.png");
    match io::decode_rgb(data, path) {
        Ok(img) => {
            assert_eq!(img.data.len(), 3 * img.width as usize * img.height as usize);
            assert!(img
                .data
                .iter()
                .all(|v| v.is_finite() && (0.0..=1.0).contains(v)));
        }
        Err(e) => assert_io_names(&e, path),
    }
}

fn check_kitti_png_once(data: &[u8]) {
    let path = Path::new("fuzz/inputs/lidar_disp.png");
    match io::decode_kitti_png(data, path) {
        Ok(m) => {
            assert_eq!(m.data.len(), m.width as usize * m.height as usize);
            assert!(
                m.validate(path).is_ok(),
                "KITTI PNG values must be finite and >= 0"
            );
        }
        Err(e) => assert_io_names(&e, path),
    }
}

pub fn check_pfm(data: &[u8]) {
    let path = Path::new("fuzz/inputs/disp0GT.pfm");
    match io::decode_pfm_raw(data, path) {
        Ok(raw) => {
            assert_eq!(
                raw.data.len(),
                raw.width as usize * raw.height as usize * raw.channels as usize
            );
            match io::pfm_to_disp(&raw, path) {
                Ok(m) => {
                    assert_eq!(m.data.len(), m.width as usize * m.height as usize);
                    assert!(m.validate(path).is_ok());
                }
                Err(e) => assert_io_names(&e, path),
            }
        }
        Err(e) => assert_io_names(&e, path),
    }
}

pub fn check_velodyne(data: &[u8]) {
    let path = Path::new("fuzz/inputs/velodyne.bin");
    match io::decode_velodyne(data, path) {
        Ok(points) => {
            assert_eq!(points.len() * 16, data.len());
            assert_eq!(
                io::encode_velodyne(&points),
                data,
                "velodyne must round-trip"
            );
        }
        Err(e) => assert_io_names(&e, path),
    }
}

/// The bytes as text the way the readers see it: calibration readers reject non-UTF-8 files before parsing,
/// so a lossy conversion keeps the fuzzer exploring the parser rather than the UTF-8 check.
fn text(data: &[u8]) -> String {
    String::from_utf8_lossy(data).into_owned()
}

pub fn check_object_calib(data: &[u8]) {
    let path = Path::new("fuzz/inputs/calib.txt");
    match io::parse_object_calib(&text(data), path) {
        Ok(c) => assert!(c.check(path).is_ok()),
        Err(e) => assert_io_names(&e, path),
    }
}

/// `cam_to_cam` text, a NUL byte, `velo_to_cam` text (no NUL: both texts are the whole input, velo empty).
pub fn check_raw_calib(data: &[u8]) {
    let cam_path = Path::new("fuzz/inputs/calib_cam_to_cam.txt");
    let velo_path = Path::new("fuzz/inputs/calib_velo_to_cam.txt");
    let (cam, velo) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &data[data.len()..]),
    };
    match io::parse_raw_calib(&text(cam), cam_path, &text(velo), velo_path) {
        Ok(c) => assert!(c.check(cam_path).is_ok()),
        Err(e) => {
            let msg = e.to_string();
            let p = e.path().to_path_buf();
            assert!(
                p == cam_path || p == velo_path,
                "error names neither calibration file: {msg}"
            );
            assert_io_names(&e, &p);
        }
    }
}

pub fn check_ply(data: &[u8]) {
    let path = Path::new("fuzz/inputs/points.ply");
    if let Err(e) = io::parse_ply_header(data, path) {
        assert_io_names(&e, path);
    }
    match io::decode_ply(data, path) {
        Ok(points) => {
            let h = io::parse_ply_header(data, path).expect("decode_ply accepted the header");
            assert_eq!(points.len(), h.vertex_count);
        }
        Err(e) => assert_io_names(&e, path),
    }
}

/// A per-process scratch file for the safetensors target (`SafetensorsFile` maps a real file): on tmpfs when
/// there is one, so each input costs a write and an mmap, not disk I/O.
fn scratch_path() -> PathBuf {
    let dir = if Path::new("/dev/shm").is_dir() {
        PathBuf::from("/dev/shm")
    } else {
        std::env::temp_dir()
    };
    let thread = format!("{:?}", std::thread::current().id())
        .chars()
        .filter(|c| c.is_ascii_alphanumeric())
        .collect::<String>();
    dir.join(format!(
        "ccvnorm-fuzz-{}-{thread}.safetensors",
        std::process::id()
    ))
}

/// Writes the input to a scratch file, opens it with [`SafetensorsFile::open`] (header validation), then
/// runs the full state_dict validation [`weights::load`] and [`ccvnorm::tensorfile::read_f32`] on it.
pub fn check_safetensors(data: &[u8]) {
    let path = scratch_path();
    std::fs::write(&path, data).expect("write scratch safetensors file");
    let result = SafetensorsFile::open(&path);
    match result {
        Ok(file) => {
            assert_eq!(file.origin(), path.as_path());
            check_weight_source(&file, &path);
        }
        Err(e) => {
            assert!(
                matches!(e, ModelError::Format { .. }),
                "open of an existing file must fail with Format: {e}"
            );
            assert_model_names(&e, &path);
        }
    }
    let _ = std::fs::remove_file(&path);
}

/// The checks after a successful open, for any source.
pub fn check_weight_source(src: &dyn WeightSource, path: &Path) {
    for name in src.names() {
        let (dtype, shape, bytes) = src.get(&name).expect("listed tensor");
        let want: Vec<Option<usize>> = shape.iter().map(|&s| Some(s)).collect();
        match ccvnorm::tensorfile::read_f32(src, &name, &want) {
            Ok(t) => {
                assert_eq!(dtype, safetensors::Dtype::F32);
                assert_eq!(t.data.len() * 4, bytes.len());
            }
            Err(e) => assert_model_names(&e, path),
        }
    }
    match weights::load(src, 192) {
        Ok(sd) => {
            for (name, shape, is_int) in sd.spec.expected() {
                if !is_int {
                    let n: usize = shape.iter().product();
                    assert_eq!(sd.get(&name).len(), n, "{name}");
                }
            }
        }
        Err(e) => assert_model_names(&e, path),
    }
}
