// CCVNorm lookup-and-affine (spec §8), fused with the ReLU and the skip addition that follow it, in
// place on the conv output. The conv before it already applied (x - running_mean) / sqrt(var + 2e-5)
// (folded into its weights on the host), so this kernel computes relu(x * gamma + beta) (+ skip).
//
// MODE 0 categorical: gamma[c,d] = sum over set bins k of W[c*dc+d][k]; invalid cells read column dc-1.
// MODE 1 hierarchical: g[c] = sum over set bins of gtab[c][k]; gamma = phi_g[c,d]*g + psi_g[c,d];
//        beta likewise with h; invalid cells read inv_w[c,d], inv_b[c,d].
// MODE 2 continuous: gamma = gw[c*dc+d] * P + gb[c*dc+d] with P the max-pooled disparity; no invalid case.

override MODE: u32 = 1u;

struct Params {
    c: u32, dc: u32, h: u32, w: u32,       // channels, disparity levels (= bins), layer height, width
    z0: u32, nz: u32, flags: u32, nw: u32, // first slice of the dispatch, slices, bit0 ReLU bit1 skip, mask words
    x_off: u32, skip_off: u32, total: u32, _p0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// categorical/hier: [h][w][1 + nw] u32 (flags, multi-hot bits); continuous: [h][w] f32 bits
@group(0) @binding(1) var<storage, read_write> cond: array<u32>;
// MODE 0: weight [c*dc][dc+1] then bias [c*dc][dc+1]
// MODE 1: [8][c][dc]: phi_g, psi_g, phi_h, psi_h, gtab, htab, inv_w, inv_b
// MODE 2: [4][c*dc]: gamma_conv w, gamma_conv b, beta_conv w, beta_conv b
@group(0) @binding(2) var<storage, read> tab: array<f32>;
// [dc][c][h][w] f32, window from skip_off (read only when flags bit1)
@group(0) @binding(3) var<storage, read_write> skip: array<f32>;
// [dc][c][h][w] f32, window from x_off; overwritten with the result
@group(0) @binding(4) var<storage, read_write> x: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * 64u + lid;
    if (gid >= p.total) { return; }
    let plane = p.h * p.w;
    let cell = gid % plane;
    var r = gid / plane;
    let c = r % p.c;
    let d = p.z0 + r / p.c;
    let idx = (d * p.c + c) * plane + cell;
    let cd = c * p.dc + d;

    var gamma = 0.0;
    var beta = 0.0;
    if (MODE == 2u) {
        let pd = bitcast<f32>(cond[cell]);
        let n = p.c * p.dc;
        gamma = tab[cd] * pd + tab[n + cd];
        beta = tab[2u * n + cd] * pd + tab[3u * n + cd];
    } else {
        let base = cell * (1u + p.nw);
        let invalid = (cond[base] & 1u) != 0u;
        if (MODE == 0u) {
            let row = cd * (p.dc + 1u);
            let bofs = p.c * p.dc * (p.dc + 1u);
            if (invalid) {
                gamma = tab[row + p.dc - 1u];
                beta = tab[bofs + row + p.dc - 1u];
            } else {
                for (var wi = 0u; wi < p.nw; wi++) {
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
            let n = p.c * p.dc;
            if (invalid) {
                gamma = tab[6u * n + cd];
                beta = tab[7u * n + cd];
            } else {
                var g = 0.0;
                var hh = 0.0;
                for (var wi = 0u; wi < p.nw; wi++) {
                    var bits = cond[base + 1u + wi];
                    while (bits != 0u) {
                        let k = wi * 32u + countTrailingZeros(bits);
                        bits &= bits - 1u;
                        g += tab[4u * n + c * p.dc + k];
                        hh += tab[5u * n + c * p.dc + k];
                    }
                }
                gamma = tab[cd] * g + tab[n + cd];
                beta = tab[2u * n + cd] * hh + tab[3u * n + cd];
            }
        }
    }
    var v = x[idx - p.x_off] * gamma + beta;
    if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
    if ((p.flags & 2u) != 0u) { v += skip[idx - p.skip_off]; }
    x[idx - p.x_off] = v;
}
