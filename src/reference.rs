//! Plain CPU references of every kernel: simple loops, f64 accumulation, the same tensor layouts as the
//! device (3D tensors D-major `[D][C][H][W]`, 2D tensors `[N][C][H][W]`). They are written the obvious
//! way and differently from the kernels where that helps (scatter-form transposed conv, an explicit cost
//! volume, a literal cascaded max-pool), so a test compares two independent routes.

/// Conv2d, PyTorch cross-correlation with zero padding. `w` is `[cout][cin][k][k]`.
#[allow(clippy::too_many_arguments)]
pub fn conv2d(
    x: &[f32],
    n: usize,
    cin: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    b: &[f32],
    cout: usize,
    k: usize,
    stride: usize,
    pad: usize,
) -> (Vec<f32>, usize, usize) {
    let ho = (h + 2 * pad - k) / stride + 1;
    let wo = (w + 2 * pad - k) / stride + 1;
    let mut out = vec![0f32; n * cout * ho * wo];
    for bi in 0..n {
        for o in 0..cout {
            for y in 0..ho {
                for xx in 0..wo {
                    let mut acc = b[o] as f64;
                    for i in 0..cin {
                        for kh in 0..k {
                            for kw in 0..k {
                                let yi = (y * stride + kh) as isize - pad as isize;
                                let xi = (xx * stride + kw) as isize - pad as isize;
                                if yi < 0 || xi < 0 || yi >= h as isize || xi >= w as isize {
                                    continue;
                                }
                                acc += wt[((o * cin + i) * k + kh) * k + kw] as f64
                                    * x[((bi * cin + i) * h + yi as usize) * w + xi as usize]
                                        as f64;
                            }
                        }
                    }
                    out[((bi * cout + o) * ho + y) * wo + xx] = acc as f32;
                }
            }
        }
    }
    (out, ho, wo)
}

/// Conv3d 3x3x3 pad 1 on a D-major tensor. `w` is `[cout][cin][3][3][3]`. Returns (out, d, h, w).
#[allow(clippy::too_many_arguments)]
pub fn conv3d(
    x: &[f32],
    cin: usize,
    d: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    b: &[f32],
    cout: usize,
    stride: usize,
) -> (Vec<f32>, usize, usize, usize) {
    let f = |n: usize| (n - 1) / stride + 1;
    let (dz, hy, wx) = (f(d), f(h), f(w));
    let mut out = vec![0f32; dz * cout * hy * wx];
    for z in 0..dz {
        for o in 0..cout {
            for y in 0..hy {
                for xx in 0..wx {
                    let mut acc = b[o] as f64;
                    for i in 0..cin {
                        for kd in 0..3 {
                            let zi = (z * stride + kd) as isize - 1;
                            if zi < 0 || zi >= d as isize {
                                continue;
                            }
                            for kh in 0..3 {
                                let yi = (y * stride + kh) as isize - 1;
                                if yi < 0 || yi >= h as isize {
                                    continue;
                                }
                                for kw in 0..3 {
                                    let xi = (xx * stride + kw) as isize - 1;
                                    if xi < 0 || xi >= w as isize {
                                        continue;
                                    }
                                    let v = x[((zi as usize * cin + i) * h + yi as usize) * w
                                        + xi as usize];
                                    acc += wt[(o * cin + i) * 27 + kd * 9 + kh * 3 + kw] as f64
                                        * v as f64;
                                }
                            }
                        }
                    }
                    out[((z * cout + o) * hy + y) * wx + xx] = acc as f32;
                }
            }
        }
    }
    (out, dz, hy, wx)
}

