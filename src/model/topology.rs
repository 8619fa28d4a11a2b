//! The 3D cost regularisation as data (spec §5.2): one row per layer, l19 to l37, that the graph
//! builder, the weight names and folding, the engine's weight upload and the kernel bench all read.
//! It depends on nothing else in the model; the widths come from `ModelSpec` (weights.rs).

use crate::kernels::conv3d::Conv3dShape;
use crate::kernels::deconv3d::Deconv3dShape;

/// What a layer computes (spec §5.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// Conv3d 3×3×3, stride 1.
    Conv,
    /// Conv3d 3×3×3, stride 2 (each side halved).
    Down,
    /// ConvTranspose3d 3×3×3, stride 2 (each side doubled).
    Up,
}

/// A channel count, in terms of the model's widths ([`ModelSpec`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Width {
    /// The cost volume's: both views' features, 2·f.
    Cost,
    C1,
    C2,
    C3,
    /// One channel: the costs of l37.
    One,
}

/// Where a layer's input comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Input {
    /// The cost volume, gathered from the two feature maps on the fly (spec §4).
    CostVolume,
    /// The output of another layer.
    Layer(u32),
}

/// One 3D layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer3d {
    pub l: u32,
    pub kind: Kind,
    pub cin: Width,
    pub cout: Width,
    pub input: Input,
    /// The layer whose output is added after the ReLU (spec §5.2).
    pub skip: Option<u32>,
    /// Resolution level of the output: 0 = full (l37's costs), 1 = half (the cost volume's), ...,
    /// 5 = 1/32. Its disparity axis has `maxdisp / 2^level` levels.
    pub level: u32,
    /// A CCVNorm layer in the LiDAR variants (conditioned at its output level, spec §7), else BN.
    pub ccv: bool,
    /// In the production plan the output overwrites its skip tensor (nothing reads that after), which
    /// keeps two of the largest tensors out of the peak.
    pub in_place: bool,
    /// Ends with a ReLU (every layer but l37).
    pub relu: bool,
}

const fn row(
    l: u32,
    kind: Kind,
    (cin, cout): (Width, Width),
    input: Input,
    skip: Option<u32>,
    level: u32,
    ccv: bool,
) -> Layer3d {
    Layer3d {
        l,
        kind,
        cin,
        cout,
        input,
        skip,
        level,
        ccv,
        in_place: l == 36,
        relu: l != 37,
    }
}

use Input::{CostVolume as Cv, Layer as L};
use Kind::{Conv, Down, Up};
use Width::{Cost, One, C1, C2, C3};

/// The nineteen layers in execution order (spec §5.2).
#[rustfmt::skip]
pub const LAYERS: [Layer3d; 19] = [
    row(19, Conv, (Cost, C1), Cv, None, 1, false),
    row(20, Conv, (C1, C1), L(19), None, 1, false),
    row(21, Down, (Cost, C2), Cv, None, 2, true),
    row(22, Conv, (C2, C2), L(21), None, 2, false),
    row(23, Conv, (C2, C2), L(22), None, 2, false),
    row(24, Down, (C2, C2), L(21), None, 3, true),
    row(25, Conv, (C2, C2), L(24), None, 3, false),
    row(26, Conv, (C2, C2), L(25), None, 3, false),
    row(27, Down, (C2, C2), L(24), None, 4, true),
    row(28, Conv, (C2, C2), L(27), None, 4, false),
    row(29, Conv, (C2, C2), L(28), None, 4, false),
    row(30, Down, (C2, C3), L(27), None, 5, true),
    row(31, Conv, (C3, C3), L(30), None, 5, false),
    row(32, Conv, (C3, C3), L(31), None, 5, false),
    row(33, Up, (C3, C2), L(32), Some(29), 4, true),
    row(34, Up, (C2, C2), L(33), Some(26), 3, true),
    row(35, Up, (C2, C2), L(34), Some(23), 2, true),
    row(36, Up, (C2, C1), L(35), Some(20), 1, false),
    row(37, Up, (C1, One), L(36), None, 0, false),
];

