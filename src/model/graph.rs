//! The model as a flat graph of ops over named tensors, built once per padded input size.

use std::collections::{BTreeMap, HashMap};

use super::topology::{layer, Input, Layer3d, Shape, LAST, LAYERS};
use super::weights::ModelSpec;
use crate::kernels::ccvnorm::Mode;
use crate::kernels::conv2d::{Conv2dShape, Epilogue};
use crate::kernels::conv3d::Conv3dShape;
use crate::kernels::deconv3d::Deconv3dShape;
use crate::kernels::lidar::LevelShape;
use crate::kernels::soft_argmin::{FusedShape, SoftArgminShape};

/// Index of a tensor in [`Graph::tensors`].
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

/// What a graph is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GraphOptions {
    /// Layers marked in place in the table (l36) add onto their skip tensor instead of writing one
    /// of their own (production); without it every layer's output is kept (debug dumps).
    pub in_place: bool,
    /// The last layer and the soft-argmin run as one kernel (its costs are not stored); without it
    /// the costs are a tensor.
    pub fused_tail: bool,
    /// The 3D tensors (every activation of the cost-volume network, l19 to l37) are stored as f16;
    /// the 2D features, the LiDAR maps and the disparity stay f32.
    pub half: bool,
}

impl GraphOptions {
    /// Every tensor kept, for dumping intermediates.
    pub fn debug(half: bool) -> GraphOptions {
        GraphOptions {
            in_place: false,
            fused_tail: false,
            half,
        }
    }
    /// Memory reused where the table allows, the tail fused or not.
    pub fn production(fused_tail: bool, half: bool) -> GraphOptions {
        GraphOptions {
            in_place: true,
            fused_tail,
            half,
        }
    }
}

/// Ops in execution order over tensors.
pub struct Graph {
    pub tensors: Vec<TensorInfo>,
    pub ops: Vec<Op>,
    pub img: T,
    pub sd: T,
    pub disparity: T,
    /// The disparity's confidence (`[ho][wo]`, softmax mass near the mode; kernels::soft_argmin).
    pub confidence: T,
    /// Padded size the network runs at, and the output size.
    pub hp: u32,
    pub wp: u32,
    pub ho: u32,
    pub wo: u32,
    /// The 3D (`Dchw`) tensors are stored as f16.
    pub half: bool,
}

/// Rounds up to the next multiple of 32 (the network needs it; see the README on padding).
pub fn pad32(n: u32) -> u32 {
    n.div_ceil(32) * 32
}

impl Graph {
    fn tensor(&mut self, name: &str, layout: Layout, persistent: bool) -> T {
        let elem = if self.half && matches!(layout, Layout::Dchw { .. }) {
            2
        } else {
            4
        };
        let bytes = match &layout {
            Layout::Nchw { n, c, h, w } => (n * c * h * w) as u64 * 4,
            Layout::Dchw { d, c, h, w } => (d * c * h * w) as u64 * elem,
            Layout::Raw => unreachable!("raw tensors use raw()"),
        };
        self.tensors.push(TensorInfo {
            name: name.into(),
            bytes,
            elem,
            persistent,
            layout,
        });
        self.tensors.len() - 1
    }
    fn raw(&mut self, name: &str, bytes: u64) -> T {
        self.tensors.push(TensorInfo {
            name: name.into(),
            bytes,
            elem: 4,
            persistent: false,
            layout: Layout::Raw,
        });
        self.tensors.len() - 1
    }

