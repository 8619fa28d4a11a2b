// CCVNorm lookup-and-affine (spec §8) as an epilogue function, pasted by the host into ccvnorm.wgsl and
// into the conv kernels that fuse it ({{CCV}} there). The conv before it already applied
// (x - running_mean) / sqrt(var + 2e-5) (folded into its weights on the host), so ccv() returns
// x * gamma + beta for channel c (of nc), disparity level d (of dc = the number of bins), cell `cell`.
//
// MODE 0 categorical: gamma[c,d] = sum over set bins k of W[c*dc+d][k]; invalid cells read column dc-1.
// MODE 1 hierarchical: g[c] = sum over set bins of gtab[c][k]; gamma = phi_g[c,d]*g + psi_g[c,d];
//        beta likewise with h; invalid cells read inv_w[c,d], inv_b[c,d].
// MODE 2 continuous: gamma = gw[c*dc+d] * P + gb[c*dc+d] with P the max-pooled disparity; no invalid case.

const MODE: u32 = {{CCVMODE}}u;

// categorical/hier: [h][w][1 + nw] u32 (flags, multi-hot bits); continuous: [h][w] f32 bits
@group(0) @binding({{CCVB0}}) var<storage, read_write> cond: array<u32>;
// MODE 0: weight [c*dc][dc+1] then bias [c*dc][dc+1]
// MODE 1: [8][c][dc]: phi_g, psi_g, phi_h, psi_h, gtab, htab, inv_w, inv_b
// MODE 2: [4][c*dc]: gamma_conv w, gamma_conv b, beta_conv w, beta_conv b
@group(0) @binding({{CCVB1}}) var<storage, read> tab: array<f32>;

fn ccv(x: f32, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 {
    let cd = c * dc + d;
    var gamma = 0.0;
    var beta = 0.0;
    if (MODE == 2u) {
        let pd = bitcast<f32>(cond[cell]);
        let n = nc * dc;
        gamma = tab[cd] * pd + tab[n + cd];
        beta = tab[2u * n + cd] * pd + tab[3u * n + cd];
    } else {
        let base = cell * (1u + nw);
        let invalid = (cond[base] & 1u) != 0u;
        if (MODE == 0u) {
            let row = cd * (dc + 1u);
            let bofs = nc * dc * (dc + 1u);
            if (invalid) {
                gamma = tab[row + dc - 1u];
                beta = tab[bofs + row + dc - 1u];
            } else {
                for (var wi = 0u; wi < nw; wi++) {
                    var bits = cond[base + 1u + wi];
                    while (bits != 0u) {
                        let k = wi * 32u + countTrailingZeros(bits);
                        bits &= bits - 1u;
                        gamma += tab[row + k];
                        beta += tab[bofs + row + k];
                    }
                }
            }
        } else {
            let n = nc * dc;
            if (invalid) {
                gamma = tab[6u * n + cd];
                beta = tab[7u * n + cd];
            } else {
                var g = 0.0;
                var hh = 0.0;
                for (var wi = 0u; wi < nw; wi++) {
                    var bits = cond[base + 1u + wi];
                    while (bits != 0u) {
                        let k = wi * 32u + countTrailingZeros(bits);
                        bits &= bits - 1u;
                        g += tab[4u * n + c * dc + k];
                        hh += tab[5u * n + c * dc + k];
                    }
                }
                gamma = tab[cd] * g + tab[n + cd];
                beta = tab[2u * n + cd] * hh + tab[3u * n + cd];
            }
        }
    }
    return x * gamma + beta;
}

// The split forms of ccv() that ccv_hier_epilogue.wgsl uses to hoist its per-cell (ccv_q) and its
// per-(channel, level) loads (ccv_t); here nothing is hoisted.
fn ccv_q(c: u32, cell: u32, nc: u32, nw: u32) -> vec4<f32> {
    return vec4<f32>(0.0);
}

fn ccv_qx(x: f32, q: vec4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 {
    return ccv(x, c, d, cell, nc, dc, nw);
}

fn ccv_t(c: u32, d: u32, dc: u32) -> mat2x4<f32> {
    return mat2x4<f32>();
}

fn ccv_tx(x: f32, t: mat2x4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 {
    return ccv(x, c, d, cell, nc, dc, nw);
}
