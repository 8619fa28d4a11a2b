//! KITTI velodyne `.bin` sweeps.

use std::path::{Path, PathBuf};

use ccvnorm::io::{decode_velodyne, encode_velodyne, read_velodyne, IoError, VeloPoint};

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data").join(p)
}

#[test]
fn sample_sweep_reads() {
    let pts = read_velodyne(data("kitti/velodyne.bin")).unwrap();
    assert_eq!(pts.len(), 103_344);
    assert!(pts
        .iter()
        .all(|p| p.x.abs() < 200.0 && p.y.abs() < 200.0 && p.z.abs() < 50.0));
    assert!(pts.iter().all(|p| (0.0..=1.0).contains(&p.reflectance)));
    // Byte-exact round trip.
    let bytes = std::fs::read(data("kitti/velodyne.bin")).unwrap();
    assert_eq!(encode_velodyne(&pts), bytes);
}

#[test]
fn records_are_little_endian_xyzr() {
    let p = VeloPoint {
        x: 1.5,
        y: -2.0,
        z: 0.25,
        reflectance: 0.5,
    };
    let bytes = encode_velodyne(&[p, p]);
    assert_eq!(bytes.len(), 32);
    assert_eq!(&bytes[0..4], &1.5f32.to_le_bytes());
    assert_eq!(
        decode_velodyne(&bytes, Path::new("m.bin")).unwrap(),
        vec![p, p]
    );
    assert!(decode_velodyne(&[], Path::new("empty.bin"))
        .unwrap()
        .is_empty());
}

#[test]
fn length_not_multiple_of_16_is_rejected() {
    let bytes = std::fs::read(data("kitti/velodyne.bin")).unwrap();
    for cut in [1usize, 4, 15] {
        let err = decode_velodyne(&bytes[..bytes.len() - cut], Path::new("cut.bin")).unwrap_err();
        match &err {
            IoError::VelodyneLength { len, .. } => assert_eq!(*len as usize, bytes.len() - cut),
            other => panic!("wrong variant: {other}"),
        }
        assert!(err.to_string().contains("cut.bin"));
    }
}

#[test]
fn non_finite_fields_are_rejected_naming_the_point() {
    let good = VeloPoint {
        x: 1.0,
        y: 2.0,
        z: 3.0,
        reflectance: 0.1,
    };
    for (field, bad) in [
        (
            "x",
            VeloPoint {
                x: f32::NAN,
                ..good
            },
        ),
        (
            "z",
            VeloPoint {
                z: f32::INFINITY,
                ..good
            },
        ),
        (
            "reflectance",
            VeloPoint {
                reflectance: f32::NAN,
                ..good
            },
        ),
    ] {
        let bytes = encode_velodyne(&[good, good, bad]);
        let err = decode_velodyne(&bytes, Path::new("nan.bin")).unwrap_err();
        match err {
            IoError::VelodyneNonFinite {
                index, field: f, ..
            } => assert_eq!((index, f), (2, field)),
            other => panic!("wrong variant: {other}"),
        }
    }
}