/// ConvTranspose3d k3 s2 p1 output_padding 1, in scatter form. `w` is `[cin][cout][3][3][3]`.
#[allow(clippy::too_many_arguments)]
pub fn deconv3d(
    x: &[f32],
    cin: usize,
    d: usize,
    h: usize,
    w: usize,
    wt: &[f32],
    b: &[f32],
    cout: usize,
) -> Vec<f32> {
    let (dz, hy, wx) = (2 * d, 2 * h, 2 * w);
    let mut acc = vec![0f64; dz * cout * hy * wx];
    for z in 0..dz {
        for o in 0..cout {
            for y in 0..hy {
                for xx in 0..wx {
                    acc[((z * cout + o) * hy + y) * wx + xx] = b[o] as f64;
                }
            }
        }
    }
    for zi in 0..d {
        for i in 0..cin {
            for yi in 0..h {
                for xi in 0..w {
                    let v = x[((zi * cin + i) * h + yi) * w + xi] as f64;
                    for kd in 0..3 {
                        let z = (2 * zi + kd) as isize - 1;
                        if z < 0 || z >= dz as isize {
                            continue;
                        }
                        for kh in 0..3 {
                            let y = (2 * yi + kh) as isize - 1;
                            if y < 0 || y >= hy as isize {
                                continue;
                            }
                            for kw in 0..3 {
                                let xx = (2 * xi + kw) as isize - 1;
                                if xx < 0 || xx >= wx as isize {
                                    continue;
                                }
                                for o in 0..cout {
                                    acc[((z as usize * cout + o) * hy + y as usize) * wx
                                        + xx as usize] +=
                                        wt[(i * cout + o) * 27 + kd * 9 + kh * 3 + kw] as f64 * v;
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    acc.into_iter().map(|v| v as f32).collect()
}

/// The cost volume of spec §4 from features `[2][f][h][w]` (left then right): `[d][2f][h][w]`.
pub fn cost_volume(feat: &[f32], f: usize, d: usize, h: usize, w: usize) -> Vec<f32> {
    let mut v = vec![0f32; d * 2 * f * h * w];
    for di in 0..d {
        for c in 0..f {
            for y in 0..h {
                for x in 0..w {
                    v[((di * 2 * f + c) * h + y) * w + x] = feat[(c * h + y) * w + x];
                    if x >= di {
                        v[((di * 2 * f + f + c) * h + y) * w + x] =
                            feat[((f + c) * h + y) * w + x - di];
                    }
                }
            }
        }
    }
    v
}

/// One conditioning cell of the categorical map: invalid flag and the set bins.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cell {
    pub invalid: bool,
    pub bins: Vec<bool>,
}

/// The authors' route, literally: a full-resolution one-hot volume over `nlevel` bins (−1 everywhere
/// for invalid pixels), max-pooled 2x2x2 (bins pooled with space) `levels` times. Returns the map
/// after the last pooling: cells in row-major order.
pub fn lidar_categorical(
    sd: &[f32],
    h: usize,
    w: usize,
    nlevel: usize,
    levels: u32,
) -> (Vec<Cell>, usize, usize) {
    let (mut hh, mut ww, mut nb) = (h, w, nlevel);
    let mut vol = vec![0f32; nb * h * w];
    for y in 0..h {
        for x in 0..w {
            let s = sd[y * w + x];
            for k in 0..nb {
                let kf = k as f32;
                vol[(k * h + y) * w + x] = if s.is_nan() || s <= 0.0 {
                    -1.0
                } else if 2.0 * kf - 1.0 < s && s < 2.0 * kf + 1.0 {
                    1.0
                } else {
                    0.0
                };
            }
        }
    }
    for _ in 0..levels {
        let (h2, w2, n2) = (hh / 2, ww / 2, nb / 2);
        let mut v2 = vec![f32::NEG_INFINITY; n2 * h2 * w2];
        for k in 0..n2 {
            for y in 0..h2 {
                for x in 0..w2 {
                    let mut m = f32::NEG_INFINITY;
                    for (dk, dy, dx) in (0..8).map(|i| (i >> 2, (i >> 1) & 1, i & 1)) {
                        m = m.max(vol[((2 * k + dk) * hh + 2 * y + dy) * ww + 2 * x + dx]);
                    }
                    v2[(k * h2 + y) * w2 + x] = m;
                }
            }
        }
        vol = v2;
        hh = h2;
        ww = w2;
        nb = n2;
    }
    let cells = (0..hh * ww)
        .map(|c| Cell {
            invalid: vol[c] == -1.0,
            bins: (0..nb).map(|k| vol[k * hh * ww + c] == 1.0).collect(),
        })
        .collect();
    (cells, hh, ww)
}

/// The continuous condition: `levels` cascaded 2x2 max-pools of the raw disparity.
pub fn lidar_continuous(sd: &[f32], h: usize, w: usize, levels: u32) -> Vec<f32> {
    let (mut hh, mut ww, mut v) = (h, w, sd.to_vec());
    for _ in 0..levels {
        let (h2, w2) = (hh / 2, ww / 2);
        let mut v2 = vec![0f32; h2 * w2];
        for y in 0..h2 {
            for x in 0..w2 {
                let a = v[2 * y * ww + 2 * x].max(v[2 * y * ww + 2 * x + 1]);
                let b = v[(2 * y + 1) * ww + 2 * x].max(v[(2 * y + 1) * ww + 2 * x + 1]);
                v2[y * w2 + x] = a.max(b);
            }
        }
        v = v2;
        hh = h2;
        ww = w2;
    }
    v
}

/// CCVNorm tables of one layer in their state_dict shapes (flattened, batch dim dropped).
pub enum CcvTables<'a> {
    /// weight, bias: [c*dc][dc+1]
    Categorical { weight: &'a [f32], bias: &'a [f32] },
    /// each [c][dc]
    Hierarchical {
        phi_g: &'a [f32],
        psi_g: &'a [f32],
        phi_h: &'a [f32],
        psi_h: &'a [f32],
        gtab: &'a [f32],
        htab: &'a [f32],
        inv_w: &'a [f32],
        inv_b: &'a [f32],
    },
    /// each [c*dc]
    Continuous {
        gw: &'a [f32],
        gb: &'a [f32],
        bw: &'a [f32],
        bb: &'a [f32],
    },
}

/// The condition of one layer: categorical cells or continuous pooled values, `h*w` cells.
pub enum Condition<'a> {
    Categorical(&'a [Cell]),
    Continuous(&'a [f32]),
}

/// relu?(x * gamma + beta) (+ skip) on `[dc][c][h][w]`, gamma/beta per spec §8.
#[allow(clippy::too_many_arguments)]
pub fn ccvnorm(
    x: &[f32],
    c: usize,
    dc: usize,
    h: usize,
    w: usize,
    t: &CcvTables,
    cond: &Condition,
    skip: Option<&[f32]>,
    relu: bool,
) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    for d in 0..dc {
        for ch in 0..c {
            for cell in 0..h * w {
                let cd = ch * dc + d;
                let (g, b): (f64, f64) = match (t, cond) {
                    (CcvTables::Categorical { weight, bias }, Condition::Categorical(cells)) => {
                        let cl = &cells[cell];
                        let row = cd * (dc + 1);
                        if cl.invalid {
                            (weight[row + dc - 1] as f64, bias[row + dc - 1] as f64)
                        } else {
                            let mut s = (0f64, 0f64);
                            for (k, &on) in cl.bins.iter().enumerate().take(dc) {
                                if on {
                                    s.0 += weight[row + k] as f64;
                                    s.1 += bias[row + k] as f64;
                                }
                            }
                            s
                        }
                    }
                    (
                        CcvTables::Hierarchical {
                            phi_g,
                            psi_g,
                            phi_h,
                            psi_h,
                            gtab,
                            htab,
                            inv_w,
                            inv_b,
                        },
                        Condition::Categorical(cells),
                    ) => {
                        let cl = &cells[cell];
                        if cl.invalid {
                            (inv_w[cd] as f64, inv_b[cd] as f64)
                        } else {
                            let (mut gg, mut hh) = (0f64, 0f64);
                            for (k, &on) in cl.bins.iter().enumerate().take(dc) {
                                if on {
                                    gg += gtab[ch * dc + k] as f64;
                                    hh += htab[ch * dc + k] as f64;
                                }
                            }
                            (
                                phi_g[cd] as f64 * gg + psi_g[cd] as f64,
                                phi_h[cd] as f64 * hh + psi_h[cd] as f64,
                            )
                        }
                    }
                    (CcvTables::Continuous { gw, gb, bw, bb }, Condition::Continuous(pv)) => {
                        let pd = pv[cell] as f64;
                        (
                            gw[cd] as f64 * pd + gb[cd] as f64,
                            bw[cd] as f64 * pd + bb[cd] as f64,
                        )
                    }
                    _ => panic!("table and condition kinds differ"),
                };
                let i = (d * c + ch) * h * w + cell;
                let mut v = x[i] as f64 * g + b;
                if relu {
                    v = v.max(0.0);
                }
                if let Some(s) = skip {
                    v += s[i] as f64;
                }
                out[i] = v as f32;
            }
        }
    }
    out
}

/// The error function in f64: its Taylor series below 3, the continued fraction of erfc above.
pub fn erf(x: f64) -> f64 {
    if x < 0.0 {
        return -erf(-x);
    }
    if x < 3.0 {
        // 2/sqrt(pi) * sum_n (-1)^n x^(2n+1) / (n! (2n+1))
        let (mut term, mut sum) = (x, x);
        for n in 1..200 {
            term *= -x * x / n as f64;
            let t = term / (2 * n + 1) as f64;
            sum += t;
            if t.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        // erfc(x) = exp(-x^2)/sqrt(pi) / (x + (1/2)/(x + 1/(x + (3/2)/(x + ...))))
        let mut k = x;
        for n in (1..=80).rev() {
            k = x + (n as f64 / 2.0) / k;
        }
        1.0 - (-x * x).exp() / (std::f64::consts::PI.sqrt() * k)
    }
}

/// Confidence of the soft-argmin of `[d][h][w]` costs, cropped to `ho x wo`: with sigma the standard
/// deviation of softmax(-cost) over the levels, `erf(radius / (sigma sqrt 2))` (sigma floored at 1e-4).
pub fn soft_argmin_confidence(
    cost: &[f32],
    d: usize,
    h: usize,
    w: usize,
    ho: usize,
    wo: usize,
    radius: usize,
) -> Vec<f32> {
    let mut out = vec![0f32; ho * wo];
    for y in 0..ho {
        for x in 0..wo {
            let c = |k: usize| -(cost[(k * h + y) * w + x] as f64);
            let m = (0..d).map(c).fold(f64::NEG_INFINITY, f64::max);
            let p: Vec<f64> = (0..d).map(|k| (c(k) - m).exp()).collect();
            let s: f64 = p.iter().sum();
            let mean = p.iter().enumerate().map(|(k, v)| k as f64 * v).sum::<f64>() / s;
            let var = p
                .iter()
                .enumerate()
                .map(|(k, v)| (k as f64 - mean).powi(2) * v)
                .sum::<f64>()
                / s;
            let sigma = var.sqrt().max(1e-4);
            out[y * wo + x] = erf(radius as f64 / (sigma * std::f64::consts::SQRT_2)) as f32;
        }
    }
    out
}

/// Soft-argmin of `[d][h][w]` costs: sum_d d * softmax(-cost), cropped to `ho x wo`.
pub fn soft_argmin(cost: &[f32], d: usize, h: usize, w: usize, ho: usize, wo: usize) -> Vec<f32> {
    let mut out = vec![0f32; ho * wo];
    for y in 0..ho {
        for x in 0..wo {
            let c = |k: usize| -(cost[(k * h + y) * w + x] as f64);
            let m = (0..d).map(c).fold(f64::NEG_INFINITY, f64::max);
            let (mut s, mut ws) = (0f64, 0f64);
            for k in 0..d {
                let e = (c(k) - m).exp();
                s += e;
                ws += k as f64 * e;
            }
            out[y * wo + x] = (ws / s) as f32;
        }
    }
    out
}
