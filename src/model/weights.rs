//! Weights: a small source trait over safetensors (read into memory) or memory, variant detection from
//! the names, widths from the shapes, and a check of every name, shape and dtype (spec §13).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::Dtype;

use super::topology::{self, Layer3d, Shape, Width};
use crate::error::ModelError;
use crate::kernels::ccvnorm::Mode;
use crate::kernels::conv3d::Conv3dShape;
use crate::kernels::deconv3d::Deconv3dShape;

/// A read-only source of named tensors.
pub trait WeightSource {
    /// Where the tensors come from, for error messages.
    fn origin(&self) -> &Path;
    fn names(&self) -> Vec<String>;
    /// dtype, shape and little-endian bytes of a tensor.
    fn get(&self, name: &str) -> Option<(Dtype, Vec<usize>, &[u8])>;
}

/// A safetensors file, read into memory when opened. Not memory-mapped: a map of a file that is
/// truncated or rewritten while it is read ends the process with SIGBUS; a copy cannot change under
/// the reader. (The weights are uploaded to the device once, so the copy costs one read of the file.)
pub struct SafetensorsFile {
    path: PathBuf,
    bytes: Vec<u8>,
    index: HashMap<String, (Dtype, Vec<usize>, std::ops::Range<usize>)>,
}

impl SafetensorsFile {
    pub fn open(path: &Path) -> Result<Self, ModelError> {
        let map = std::fs::read(path).map_err(|e| ModelError::Read {
            path: path.into(),
            message: e.to_string(),
        })?;
        let fmt = |e: safetensors::SafeTensorError| ModelError::Format {
            path: path.into(),
            message: e.to_string(),
        };
        // deserialize validates the header and that every tensor lies inside the file
        safetensors::SafeTensors::deserialize(&map).map_err(fmt)?;
        let (n, meta) = safetensors::SafeTensors::read_metadata(&map).map_err(fmt)?;
        let base = 8 + n;
        let index = meta
            .tensors()
            .into_iter()
            .map(|(k, info)| {
                let (a, b) = info.data_offsets;
                (k, (info.dtype, info.shape.clone(), base + a..base + b))
            })
            .collect();
        Ok(SafetensorsFile {
            path: path.into(),
            bytes: map,
            index,
        })
    }
}

impl WeightSource for SafetensorsFile {
    fn origin(&self) -> &Path {
        &self.path
    }
    fn names(&self) -> Vec<String> {
        self.index.keys().cloned().collect()
    }
    fn get(&self, name: &str) -> Option<(Dtype, Vec<usize>, &[u8])> {
        self.index
            .get(name)
            .map(|(d, s, r)| (*d, s.clone(), &self.bytes[r.clone()]))
    }
}

/// Tensors held in memory (tests, tools).
pub struct MemorySource {
    pub origin: PathBuf,
    pub tensors: HashMap<String, (Dtype, Vec<usize>, Vec<u8>)>,
}

impl MemorySource {
    pub fn new(origin: &str) -> Self {
        MemorySource {
            origin: origin.into(),
            tensors: HashMap::new(),
        }
    }
    pub fn insert_f32(&mut self, name: &str, shape: &[usize], data: &[f32]) {
        self.tensors.insert(
            name.into(),
            (
                Dtype::F32,
                shape.to_vec(),
                bytemuck::cast_slice(data).to_vec(),
            ),
        );
    }
}

impl WeightSource for MemorySource {
    fn origin(&self) -> &Path {
        &self.origin
    }
    fn names(&self) -> Vec<String> {
        self.tensors.keys().cloned().collect()
    }
    fn get(&self, name: &str) -> Option<(Dtype, Vec<usize>, &[u8])> {
        self.tensors
            .get(name)
            .map(|(d, s, b)| (*d, s.clone(), b.as_slice()))
    }
}

/// The model variants ccvnorm runs (spec §0.2).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variant {
    /// Plain GC-Net, RGB only.
    GcNet,
    /// Input Fusion + hierarchical categorical CCVNorm: the paper's full model.
    CategoricalHier,
    /// Input Fusion + categorical CCVNorm.
    Categorical,
    /// Input Fusion + continuous CCVNorm.
    Continuous,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::GcNet => "gcnet",
            Variant::CategoricalHier => "categorical_hier",
            Variant::Categorical => "categorical",
            Variant::Continuous => "continuous",
        }
    }
    pub fn uses_lidar(self) -> bool {
        self != Variant::GcNet
    }
    /// The CCVNorm mode of the variant's conditioned layers (`None`: plain GC-Net).
    pub fn ccv_mode(self) -> Option<Mode> {
        match self {
            Variant::GcNet => None,
            Variant::CategoricalHier => Some(Mode::Hierarchical),
            Variant::Categorical => Some(Mode::Categorical),
            Variant::Continuous => Some(Mode::Continuous),
        }
    }
}

