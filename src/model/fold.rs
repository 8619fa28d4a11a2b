//! Host-side preparation of a validated state_dict: batch norm folded into the conv weights and biases
//! (eps 1e-5), the running-statistics part of CCVNorm folded into the conv before it (eps 2e-5), and the
//! CCVNorm tables packed in kernel order.

use super::topology::LAYERS;
use super::weights::{ModelSpec, StateDict};
use crate::kernels::ccvnorm::{pack_tables, Mode};

/// A conv's weights (PyTorch layout) and bias after folding.
#[derive(Clone, Debug)]
pub struct Folded {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// Everything the device model needs, on the host.
pub struct HostModel {
    pub spec: ModelSpec,
    pub conv1: Folded,
    /// (conv1 + bn1, conv2 + bn2) of each residual block.
    pub blocks: Vec<(Folded, Folded)>,
    pub conv2: Folded,
    /// The 3D layers in [`LAYERS`] order.
    pub l3d: Vec<Folded>,
    /// Packed CCVNorm tables of the conditional layers, by layer number.
    pub ccv: Vec<(u32, Vec<f32>)>,
}

pub const BN_EPS: f64 = 1e-5;
pub const CCV_EPS: f64 = 2e-5;

/// Scales output channel `o` by `s[o]` and maps the bias to `(b - mean) s + beta`.
/// `out_axis_stride`: elements per output channel block; `deconv`: weights are `[in][out][...]`.
fn fold(w: &[f32], b: &[f32], scale: &[f64], shift: &[f64], cout: usize, deconv: bool) -> Folded {
    let per = w.len() / cout;
    let mut weight = w.to_vec();
    if deconv {
        let taps = 27;
        let cin = w.len() / (cout * taps);
        for i in 0..cin {
            for (o, &s) in scale.iter().enumerate().take(cout) {
                for t in 0..taps {
                    let k = (i * cout + o) * taps + t;
                    weight[k] = (w[k] as f64 * s) as f32;
                }
            }
        }
    } else {
        for (o, &s) in scale.iter().enumerate().take(cout) {
            for k in o * per..(o + 1) * per {
                weight[k] = (w[k] as f64 * s) as f32;
            }
        }
    }
    let bias = (0..cout)
        .map(|o| (b[o] as f64 * scale[o] + shift[o]) as f32)
        .collect();
    Folded { weight, bias }
}

fn bn_affine(sd: &StateDict, p: &str, eps: f64, affine: bool) -> (Vec<f64>, Vec<f64>) {
    let mean = sd.get(&format!("{p}.running_mean"));
    let var = sd.get(&format!("{p}.running_var"));
    let n = mean.len();
    let (gamma, beta): (Vec<f64>, Vec<f64>) = if affine {
        (
            sd.get(&format!("{p}.weight"))
                .iter()
                .map(|&v| v as f64)
                .collect(),
            sd.get(&format!("{p}.bias"))
                .iter()
                .map(|&v| v as f64)
                .collect(),
        )
    } else {
        (vec![1.0; n], vec![0.0; n])
    };
    let scale: Vec<f64> = (0..n)
        .map(|c| gamma[c] / (var[c] as f64 + eps).sqrt())
        .collect();
    let shift = (0..n)
        .map(|c| beta[c] - mean[c] as f64 * scale[c])
        .collect();
    (scale, shift)
}

impl HostModel {
    pub fn ccv_mode(&self) -> Option<Mode> {
        self.spec.variant.ccv_mode()
    }

