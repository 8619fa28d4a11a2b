//! The subcommands of the `ccvnorm` binary that work on files: `infer`, `eval` and `demo`.
//!
//! - [`device`]: device selection, activation storage, tuning and its cache.
//! - [`common`]: crops, weights lookup, the per-frame input ([`common::StereoInput`]) and
//!   running it through the engine.
//! - [`infer`]: one stereo pair (+ LiDAR) → disparity/depth/colour/point-cloud files.
//! - [`sequence`]: `infer --sequence`, a drive streamed through one engine.
//! - [`layout`]: the data-set layouts `eval` understands.
//! - [`eval`]: a whole data set → per-frame and mean metrics, error maps ([`eval_frame`]: one frame).
//! - [`demo`]: the shipped KITTI frame with the shipped weights.

pub mod common;
pub mod demo;
pub mod device;
pub mod eval;
pub mod eval_frame;
pub mod eval_table;
pub mod infer;
pub mod layout;
pub mod load;
pub mod scale;
pub mod sequence;
