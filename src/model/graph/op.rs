//! The graph's vocabulary: tensors (index, layout, size) and the ops over them, with what each reads,
//! writes and multiplies.

use crate::kernels::ccvnorm::Mode;
use crate::kernels::conv2d::{Conv2dShape, Epilogue};
use crate::kernels::conv3d::Conv3dShape;
use crate::kernels::deconv3d::Deconv3dShape;
use crate::kernels::lidar::LevelShape;
use crate::kernels::soft_argmin::{FusedShape, SoftArgminShape};

/// Index of a tensor in [`super::Graph::tensors`].
pub type T = usize;

/// How a tensor is laid out, for dumps in PyTorch's NCDHW order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Layout {
    /// `[n][c][h][w]`.
    Nchw {
        n: usize,
        c: usize,
        h: usize,
        w: usize,
    },
    /// D-major `[d][c][h][w]`; dumped as `[1][c][d][h][w]`.
    Dchw {
        d: usize,
        c: usize,
        h: usize,
        w: usize,
    },
    /// Opaque words (conditioning maps, soft-argmin state).
    Raw,
}

#[derive(Clone, Debug)]
pub struct TensorInfo {
    pub name: String,
    pub bytes: u64,
    /// Bytes per element: 4, or 2 for the cost-volume network's tensors under f16 storage.
    pub elem: u64,
    /// Inputs and outputs keep their own buffers across frames.
    pub persistent: bool,
    pub layout: Layout,
}

/// A CCVNorm fused into a conv's epilogue: its mode, layer (which names the tables), conditioning (the
/// level's map; for the hierarchical mode the layer's bin sums) and the map's mask words (hierarchical:
/// the layer's number of cells, which the hoisted epilogue indexes with).
#[derive(Clone, Copy, Debug)]
pub struct CcvFuse {
    pub mode: Mode,
    pub layer: u32,
    pub cond: T,
    pub nw: u32,
}

#[derive(Clone, Debug)]
pub enum Op {
    /// `w`: index of the 2D conv (0 conv1, 1..=16 block convs, 17 conv2).
    Conv2d {
        s: Conv2dShape,
        w: usize,
        input: T,
        residual: Option<T>,
        out: T,
        ep: Epilogue,
    },
    /// `w`: 3D layer number (19..=37).
    Conv3d {
        s: Conv3dShape,
        w: u32,
        input: T,
        skip: Option<T>,
        out: T,
        relu: bool,
        ccv: Option<CcvFuse>,
    },
    /// l19 / l21: a conv over the cost volume of `feat`, factored by view (kernels::costconv), with
    /// `maps` as scratch; falls back to the gathering conv3d where the maps exceed a binding.
    CostConv {
        s: Conv3dShape,
        w: u32,
        feat: T,
        maps: T,
        out: T,
        relu: bool,
        ccv: Option<CcvFuse>,
    },
    Deconv3d {
        s: Deconv3dShape,
        w: u32,
        input: T,
        skip: Option<T>,
        out: T,
        relu: bool,
        ccv: Option<CcvFuse>,
    },
    /// Per-(cell, channel) bin sums of hierarchical layer `layer` into `out`, for its fused epilogue.
    CcvHierPrep {
        layer: u32,
        c: u32,
        dc: u32,
        cells: u32,
        nw: u32,
        cond: T,
        out: T,
    },
    Lidar {
        s: LevelShape,
        continuous: bool,
        sd: T,
        out: T,
    },
    SoftArgmin {
        s: SoftArgminShape,
        cost: T,
        state: T,
        out: T,
        conf: T,
    },
    /// l37 fused with the soft-argmin: the cost volume is never stored.
    DeconvSoftArgmin {
        s: FusedShape,
        input: T,
        state: T,
        out: T,
        conf: T,
    },
}

impl Op {
    /// Tensors read (for liveness).
    pub fn reads(&self) -> Vec<T> {
        match self {
            Op::Conv2d {
                input, residual, ..
            } => [Some(*input), *residual].into_iter().flatten().collect(),
            Op::Conv3d {
                input, skip, ccv, ..
            }
            | Op::Deconv3d {
                input, skip, ccv, ..
            } => [Some(*input), *skip, ccv.map(|c| c.cond)]
                .into_iter()
                .flatten()
                .collect(),
            Op::CostConv { feat, ccv, .. } => [Some(*feat), ccv.map(|c| c.cond)]
                .into_iter()
                .flatten()
                .collect(),
            Op::Lidar { sd, .. } => vec![*sd],
            Op::CcvHierPrep { cond, .. } => vec![*cond],
            Op::SoftArgmin { cost, state, .. } => vec![*cost, *state],
            Op::DeconvSoftArgmin { input, state, .. } => vec![*input, *state],
        }
    }
    /// Tensors written.
    pub fn writes(&self) -> Vec<T> {
        match self {
            Op::Conv2d { out, .. } | Op::Conv3d { out, .. } | Op::Deconv3d { out, .. } => {
                vec![*out]
            }
            Op::CostConv { maps, out, .. } => vec![*maps, *out],
            Op::Lidar { out, .. } | Op::CcvHierPrep { out, .. } => vec![*out],
            Op::SoftArgmin {
                state, out, conf, ..
            }
            | Op::DeconvSoftArgmin {
                state, out, conf, ..
            } => vec![*state, *out, *conf],
        }
    }
    /// Multiply-accumulates.
    pub fn macs(&self) -> u64 {
        match self {
            Op::Conv2d { s, .. } => s.macs(),
            Op::Conv3d { s, .. } => s.macs(),
            Op::CostConv { s, .. } => crate::kernels::costconv::macs(s),
            Op::Deconv3d { s, .. } => s.macs(),
            Op::DeconvSoftArgmin { s, .. } => s.macs(),
            _ => 0,
        }
    }
}
