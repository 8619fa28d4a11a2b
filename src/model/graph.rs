//! The model as a flat graph of ops over named tensors, built once per padded input size.

use super::weights::{ModelSpec, Variant, CCV_LAYERS};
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

    /// The whole network for an `ho x wo` input, run at the padded size. `production` lets l36 add onto
    /// x20 in place (the debug plan keeps every layer's output); `fused_tail` runs l37 and the
    /// soft-argmin as one kernel (the cost volume is not stored); without it l37's output is a tensor
    /// (debug dumps). `half`: the 3D tensors (every activation of the cost-volume network, l19 to
    /// l37) are stored as f16; the 2D features, the LiDAR maps and the disparity stay f32.
    pub fn build(
        spec: &ModelSpec,
        ho: u32,
        wo: u32,
        production: bool,
        fused_tail: bool,
        half: bool,
    ) -> Graph {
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

        // 2D feature extractor on both views at once (spec §3)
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

        // conditioning maps (spec §7), one per level used
        let mode = match spec.variant {
            Variant::GcNet => None,
            Variant::CategoricalHier => Some(Mode::Hierarchical),
            Variant::Categorical => Some(Mode::Categorical),
            Variant::Continuous => Some(Mode::Continuous),
        };
        let mut cond = std::collections::BTreeMap::new();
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

        // 3D regularisation (spec §5)
        let d = (spec.maxdisp / 2) as u32;
        // level 0 = full resolution (l37 output), 1 = half (cost volume), ... 5 = 1/32
        let dims = |lv: u32| {
            if lv == 0 {
                (2 * d, hp, wp)
            } else {
                (d >> (lv - 1), hp >> lv, wp >> lv)
            }
        };
        let out3 = |g: &mut Graph, l: u32, lv: u32| {
            let (dd, hh, ww) = dims(lv);
            let c = spec.io(l).1;
            g.tensor(
                &format!("l{l}"),
                Layout::Dchw {
                    d: dd as usize,
                    c,
                    h: hh as usize,
                    w: ww as usize,
                },
                false,
            )
        };
        let ccv_level = |l: u32| CCV_LAYERS.iter().find(|(n, _)| *n == l).map(|&(_, lv)| lv);
        // a conv or deconv layer, then CCVNorm (conditional layers of LiDAR variants) or folded BN
        let layer =
            |g: &mut Graph, l: u32, input: T, lv_in: u32, stride: u32, skip: Option<T>| -> T {
                let (ci, co) = spec.io(l);
                let deconv = ModelSpec::is_deconv(l);
                let lv_out = if deconv {
                    lv_in - 1
                } else if stride == 2 {
                    lv_in + 1
                } else {
                    lv_in
                };
                let conditional = ccv_level(l).filter(|_| mode.is_some());
                // production plan: l36 adds its result onto x20 in place (x20 is not needed after),
                // which keeps two 1.25 GiB tensors out of the peak at KITTI size
                let out = match skip {
                    Some(sk) if production && l == 36 && conditional.is_none() => sk,
                    _ => out3(g, l, lv_out),
                };
                let relu = l != 37;
                // CCVNorm (with the ReLU and skip after it) runs in the conv's epilogue
                let ccv = match (conditional, mode) {
                    (Some(level), Some(m)) => {
                        assert_eq!(level, lv_out, "l{l}: conditioning level");
                        let (map, mut nw) = cond[&level];
                        let mut cond = map;
                        if m == Mode::Hierarchical {
                            // the sums over the cell's bins do not depend on the level: once per layer
                            let (dd, hh, ww) = dims(lv_out);
                            let cells = hh * ww;
                            let c = co as u32;
                            cond = g.raw(
                                &format!("l{l}.binsums"),
                                crate::kernels::ccvnorm::hier_sums_bytes(c, cells as u64),
                            );
                            g.ops.push(Op::CcvHierPrep {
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
                let (k_skip, k_relu) = (skip, relu);
                if deconv {
                    let (dd, hh, ww) = dims(lv_in);
                    let s = Deconv3dShape {
                        cin: ci as u32,
                        cout: co as u32,
                        din: dd,
                        hin: hh,
                        win: ww,
                    };
                    g.ops.push(Op::Deconv3d {
                        s,
                        w: l,
                        input,
                        skip: k_skip,
                        out,
                        relu: k_relu,
                        ccv,
                    });
                } else {
                    let cost = (l == 19 || l == 21).then_some(f);
                    let (dd, hh, ww) = if cost.is_some() {
                        (d, h2, w2)
                    } else {
                        dims(lv_in)
                    };
                    let s = Conv3dShape {
                        cin: ci as u32,
                        cout: co as u32,
                        din: dd,
                        hin: hh,
                        win: ww,
                        stride,
                        cost,
                    };
                    if cost.is_some() {
                        let maps = g.raw(
                            &format!("l{l}.maps"),
                            crate::kernels::costconv::maps_len(&s) * 4,
                        );
                        g.ops.push(Op::CostConv {
                            s,
                            w: l,
                            feat: input,
                            maps,
                            out,
                            relu: k_relu,
                            ccv,
                        });
                    } else {
                        g.ops.push(Op::Conv3d {
                            s,
                            w: l,
                            input,
                            skip: k_skip,
                            out,
                            relu: k_relu,
                            ccv,
                        });
                    }
                }
                out
            };
        let l19 = layer(&mut g, 19, feat, 1, 1, None);
        let x20 = layer(&mut g, 20, l19, 1, 1, None);
        let x21 = layer(&mut g, 21, feat, 1, 2, None);
        let l22 = layer(&mut g, 22, x21, 2, 1, None);
        let x23 = layer(&mut g, 23, l22, 2, 1, None);
        let x24 = layer(&mut g, 24, x21, 2, 2, None);
        let l25 = layer(&mut g, 25, x24, 3, 1, None);
        let x26 = layer(&mut g, 26, l25, 3, 1, None);
        let x27 = layer(&mut g, 27, x24, 3, 2, None);
        let l28 = layer(&mut g, 28, x27, 4, 1, None);
        let x29 = layer(&mut g, 29, l28, 4, 1, None);
        let l30 = layer(&mut g, 30, x27, 4, 2, None);
        let l31 = layer(&mut g, 31, l30, 5, 1, None);
        let x32 = layer(&mut g, 32, l31, 5, 1, None);
        let x33 = layer(&mut g, 33, x32, 5, 1, Some(x29));
        let x34 = layer(&mut g, 34, x33, 4, 1, Some(x26));
        let x35 = layer(&mut g, 35, x34, 3, 1, Some(x23));
        let x36 = layer(&mut g, 36, x35, 2, 1, Some(x20));
        // soft-argmin (spec §6), cropped back to the input size
        if fused_tail {
            let s = FusedShape {
                cin: spec.c1 as u32,
                din: d,
                hin: h2,
                win: w2,
                ho,
                wo,
            };
            let state = g.raw("softargmin.state", s.state_bytes());
            g.ops.push(Op::DeconvSoftArgmin {
                s,
                input: x36,
                state,
                out: g.disparity,
                conf: g.confidence,
            });
        } else {
            let cost = layer(&mut g, 37, x36, 1, 1, None);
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

    pub fn macs(&self) -> u64 {
        self.ops.iter().map(Op::macs).sum()
    }
}