    /// The whole network for an `ho x wo` input, run at the padded size, with the options of the
    /// plan it is for ([`GraphOptions`]).
    pub fn build(spec: &ModelSpec, ho: u32, wo: u32, opts: GraphOptions) -> Graph {
        let GraphOptions {
            in_place,
            fused_tail,
            half,
        } = opts;
        let (hp, wp) = (pad32(ho), pad32(wo));
        let mut g = Graph {
            tensors: vec![],
            ops: vec![],
            img: 0,
            sd: 0,
            disparity: 0,
            confidence: 0,
            hp,
            wp,
            ho,
            wo,
            half,
        };
        let (h, w) = (hp as usize, wp as usize);
        g.img = g.tensor(
            "input",
            Layout::Nchw {
                n: 2,
                c: spec.cin,
                h,
                w,
            },
            true,
        );
        g.sd = g.tensor("left_sd", Layout::Nchw { n: 1, c: 1, h, w }, true);
        g.disparity = g.tensor(
            "disparity",
            Layout::Nchw {
                n: 1,
                c: 1,
                h: ho as usize,
                w: wo as usize,
            },
            true,
        );
        g.confidence = g.tensor(
            "confidence",
            Layout::Nchw {
                n: 1,
                c: 1,
                h: ho as usize,
                w: wo as usize,
            },
            true,
        );

        let feat = g.features(spec);
        let mode = spec.variant.ccv_mode();
        let cond = g.conditioning(spec, mode);
        // 3D regularisation (spec §5), layer by layer from the table
        let d = (spec.maxdisp / 2) as u32;
        let mut outs: HashMap<u32, T> = HashMap::new();
        for y in LAYERS.iter().filter(|y| !(fused_tail && y.l == LAST)) {
            let input = match y.input {
                Input::CostVolume => feat,
                Input::Layer(src) => outs[&src],
            };
            let skip = y.skip.map(|s| outs[&s]);
            let out = g.layer3d(spec, y, mode, &cond, input, skip, in_place);
            outs.insert(y.l, out);
        }
        let tail_in = match layer(LAST).input {
            Input::Layer(src) => outs[&src],
            Input::CostVolume => unreachable!("l{LAST} reads a layer"),
        };
        // soft-argmin (spec §6), cropped back to the input size
        if fused_tail {
            let (din, hin, win) = spec.dims(layer(LAST).input_level(), hp, wp);
            let s = FusedShape {
                cin: spec.io(LAST).0 as u32,
                din,
                hin,
                win,
                ho,
                wo,
            };
            let state = g.raw("softargmin.state", s.state_bytes());
            g.ops.push(Op::DeconvSoftArgmin {
                s,
                input: tail_in,
                state,
                out: g.disparity,
                conf: g.confidence,
            });
        } else {
            let cost = outs[&LAST];
            let s = SoftArgminShape {
                d: 2 * d,
                h: hp,
                w: wp,
                ho,
                wo,
            };
            let state = g.raw(
                "softargmin.state",
                crate::kernels::soft_argmin::state_bytes(&s),
            );
            g.ops.push(Op::SoftArgmin {
                s,
                cost,
                state,
                out: g.disparity,
                conf: g.confidence,
            });
        }
        g
    }

    /// The 2D feature extractor on both views at once (spec §3); returns the feature maps.
    fn features(&mut self, spec: &ModelSpec) -> T {
        let g = self;
        let (hp, wp) = (g.hp, g.wp);
        let f = spec.f as u32;
        let (h2, w2) = (hp / 2, wp / 2);
        let nchw = |c: u32| Layout::Nchw {
            n: 2,
            c: c as usize,
            h: h2 as usize,
            w: w2 as usize,
        };
        let s1 = Conv2dShape {
            n: 2,
            cin: spec.cin as u32,
            cout: f,
            hin: hp,
            win: wp,
            k: 5,
            stride: 2,
            pad: 2,
        };
        let mut x = g.tensor("conv1", nchw(f), false);
        g.ops.push(Op::Conv2d {
            s: s1,
            w: 0,
            input: g.img,
            residual: None,
            out: x,
            ep: Epilogue {
                relu: true,
                ..Default::default()
            },
        });
        let s3 = Conv2dShape {
            n: 2,
            cin: f,
            cout: f,
            hin: h2,
            win: w2,
            k: 3,
            stride: 1,
            pad: 1,
        };
        for i in 0..8 {
            let t = g.tensor(&format!("block{i}.a"), nchw(f), false);
            g.ops.push(Op::Conv2d {
                s: s3,
                w: 1 + 2 * i,
                input: x,
                residual: None,
                out: t,
                ep: Epilogue {
                    relu: true,
                    ..Default::default()
                },
            });
            let o = g.tensor(&format!("block{i}"), nchw(f), false);
            g.ops.push(Op::Conv2d {
                s: s3,
                w: 2 + 2 * i,
                input: t,
                residual: Some(x),
                out: o,
                ep: Epilogue {
                    relu: false,
                    residual: true,
                    relu_after: true,
                },
            });
            x = o;
        }
        let feat = g.tensor("feat", nchw(f), false);
        g.ops.push(Op::Conv2d {
            s: s3,
            w: 17,
            input: x,
            residual: None,
            out: feat,
            ep: Epilogue::default(),
        });

        feat
    }

