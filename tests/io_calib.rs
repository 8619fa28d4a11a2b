//! KITTI calibration files (object and raw formats).

#[path = "../fuzz/src/seeds.rs"]
mod seeds;

use std::path::{Path, PathBuf};

use ccvnorm::io::{load_calib, parse_object_calib, parse_raw_calib, read_object_calib, IoError};

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data").join(p)
}

fn sample_text() -> String {
    std::fs::read_to_string(data("kitti/calib.txt")).unwrap()
}

fn line(text: &str, key: &str) -> String {
    text.lines()
        .find(|l| l.starts_with(&format!("{key}:")))
        .unwrap()
        .to_string()
}

#[test]
fn sample_calibration_values() {
    let c = read_object_calib(data("kitti/calib.txt")).unwrap();
    assert_eq!(c.focal(), 721.5377);
    assert_eq!(c.focal_y(), 721.5377);
    assert_eq!(c.principal_point(), (609.5593, 172.854));
    assert_eq!(c.p2[0][3], 44.85728);
    assert_eq!(c.p3[0][3], -339.5242);
    assert_eq!(c.r0_rect[0][1], 9.83776e-3);
    assert_eq!(c.tr_velo_to_cam[2][3], -0.2717806);
    assert!((c.baseline() - 0.53273).abs() < 1e-5, "{}", c.baseline());
    assert!((c.fb() - 384.3815).abs() < 1e-3, "{}", c.fb());
    assert_eq!(c.fb(), c.p2[0][3] - c.p3[0][3]);
    // load_calib on a file = object format.
    assert_eq!(load_calib(data("kitti/calib.txt")).unwrap(), c);
}

#[test]
fn key_aliases_are_accepted() {
    let t = sample_text()
        .replace("R0_rect:", "R_rect:")
        .replace("Tr_velo_to_cam:", "Tr_velo_cam:");
    let a = parse_object_calib(&t, Path::new("alias.txt")).unwrap();
    let b = parse_object_calib(&sample_text(), Path::new("orig.txt")).unwrap();
    assert_eq!(a, b);
    // Both spellings at once is ambiguous.
    let both = format!(
        "{}\n{}",
        sample_text(),
        line(&sample_text(), "R0_rect").replace("R0_rect", "R_rect")
    );
    let err = parse_object_calib(&both, Path::new("both.txt")).unwrap_err();
    assert!(matches!(err, IoError::CalibMalformed { .. }), "{err}");
}