    pub fn from_state_dict(sd: &StateDict) -> HostModel {
        let spec = sd.spec;
        let zeros = vec![0f32; spec.c3.max(spec.f).max(spec.c2).max(spec.c1)];
        let conv2d_bn = |w: &str, b: Option<&str>, bn: &str, cout: usize| {
            let (s, t) = bn_affine(sd, bn, BN_EPS, true);
            let bias = b.map(|b| sd.get(b)).unwrap_or(&zeros[..cout]);
            fold(sd.get(w), bias, &s, &t, cout, false)
        };
        let f = spec.f;
        let conv1 = conv2d_bn(
            "layer2d.conv1.0.weight",
            Some("layer2d.conv1.0.bias"),
            "layer2d.conv1.1",
            f,
        );
        let blocks = (0..8)
            .map(|i| {
                let p = format!("layer2d.block1.{i}");
                (
                    conv2d_bn(&format!("{p}.conv1.weight"), None, &format!("{p}.bn1"), f),
                    conv2d_bn(&format!("{p}.conv2.weight"), None, &format!("{p}.bn2"), f),
                )
            })
            .collect();
        let conv2 = Folded {
            weight: sd.get("layer2d.conv2.weight").to_vec(),
            bias: sd.get("layer2d.conv2.bias").to_vec(),
        };
        let mut l3d = Vec::new();
        let mut ccv = Vec::new();
        for y in &LAYERS {
            let l = y.l;
            let (_, co) = spec.io(l);
            let deconv = y.is_deconv();
            let p = format!("layer3d.l{l}");
            if !y.has_norm() {
                l3d.push(Folded {
                    weight: sd.get(&format!("{p}.weight")).to_vec(),
                    bias: sd.get(&format!("{p}.bias")).to_vec(),
                });
                continue;
            }
            match spec.variant.ccv_mode().filter(|_| y.ccv) {
                Some(mode) => {
                    let b = format!("{p}.bn_layer");
                    let (s, t) = bn_affine(sd, &b, CCV_EPS, false);
                    l3d.push(fold(
                        sd.get(&format!("{p}.conv3d.weight")),
                        sd.get(&format!("{p}.conv3d.bias")),
                        &s,
                        &t,
                        co,
                        deconv,
                    ));
                    let packed = pack_tables(mode, |n| sd.get(&format!("{b}.{n}")));
                    ccv.push((l, packed));
                }
                None => {
                    let (s, t) = bn_affine(sd, &format!("{p}.1"), BN_EPS, true);
                    l3d.push(fold(
                        sd.get(&format!("{p}.0.weight")),
                        sd.get(&format!("{p}.0.bias")),
                        &s,
                        &t,
                        co,
                        deconv,
                    ));
                }
            }
        }
        HostModel {
            spec,
            conv1,
            blocks,
            conv2,
            l3d,
            ccv,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights::Variant;
    use std::collections::HashMap;

    fn sd_with(p: &str, mean: f32, var: f32, w: f32, b: f32) -> StateDict {
        let spec = ModelSpec {
            variant: Variant::CategoricalHier,
            cin: 4,
            f: 1,
            c1: 1,
            c2: 1,
            c3: 1,
            maxdisp: 192,
        };
        let mut t = HashMap::new();
        t.insert(format!("{p}.running_mean"), vec![mean]);
        t.insert(format!("{p}.running_var"), vec![var]);
        t.insert(format!("{p}.weight"), vec![w]);
        t.insert(format!("{p}.bias"), vec![b]);
        StateDict { spec, tensors: t }
    }

    /// CCVNorm normalises with eps 2e-5 and no affine; batch norm with eps 1e-5 and its affine.
    #[test]
    fn epsilons_and_affine() {
        let sd = sd_with("x", 0.5, 1e-5, 3.0, 0.25);
        let (s, t) = bn_affine(&sd, "x", CCV_EPS, false);
        // var is the f32 nearest 1e-5, so compare relatively
        let want = 1.0 / (1e-5f32 as f64 + 2e-5).sqrt();
        assert!((s[0] / want - 1.0).abs() < 1e-12, "{} vs {want}", s[0]);
        assert!((t[0] + 0.5 * s[0]).abs() < 1e-9);
        let (s, t) = bn_affine(&sd, "x", BN_EPS, true);
        let want = 3.0 / (1e-5f32 as f64 + 1e-5).sqrt();
        assert!((s[0] / want - 1.0).abs() < 1e-12, "{} vs {want}", s[0]);
        assert!((t[0] - (0.25 - 0.5 * s[0])).abs() < 1e-6);
    }

    #[test]
    fn fold_scales_output_channels_in_both_layouts() {
        // conv [cout=2][cin=1][27]; deconv [cin=1][cout=2][27]
        let w: Vec<f32> = (0..54).map(|i| i as f32).collect();
        let f = fold(&w, &[1.0, 2.0], &[2.0, 3.0], &[0.5, -1.0], 2, false);
        assert_eq!((f.weight[0], f.weight[27]), (0.0, 81.0));
        assert_eq!(f.bias, vec![2.5, 5.0]);
        let f = fold(&w, &[1.0, 2.0], &[2.0, 3.0], &[0.5, -1.0], 2, true);
        assert_eq!((f.weight[1], f.weight[28]), (2.0, 84.0));
    }
}