    /// The conditioning maps of the CCVNorm layers (spec §7), one per level used.
    fn conditioning(&mut self, spec: &ModelSpec, mode: Option<Mode>) -> BTreeMap<u32, (T, u32)> {
        let g = self;
        let (hp, wp) = (g.hp, g.wp);
        let mut cond = BTreeMap::new();
        if let Some(m) = mode {
            for level in 2..=5u32 {
                let s = LevelShape {
                    h: hp,
                    w: wp,
                    f: 1 << level,
                    nlevel: spec.maxdisp as u32,
                };
                let (hc, wc) = s.cells();
                let cont = m == Mode::Continuous;
                let bytes = if cont {
                    hc as u64 * wc as u64 * 4
                } else {
                    s.categorical_words() * 4
                };
                let t = g.raw(&format!("cond.M{}", 1 << level), bytes);
                g.ops.push(Op::Lidar {
                    s,
                    continuous: cont,
                    sd: g.sd,
                    out: t,
                });
                cond.insert(level, (t, s.nw()));
            }
        }

        cond
    }

    /// Adds one 3D layer (spec §5.2): its conv or transposed conv, then CCVNorm (the conditional
    /// layers of the LiDAR variants) or folded BN, the ReLU and the skip, all in one op; returns its
    /// output tensor.
    #[allow(clippy::too_many_arguments)]
    fn layer3d(
        &mut self,
        spec: &ModelSpec,
        y: &Layer3d,
        mode: Option<Mode>,
        cond: &BTreeMap<u32, (T, u32)>,
        input: T,
        skip: Option<T>,
        in_place: bool,
    ) -> T {
        let (hp, wp) = (self.hp, self.wp);
        let l = y.l;
        let co = spec.io(l).1;
        let conditional = y.ccv_level().filter(|_| mode.is_some());
        // production plan: the layer adds its result onto its skip in place (nothing reads the skip
        // after), which keeps two 1.25 GiB tensors out of the peak at KITTI size
        let out = match skip {
            Some(sk) if in_place && y.in_place && conditional.is_none() => sk,
            _ => {
                let (dd, hh, ww) = spec.dims(y.level, hp, wp);
                let layout = Layout::Dchw {
                    d: dd as usize,
                    c: co,
                    h: hh as usize,
                    w: ww as usize,
                };
                self.tensor(&format!("l{l}"), layout, false)
            }
        };
        let relu = y.relu;
        // CCVNorm (with the ReLU and skip after it) runs in the conv's epilogue
        let ccv = match (conditional, mode) {
            (Some(level), Some(m)) => {
                let (map, mut nw) = cond[&level];
                let mut cond = map;
                if m == Mode::Hierarchical {
                    // the sums over the cell's bins do not depend on the level: once per layer
                    let (dd, hh, ww) = spec.dims(level, hp, wp);
                    let cells = hh * ww;
                    let c = co as u32;
                    cond = self.raw(
                        &format!("l{l}.binsums"),
                        crate::kernels::ccvnorm::hier_sums_bytes(c, cells as u64),
                    );
                    self.ops.push(Op::CcvHierPrep {
                        layer: l,
                        c,
                        dc: dd,
                        cells,
                        nw,
                        cond: map,
                        out: cond,
                    });
                    nw = cells; // what the hoisted epilogue indexes with
                }
                Some(CcvFuse {
                    mode: m,
                    layer: l,
                    cond,
                    nw,
                })
            }
            _ => None,
        };
        let op = match spec.shape(y, hp, wp) {
            Shape::Deconv(s) => Op::Deconv3d {
                s,
                w: l,
                input,
                skip,
                out,
                relu,
                ccv,
            },
            Shape::Conv(s) if s.cost.is_some() => {
                let maps = self.raw(
                    &format!("l{l}.maps"),
                    crate::kernels::costconv::maps_len(&s) * 4,
                );
                Op::CostConv {
                    s,
                    w: l,
                    feat: input,
                    maps,
                    out,
                    relu,
                    ccv,
                }
            }
            Shape::Conv(s) => Op::Conv3d {
                s,
                w: l,
                input,
                skip,
                out,
                relu,
                ccv,
            },
        };
        self.ops.push(op);
        out
    }

    pub fn macs(&self) -> u64 {
        self.ops.iter().map(Op::macs).sum()
    }
}
