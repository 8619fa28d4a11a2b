//! The one error type of the I/O layer. Every variant names the file it is about, so a message such as
//! "`calib/000001.txt`: matrix P2 missing" tells the user what to fix without a backtrace.

use std::path::PathBuf;

/// Errors from reading, validating and writing stereo, LiDAR, calibration and output files.
///
/// Readers never panic on bad input; they return one of these. Functions that work on data already in memory
/// (for example [`crate::io::decode_pfm`]) take the path only to name it in the error.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The operating system refused to read or stat the file.
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The operating system refused to create, write or rename the file.
    #[error("{path}: cannot write: {source}")]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The file is not a decodable image (truncated, corrupt, or not PNG/JPEG).
    #[error("{path}: corrupt or unsupported image: {reason}")]
    CorruptImage { path: PathBuf, reason: String },

    /// The image decoded, but with the wrong channel layout (e.g. grayscale where RGB is needed).
    #[error("{path}: wrong channel layout: found {found}, expected {expected}")]
    ChannelCount {
        path: PathBuf,
        found: String,
        expected: &'static str,
    },

    /// The image decoded, but with the wrong bit depth (e.g. an 8-bit PNG where a 16-bit KITTI map is needed).
    #[error("{path}: wrong bit depth: found {found}, expected {expected}")]
    BitDepth {
        path: PathBuf,
        found: String,
        expected: &'static str,
    },

    /// Two things that must have the same size do not (image vs. disparity map, map vs. requested size).
    #[error("{path}: size mismatch: {what}: expected {expected_width}x{expected_height}, found {found_width}x{found_height}")]
    SizeMismatch {
        path: PathBuf,
        what: &'static str,
        expected_width: u32,
        expected_height: u32,
        found_width: u32,
        found_height: u32,
    },

    /// A value that must be finite and non-negative is not (NaN, infinity where inf is not the invalid
    /// marker, or a negative disparity/depth).
    #[error("{path}: bad value {value} at pixel (x={x}, y={y}): {reason}")]
    BadValue {
        path: PathBuf,
        x: u32,
        y: u32,
        value: f32,
        reason: &'static str,
    },

    /// A KITTI velodyne file whose length is not a whole number of 16-byte (x, y, z, reflectance) records.
    #[error("{path}: velodyne file length {len} bytes is not a multiple of 16 (x, y, z, reflectance as f32)")]
    VelodyneLength { path: PathBuf, len: u64 },

    /// A velodyne record with a NaN or infinite field.
    #[error("{path}: velodyne point {index} has a non-finite {field} ({value})")]
    VelodyneNonFinite {
        path: PathBuf,
        index: usize,
        field: &'static str,
        value: f32,
    },

    /// A calibration matrix that is needed is not in the file.
    #[error("{path}: calibration matrix {name} missing")]
    CalibMissing { path: PathBuf, name: String },

    /// A calibration matrix is present but unusable (wrong count of numbers, not a number, non-finite, ...).
    #[error("{path}: calibration matrix {name} malformed: {reason}")]
    CalibMalformed {
        path: PathBuf,
        name: String,
        reason: String,
    },

    /// A PFM file with an unreadable header.
    #[error("{path}: bad PFM header: {reason}")]
    PfmHeader { path: PathBuf, reason: String },

    /// A PFM file whose pixel data is shorter (or longer) than its header says.
    #[error("{path}: PFM data is {found} bytes, header ({width}x{height}x{channels} float32) needs {expected}")]
    PfmDataLength {
        path: PathBuf,
        width: u32,
        height: u32,
        channels: u32,
        expected: u64,
        found: u64,
    },

    /// A PLY file that this crate cannot parse back (only its own vertex layout is supported).
    #[error("{path}: bad PLY file: {reason}")]
    Ply { path: PathBuf, reason: String },

    /// A crop window that does not fit in the image.
    #[error("{path}: crop {crop_width}x{crop_height} at (x={x}, y={y}) does not fit in a {width}x{height} image")]
    CropOutOfBounds {
        path: PathBuf,
        x: u32,
        y: u32,
        crop_width: u32,
        crop_height: u32,
        width: u32,
        height: u32,
    },

    /// An output path that is (or resolves to) one of the inputs; writing it would destroy the input.
    #[error("{path}: refusing to overwrite an input file (it resolves to input {input})")]
    WouldOverwriteInput { path: PathBuf, input: PathBuf },

    /// Any other invalid argument for the named file (empty image, zero-sized map, bad value range, ...).
    #[error("{path}: {reason}")]
    Invalid { path: PathBuf, reason: String },
}

impl IoError {
    /// The file this error is about.
    pub fn path(&self) -> &std::path::Path {
        match self {
            IoError::Read { path, .. }
            | IoError::Write { path, .. }
            | IoError::CorruptImage { path, .. }
            | IoError::ChannelCount { path, .. }
            | IoError::BitDepth { path, .. }
            | IoError::SizeMismatch { path, .. }
            | IoError::BadValue { path, .. }
            | IoError::VelodyneLength { path, .. }
            | IoError::VelodyneNonFinite { path, .. }
            | IoError::CalibMissing { path, .. }
            | IoError::CalibMalformed { path, .. }
            | IoError::PfmHeader { path, .. }
            | IoError::PfmDataLength { path, .. }
            | IoError::Ply { path, .. }
            | IoError::CropOutOfBounds { path, .. }
            | IoError::WouldOverwriteInput { path, .. }
            | IoError::Invalid { path, .. } => path,
        }
    }
}

/// Shorthand for results of this module.
pub type IoResult<T> = Result<T, IoError>;
