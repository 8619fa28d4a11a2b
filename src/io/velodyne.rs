//! KITTI Velodyne sweeps: a flat file of little-endian float32 records (x, y, z, reflectance), metres, in the
//! Velodyne frame (x forward, y left, z up).

use std::path::Path;

use super::error::{IoError, IoResult};
use super::fs::read_bytes;

/// One Velodyne return.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VeloPoint {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub reflectance: f32,
}

/// Bytes per record.
pub const VELODYNE_RECORD_BYTES: usize = 16;

/// Reads a KITTI `.bin` sweep.
///
/// Errors: [`IoError::VelodyneLength`] when the length is not a multiple of 16, [`IoError::VelodyneNonFinite`]
/// when any field of any record is NaN or infinite (the first one is named).
pub fn read_velodyne(path: impl AsRef<Path>) -> IoResult<Vec<VeloPoint>> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    decode_velodyne(&bytes, path)
}

/// [`read_velodyne`] on bytes in memory; `path` only names them in errors.
pub fn decode_velodyne(bytes: &[u8], path: &Path) -> IoResult<Vec<VeloPoint>> {
    if !bytes.len().is_multiple_of(VELODYNE_RECORD_BYTES) {
        return Err(IoError::VelodyneLength {
            path: path.to_path_buf(),
            len: bytes.len() as u64,
        });
    }
    let f = |b: &[u8]| f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let mut out = Vec::with_capacity(bytes.len() / VELODYNE_RECORD_BYTES);
    for (index, rec) in bytes.chunks_exact(VELODYNE_RECORD_BYTES).enumerate() {
        let p = VeloPoint {
            x: f(&rec[0..4]),
            y: f(&rec[4..8]),
            z: f(&rec[8..12]),
            reflectance: f(&rec[12..16]),
        };
        for (field, value) in [
            ("x", p.x),
            ("y", p.y),
            ("z", p.z),
            ("reflectance", p.reflectance),
        ] {
            if !value.is_finite() {
                return Err(IoError::VelodyneNonFinite {
                    path: path.to_path_buf(),
                    index,
                    field,
                    value,
                });
            }
        }
        out.push(p);
    }
    Ok(out)
}

/// Encodes points in the KITTI `.bin` layout (for tests and tools).
pub fn encode_velodyne(points: &[VeloPoint]) -> Vec<u8> {
    let mut out = Vec::with_capacity(points.len() * VELODYNE_RECORD_BYTES);
    for p in points {
        for v in [p.x, p.y, p.z, p.reflectance] {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}