#[test]
fn missing_p2_is_named() {
    let t: String = sample_text()
        .lines()
        .filter(|l| !l.starts_with("P2:"))
        .map(|l| format!("{l}\n"))
        .collect();
    let err = parse_object_calib(&t, Path::new("nop2.txt")).unwrap_err();
    match &err {
        IoError::CalibMissing { name, path } => {
            assert_eq!(name, "P2");
            assert_eq!(path, Path::new("nop2.txt"));
        }
        other => panic!("wrong variant: {other}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("P2") && msg.contains("nop2.txt"), "{msg}");
    // Tr_velo_to_cam missing names both accepted spellings.
    let t: String = sample_text()
        .lines()
        .filter(|l| !l.starts_with("Tr_velo"))
        .map(|l| format!("{l}\n"))
        .collect();
    let err = parse_object_calib(&t, Path::new("notr.txt")).unwrap_err();
    assert!(err.to_string().contains("Tr_velo_to_cam"), "{err}");
}

#[test]
fn malformed_numbers_and_counts_are_named() {
    let t = sample_text().replace(
        "7.215377000000e+02 0.000000000000e+00 6.095593000000e+02 4.485728000000e+01",
        "7.215377000000e+02 0.0000x0000000e+00 6.095593000000e+02 4.485728000000e+01",
    );
    let err = parse_object_calib(&t, Path::new("bad.txt")).unwrap_err();
    match &err {
        IoError::CalibMalformed { name, reason, .. } => {
            assert_eq!(name, "P2");
            assert!(reason.contains("not a number"), "{reason}");
        }
        other => panic!("wrong variant: {other}"),
    }
    // Too few numbers.
    let r0 = line(&sample_text(), "R0_rect");
    let short = r0.rsplit_once(' ').unwrap().0.to_string();
    let err =
        parse_object_calib(&sample_text().replace(&r0, &short), Path::new("s.txt")).unwrap_err();
    assert!(
        matches!(&err, IoError::CalibMalformed { name, .. } if name == "R0_rect"),
        "{err}"
    );
    // Non-finite.
    let p3 = line(&sample_text(), "P3");
    let nan = p3.replacen("7.215377000000e+02", "NaN", 1);
    let err =
        parse_object_calib(&sample_text().replace(&p3, &nan), Path::new("n.txt")).unwrap_err();
    assert!(
        matches!(&err, IoError::CalibMalformed { name, .. } if name == "P3"),
        "{err}"
    );
    // Swapped cameras (negative baseline) and zero focal are caught.
    let p2 = line(&sample_text(), "P2");
    let swapped = sample_text()
        .replace(&p2, &p2.replace("P2:", "PX:"))
        .replace(&p3, &p3.replace("P3:", "P2:"))
        .replace("PX:", "P3:");
    assert!(matches!(
        parse_object_calib(&swapped, Path::new("w.txt")),
        Err(IoError::CalibMalformed { .. })
    ));
    // Unused keys may hold anything.
    let extra = format!(
        "{}calib_time: 09-Jan-2012 13:57:47\nnote: anything\n\n",
        sample_text()
    );
    assert!(parse_object_calib(&extra, Path::new("x.txt")).is_ok());
}

#[test]
fn unreadable_or_binary_file_errors() {
    assert!(matches!(
        read_object_calib("/nonexistent/calib.txt"),
        Err(IoError::Read { .. })
    ));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bin.txt");
    std::fs::write(&p, [0xffu8, 0xfe, 0x00]).unwrap();
    assert!(matches!(
        read_object_calib(&p),
        Err(IoError::CalibMalformed { .. })
    ));
}

/// The raw-format pair built from the sample's numbers gives the same calibration.
#[test]
fn raw_calibration_pair_matches_object_calibration() {
    let (cam, velo) = seeds::raw_calib_pair(&sample_text());
    let raw = parse_raw_calib(&cam, Path::new("c2c.txt"), &velo, Path::new("v2c.txt")).unwrap();
    let obj = read_object_calib(data("kitti/calib.txt")).unwrap();
    assert_eq!(raw, obj);
    // Through load_calib on the directory and on either file.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("calib_cam_to_cam.txt"), &cam).unwrap();
    std::fs::write(dir.path().join("calib_velo_to_cam.txt"), &velo).unwrap();
    assert_eq!(load_calib(dir.path()).unwrap(), obj);
    assert_eq!(
        load_calib(dir.path().join("calib_velo_to_cam.txt")).unwrap(),
        obj
    );
    // Missing T in the velo file is named, with the velo file's path.
    let no_t: String = velo
        .lines()
        .filter(|l| !l.starts_with("T:"))
        .map(|l| format!("{l}\n"))
        .collect();
    let err = parse_raw_calib(&cam, Path::new("c2c.txt"), &no_t, Path::new("v2c.txt")).unwrap_err();
    assert!(
        matches!(&err, IoError::CalibMissing { name, path } if name == "T" && path == Path::new("v2c.txt")),
        "{err}"
    );
    let no_p3 = cam.replace("P_rect_03", "P_rect_13");
    let err =
        parse_raw_calib(&no_p3, Path::new("c2c.txt"), &velo, Path::new("v2c.txt")).unwrap_err();
    assert!(
        matches!(&err, IoError::CalibMissing { name, .. } if name == "P_rect_03"),
        "{err}"
    );
    // A directory without the pair is a read error naming the missing file.
    let empty = tempfile::tempdir().unwrap();
    let err = load_calib(empty.path()).unwrap_err();
    assert!(
        matches!(err, IoError::Read { .. }) && err.to_string().contains("calib_cam_to_cam.txt"),
        "{err}"
    );
}

#[test]
fn duplicate_key_is_rejected() {
    let t = format!("{}{}\n", sample_text(), line(&sample_text(), "P2"));
    let err = parse_object_calib(&t, Path::new("dup.txt")).unwrap_err();
    assert!(
        matches!(&err, IoError::CalibMalformed { name, .. } if name == "P2"),
        "{err}"
    );
}