/// Variant, channel widths and maximum disparity, read from the weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModelSpec {
    pub variant: Variant,
    /// Input channels of conv1 (4 with Input Fusion, 3 for GC-Net).
    pub cin: usize,
    /// 2D feature width (32 in the paper).
    pub f: usize,
    /// 3D widths: l19/l20/l36 (32), l21–l29/l33–l35 (64), l30–l32 (128).
    pub c1: usize,
    pub c2: usize,
    pub c3: usize,
    /// Maximum disparity (192): the cost volume has maxdisp/2 levels.
    pub maxdisp: usize,
}

impl ModelSpec {
    /// The channel count `w` stands for in this model.
    pub fn width(&self, w: Width) -> usize {
        match w {
            Width::Cost => 2 * self.f,
            Width::C1 => self.c1,
            Width::C2 => self.c2,
            Width::C3 => self.c3,
            Width::One => 1,
        }
    }
    /// (input channels, output channels) of 3D layer `l`.
    pub fn io(&self, l: u32) -> (usize, usize) {
        let y = topology::layer(l);
        (self.width(y.cin), self.width(y.cout))
    }
    /// (disparity levels, height, width) of the 3D tensors at resolution `level` of a padded
    /// `hp × wp` frame: level 0 is l37's full-resolution costs, 1 the cost volume's half resolution.
    pub fn dims(&self, level: u32, hp: u32, wp: u32) -> (u32, u32, u32) {
        let d = (self.maxdisp / 2) as u32;
        if level == 0 {
            (2 * d, hp, wp)
        } else {
            (d >> (level - 1), hp >> level, wp >> level)
        }
    }
    /// The kernel shape of layer `y` for a padded `hp × wp` frame at this model's widths.
    pub fn shape(&self, y: &Layer3d, hp: u32, wp: u32) -> Shape {
        let (ci, co) = self.io(y.l);
        let (din, hin, win) = self.dims(y.input_level(), hp, wp);
        let (cin, cout) = (ci as u32, co as u32);
        if y.is_deconv() {
            return Shape::Deconv(Deconv3dShape {
                cin,
                cout,
                din,
                hin,
                win,
            });
        }
        Shape::Conv(Conv3dShape {
            cin,
            cout,
            din,
            hin,
            win,
            stride: y.stride(),
            cost: y.reads_cost_volume().then_some(self.f as u32),
        })
    }
    /// Disparity levels (= LiDAR bins) of the CCVNorm at `level`.
    pub fn dc(&self, level: u32) -> usize {
        self.maxdisp >> level
    }

