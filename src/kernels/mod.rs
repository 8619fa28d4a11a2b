//! The WGSL kernel library: one shader file per family (under `shaders/`), one cached pipeline per
//! (kernel, variant), explicit bind-group layouts.
//!
//! Binding convention for every kernel: `@binding(0)` is the uniform of shapes and offsets, then the
//! read-only storage buffers, then the read-write ones. Work is spread over a 2D grid of workgroups of
//! [`WG`] invocations to stay under 65,535 workgroups per dimension: the element-wise shaders compute
//! their index as `gid = (wid.y * nwg.x + wid.x) * WG + lid` (`workgroup_id`, `num_workgroups`,
//! `local_invocation_index`) and guard it with the uniform's element count; the conv kernels put the
//! positions along x of the grid and the depth slice and channel block along y and z.

//!
//! Files: [`registry`] (sources, keys, what each variant compiles to), [`preprocess`] (the shader
//! text preprocessor), [`library`] (the per-device pipeline cache and tuning table, [`Kernels`]),
//! [`tune`] (tunable layers), [`tensor`] (tensor views, binding windows, slab tiling), [`pack`]
//! (weight packing), then one module per kernel family.

pub mod library;
pub mod pack;
pub mod preprocess;
pub mod registry;
pub mod tensor;
pub mod tune;

pub mod ccvnorm;
pub mod conv2d;
pub mod conv3d;
pub mod costconv;
pub mod deconv3d;
pub mod lidar;
pub mod peak;
pub mod soft_argmin;
pub mod winograd;
pub mod winograd_split;

pub use crate::gpu::{Kernel, Step};
pub use library::{IntoKernels, Kernels};
pub use pack::{ocb_for, pack_weights, pad_bias, ConvShape, PackedConv, OCB};
pub use preprocess::preprocess;
pub use registry::{source, Io, KernelKey};
pub(crate) use tensor::{binding_error, window_bytes};
pub use tensor::{slabs, TRef, Window};
pub use tune::TuneKey;

/// The layout of a `#[repr(C)]` struct for [`registry::check_uniform`]: `uniform_layout!(Params {
/// a, b, _pad })` gives its size and each listed field's name and offset; leaving a field out does not
/// compile.
#[cfg(test)]
#[macro_export]
macro_rules! uniform_layout {
    ($t:ident { $($f:ident),* $(,)? }) => {{
        #[allow(dead_code)]
        fn every_field_listed(p: $t) {
            let $t { $($f: _),* } = p;
        }
        (
            std::mem::size_of::<$t>(),
            vec![$((stringify!($f), std::mem::offset_of!($t, $f))),*],
        )
    }};
}

/// Invocations per workgroup, for every kernel (the register-blocked convs take fewer over small
/// planes, [`plane_wg`]).
pub const WG: u32 = 64;

/// The workgroup size of a register-blocked kernel whose workgroups cover `nblk` blocks of one output
/// plane (conv3d, the transposed conv, the Winograd products pass): [`WG`], or the smallest power of two from 8 (lavapipe's SIMD width) that covers a smaller
/// plane. Every lane of a workgroup runs the whole loop nest, the idle ones on a clamped block, so
/// a 64-lane workgroup over the 32 blocks of l30's 4x8 plane (128x256 frame) did twice the work it
/// needed.
pub fn plane_wg(nblk: u32) -> u32 {
    nblk.next_power_of_two().clamp(8, WG)
}