/// The first layer's number.
pub const FIRST: u32 = 19;
/// The last layer: its costs go to the soft-argmin (spec §6), which the production plan fuses
/// with it.
pub const LAST: u32 = 37;

/// Position of layer `l` in [`LAYERS`] (and in every per-layer vector).
#[track_caller]
pub fn index(l: u32) -> usize {
    assert!((FIRST..FIRST + 19).contains(&l), "no 3D layer l{l}");
    (l - FIRST) as usize
}

/// The row of layer `l`.
#[track_caller]
pub fn layer(l: u32) -> &'static Layer3d {
    &LAYERS[index(l)]
}

/// The CCVNorm layers with their levels.
pub fn ccv_layers() -> impl Iterator<Item = (u32, u32)> {
    LAYERS
        .iter()
        .filter_map(|y| y.ccv_level().map(|lv| (y.l, lv)))
}

/// The layers that read the cost volume (l19, l21), in order.
pub fn cost_layers() -> impl Iterator<Item = &'static Layer3d> {
    LAYERS.iter().filter(|y| y.reads_cost_volume())
}

/// Position of cost-volume layer `l` among [`cost_layers`].
#[track_caller]
pub fn cost_index(l: u32) -> usize {
    cost_layers()
        .position(|y| y.l == l)
        .unwrap_or_else(|| panic!("l{l} does not read the cost volume"))
}

/// The kernel shape of a layer for a padded `hp × wp` frame (`ModelSpec::shape`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    Conv(Conv3dShape),
    Deconv(Deconv3dShape),
}

impl Layer3d {
    /// A BN or CCVNorm after the conv (every layer but l37, a bare transposed conv; its weights
    /// have no `.0` / `.conv3d` prefix).
    pub fn has_norm(&self) -> bool {
        self.relu
    }
    pub fn is_deconv(&self) -> bool {
        self.kind == Kind::Up
    }
    pub fn stride(&self) -> u32 {
        if self.kind == Kind::Conv {
            1
        } else {
            2
        }
    }
    pub fn reads_cost_volume(&self) -> bool {
        self.input == Input::CostVolume
    }
    /// The conditioning level of a CCVNorm layer.
    pub fn ccv_level(&self) -> Option<u32> {
        self.ccv.then_some(self.level)
    }
    /// Resolution level of the input.
    pub fn input_level(&self) -> u32 {
        match self.kind {
            Kind::Conv => self.level,
            Kind::Down => self.level - 1,
            Kind::Up => self.level + 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_is_consistent() {
        for (i, y) in LAYERS.iter().enumerate() {
            assert_eq!(index(y.l), i);
            // each input and skip is computed earlier, at the level this layer reads / writes
            if let Input::Layer(src) = y.input {
                assert!(src < y.l, "l{}", y.l);
                assert_eq!(layer(src).level, y.input_level(), "l{} input", y.l);
                assert_eq!(layer(src).cout, y.cin, "l{} input width", y.l);
            } else {
                assert_eq!((y.input_level(), y.cin), (1, Width::Cost), "l{}", y.l);
            }
            if let Some(s) = y.skip {
                assert!(s < y.l);
                assert_eq!(layer(s).level, y.level, "l{} skip level", y.l);
                assert_eq!(layer(s).cout, y.cout, "l{} skip width", y.l);
            }
            assert!(!y.in_place || y.skip.is_some());
        }
        let ccv: Vec<_> = ccv_layers().collect();
        assert_eq!(
            ccv,
            [
                (21, 2),
                (24, 3),
                (27, 4),
                (30, 5),
                (33, 4),
                (34, 3),
                (35, 2)
            ]
        );
        assert_eq!(cost_layers().map(|y| y.l).collect::<Vec<_>>(), [19, 21]);
    }
}
