//! The model as a flat graph of ops over named tensors, built once per padded input size.

use std::collections::{BTreeMap, HashMap};

use super::topology::{layer, Input, Layer3d, Shape, LAST, LAYERS};
use super::weights::ModelSpec;
use crate::kernels::ccvnorm::Mode;
use crate::kernels::conv2d::{Conv2dShape, Epilogue};
use crate::kernels::lidar::LevelShape;
use crate::kernels::soft_argmin::{FusedShape, SoftArgminShape};

mod op;
pub use op::{CcvFuse, Layout, Op, TensorInfo, T};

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
