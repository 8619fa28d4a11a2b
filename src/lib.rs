//! ccvnorm: the CCVNorm LiDAR + stereo network (Wang et al., IROS 2019) as a wgpu compute-shader engine.
//!
//! Layers: [`gpu`] (device, buffers, errors), [`kernels`] (WGSL kernel library), [`reference`] (plain CPU
//! references of every kernel), [`io`] (file formats, LiDAR projection), [`metrics`], [`confidence`]
//! (the confidence map's encoding, mask and sparsification curve).
//!
//! "spec §N" in comments is section N of `docs/MODEL.md`, the model description the code follows.

pub mod confidence;
pub mod error;
pub mod gpu;
pub mod holdout;
pub mod io;
pub mod kernels;
pub mod metrics;
pub mod model;
pub mod reference;
pub mod resample;
pub mod tensorfile;