    /// Every tensor the state_dict holds, in state_dict order: (name, shape, is the int64 counter).
    pub fn expected(&self) -> Vec<(String, Vec<usize>, bool)> {
        let mut v: Vec<(String, Vec<usize>, bool)> = Vec::new();
        let mut t = |n: String, s: &[usize]| v.push((n, s.to_vec(), false));
        let bn = |p: &str, c: usize| -> Vec<(String, Vec<usize>, bool)> {
            vec![
                (format!("{p}.weight"), vec![c], false),
                (format!("{p}.bias"), vec![c], false),
                (format!("{p}.running_mean"), vec![c], false),
                (format!("{p}.running_var"), vec![c], false),
                (format!("{p}.num_batches_tracked"), vec![], true),
            ]
        };
        let f = self.f;
        t("layer2d.conv1.0.weight".into(), &[f, self.cin, 5, 5]);
        t("layer2d.conv1.0.bias".into(), &[f]);
        let mut v2 = std::mem::take(&mut v);
        v2.extend(bn("layer2d.conv1.1", f));
        for i in 0..8 {
            let p = format!("layer2d.block1.{i}");
            v2.push((format!("{p}.conv1.weight"), vec![f, f, 3, 3], false));
            v2.extend(bn(&format!("{p}.bn1"), f));
            v2.push((format!("{p}.conv2.weight"), vec![f, f, 3, 3], false));
            v2.extend(bn(&format!("{p}.bn2"), f));
        }
        v2.push(("layer2d.conv2.weight".into(), vec![f, f, 3, 3], false));
        v2.push(("layer2d.conv2.bias".into(), vec![f], false));
        for y in &topology::LAYERS {
            let l = y.l;
            let (ci, co) = self.io(l);
            let wshape = if y.is_deconv() {
                vec![ci, co, 3, 3, 3]
            } else {
                vec![co, ci, 3, 3, 3]
            };
            if !y.has_norm() {
                v2.push((format!("layer3d.l{l}.weight"), wshape, false));
                v2.push((format!("layer3d.l{l}.bias"), vec![co], false));
                continue;
            }
            match (y.ccv_level(), self.variant) {
                (Some(level), var) if var != Variant::GcNet => {
                    let p = format!("layer3d.l{l}");
                    v2.push((format!("{p}.conv3d.weight"), wshape, false));
                    v2.push((format!("{p}.conv3d.bias"), vec![co], false));
                    let b = format!("{p}.bn_layer");
                    let (c, dc) = (co, self.dc(level));
                    let stats = |v2: &mut Vec<(String, Vec<usize>, bool)>| {
                        v2.push((format!("{b}.running_mean"), vec![c], false));
                        v2.push((format!("{b}.running_var"), vec![c], false));
                        v2.push((format!("{b}.num_batches_tracked"), vec![], true));
                    };
                    match var {
                        Variant::CategoricalHier => {
                            for n in [
                                "catcbn_weight_weight",
                                "catcbn_weight_bias",
                                "catcbn_bias_weight",
                                "catcbn_bias_bias",
                                "catcbn_weight",
                                "catcbn_bias",
                            ] {
                                v2.push((format!("{b}.{n}"), vec![1, c, dc], false));
                            }
                            v2.push((format!("{b}.invalid_weight"), vec![1, c, dc, 1], false));
                            v2.push((format!("{b}.invalid_bias"), vec![1, c, dc, 1], false));
                            stats(&mut v2);
                        }
                        Variant::Categorical => {
                            v2.push((format!("{b}.weight"), vec![1, c * dc, dc + 1], false));
                            v2.push((format!("{b}.bias"), vec![1, c * dc, dc + 1], false));
                            stats(&mut v2);
                        }
                        Variant::Continuous => {
                            v2.push((format!("{b}.weight"), vec![1, c, dc, 1], false));
                            v2.push((format!("{b}.bias"), vec![1, c, dc, 1], false));
                            stats(&mut v2);
                            for n in ["gamma_conv", "beta_conv"] {
                                v2.push((format!("{b}.{n}.weight"), vec![c * dc, 1, 1, 1], false));
                                v2.push((format!("{b}.{n}.bias"), vec![c * dc], false));
                            }
                        }
                        Variant::GcNet => unreachable!(),
                    }
                }
                _ => {
                    let p = format!("layer3d.l{l}");
                    v2.push((format!("{p}.0.weight"), wshape, false));
                    v2.push((format!("{p}.0.bias"), vec![co], false));
                    v2.extend(bn(&format!("{p}.1"), co));
                }
            }
        }
        v2
    }
}

/// The largest channel width or maximum disparity [`detect`] accepts (the paper's are 32–128 and 192).
pub const MAX_DIM: usize = 1 << 16;

fn shape_of(src: &dyn WeightSource, name: &str) -> Option<Vec<usize>> {
    src.get(name).map(|(_, s, _)| s)
}

/// Reads the variant, widths and maximum disparity from the names and shapes.
/// `gcnet_maxdisp` is used for plain GC-Net, whose weights do not fix it.
pub fn detect(src: &dyn WeightSource, gcnet_maxdisp: usize) -> Result<ModelSpec, ModelError> {
    let err = |m: String| ModelError::Variant {
        path: src.origin().into(),
        message: m,
    };
    let need = |n: &str, rank: usize| -> Result<Vec<usize>, ModelError> {
        let s = shape_of(src, n).ok_or_else(|| ModelError::Missing {
            path: src.origin().into(),
            name: n.into(),
            expected: vec![],
        })?;
        if s.len() != rank {
            return Err(err(format!("'{n}' has rank {}, expected {rank}", s.len())));
        }
        Ok(s)
    };
    let b = "layer3d.l21.bn_layer";
    let variant = if src.get(&format!("{b}.catcbn_weight_weight")).is_some() {
        Variant::CategoricalHier
    } else if src.get(&format!("{b}.gamma_conv.weight")).is_some() {
        Variant::Continuous
    } else if let Some(s) = shape_of(src, &format!("{b}.weight")) {
        match s.len() {
            3 if s[2] >= 2 => Variant::Categorical,
            _ => {
                return Err(err(format!(
                    "'{b}.weight' has shape {s:?}: a naive CBN variant, which ccvnorm does not run"
                )))
            }
        }
    } else if src.get("layer3d.l21.0.weight").is_some() {
        Variant::GcNet
    } else {
        return Err(err(
            "found neither 'layer3d.l21.bn_layer.*' (CCVNorm) nor 'layer3d.l21.0.weight' (GC-Net)"
                .into(),
        ));
    };
    let c1w = need("layer2d.conv1.0.weight", 4)?;
    let (f, cin) = (c1w[0], c1w[1]);
    let c1 = need("layer3d.l19.0.weight", 5)?[0];
    let mid = if variant == Variant::GcNet {
        "0"
    } else {
        "conv3d"
    };
    let c2 = need(&format!("layer3d.l21.{mid}.weight"), 5)?[0];
    let c3 = need(&format!("layer3d.l30.{mid}.weight"), 5)?[0];
    // A shape with a 0 dimension holds no data, so safetensors accepts any size in its other dimensions:
    // bound the widths and the disparity range before any arithmetic on them (`4 * dc`, `2 * f`, `c * dc`).
    let x4 = |n: usize| n.saturating_mul(4);
    let maxdisp = match variant {
        Variant::GcNet => gcnet_maxdisp,
        Variant::CategoricalHier => x4(need(&format!("{b}.catcbn_weight_weight"), 3)?[2]),
        Variant::Categorical => x4(need(&format!("{b}.weight"), 3)?[2] - 1),
        Variant::Continuous => x4(need(&format!("{b}.weight"), 4)?[2]),
    };
    if maxdisp == 0 || maxdisp % 32 != 0 || maxdisp > MAX_DIM {
        return Err(err(format!(
            "maximum disparity {maxdisp} is not a positive multiple of 32 up to {MAX_DIM}"
        )));
    }
    for (what, v) in [
        ("layer2d.conv1.0.weight", f),
        ("layer3d.l19.0.weight", c1),
        (&*format!("layer3d.l21.{mid}.weight"), c2),
        (&*format!("layer3d.l30.{mid}.weight"), c3),
    ] {
        if v == 0 || v > MAX_DIM {
            return Err(err(format!(
                "'{what}' gives a channel width of {v}, expected 1 to {MAX_DIM}"
            )));
        }
    }
    let expect_cin = if variant == Variant::GcNet { 3 } else { 4 };
    if cin != expect_cin {
        return Err(ModelError::Shape {
            path: src.origin().into(),
            name: "layer2d.conv1.0.weight".into(),
            actual: c1w,
            expected: vec![f, expect_cin, 5, 5],
        });
    }
    Ok(ModelSpec {
        variant,
        cin,
        f,
        c1,
        c2,
        c3,
        maxdisp,
    })
}

/// Every tensor of a validated state_dict as f32 (the int64 counters are checked, then dropped).
pub struct StateDict {
    pub spec: ModelSpec,
    pub tensors: HashMap<String, Vec<f32>>,
}

impl StateDict {
    pub fn get(&self, name: &str) -> &[f32] {
        self.tensors
            .get(name)
            .unwrap_or_else(|| panic!("validated state_dict lacks {name}"))
    }
}

/// Detects the variant, then checks every expected name, shape and dtype, rejects extra tensors and
/// non-finite values, and returns the tensors.
pub fn load(src: &dyn WeightSource, gcnet_maxdisp: usize) -> Result<StateDict, ModelError> {
    let spec = detect(src, gcnet_maxdisp)?;
    let path: PathBuf = src.origin().into();
    let expected = spec.expected();
    let mut tensors = HashMap::new();
    for (name, shape, is_int) in &expected {
        let (dtype, actual, bytes) = src.get(name).ok_or_else(|| ModelError::Missing {
            path: path.clone(),
            name: name.clone(),
            expected: shape.clone(),
        })?;
        if &actual != shape {
            return Err(ModelError::Shape {
                path: path.clone(),
                name: name.clone(),
                actual,
                expected: shape.clone(),
            });
        }
        let want = if *is_int { Dtype::I64 } else { Dtype::F32 };
        if dtype != want {
            return Err(ModelError::Dtype {
                path: path.clone(),
                name: name.clone(),
                actual: dtype.to_string(),
                expected: want.to_string(),
            });
        }
        if *is_int {
            continue;
        }
        let vals: Vec<f32> = bytemuck::pod_collect_to_vec(bytes);
        if let Some(i) = vals.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite {
                path: path.clone(),
                name: name.clone(),
                index: i,
            });
        }
        tensors.insert(name.clone(), vals);
    }
    let known: std::collections::HashSet<&str> =
        expected.iter().map(|(n, _, _)| n.as_str()).collect();
    let mut extra: Vec<String> = src
        .names()
        .into_iter()
        .filter(|n| !known.contains(n.as_str()))
        .collect();
    extra.sort();
    if let Some(name) = extra.into_iter().next() {
        return Err(ModelError::Unexpected {
            path,
            name,
            variant: spec.variant.name().into(),
        });
    }
    Ok(StateDict { spec, tensors })
}
