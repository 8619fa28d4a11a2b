{{ENABLE}}
// Factored cost-volume conv, step 2 of 2: every output element of l19 / l21 from the maps of
// cost_prep.wgsl, then bias, CCVNorm (l21 of the LiDAR variants) and ReLU.
//
//   out[d][o][y][x] = bias[o] + sum over kd with 0 <= S*d + kd-1 < D of
//       A_kd[o][y][x] + B_kd[o][y][x-d+2] - (S*x + 1 >= W ? Bp_kd[o][y][x-d+2] : 0)
// where the B terms are zero for x - d < -2 (their taps all fall where the right view is shifted out).
//
// One invocation per output (o, y, x), looping over the slices z0 .. z0+nz of the dispatch: the left
// maps are loaded once, each slice then reads one right-view value per tap row.

struct Params {
    cout: u32, dsrc: u32, win: u32, hout: u32,  // output channels, cost-volume levels D, its width W, output height
    wout: u32, wm: u32, z0: u32, nz: u32,       // output width, map width, first slice, slices
    stride: u32, flags: u32, out_off: u32, total: u32, // flags: bit0 ReLU; total = cout * hout * wout
    m0_off: u32, m1_off: u32, m2_off: u32, nw: u32, // nw: CCVNorm mask words
}

@group(0) @binding(0) var<uniform> p: Params;
// [3 sub][cout][hout][wm] f32 for kd = 0, 1, 2, windows from m*_off
@group(0) @binding(1) var<storage, read_write> m0: array<f32>;
@group(0) @binding(2) var<storage, read_write> m1: array<f32>;
@group(0) @binding(3) var<storage, read_write> m2: array<f32>;
// [cout padded] f32
@group(0) @binding(4) var<storage, read> bias: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from element out_off
@group(0) @binding(5) var<storage, read_write> outp: array<{{TO}}>;
// CCVNorm epilogue (bindings 6, 7) or the identity
{{CCV}}

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.total) { return; }
    let x = gid % p.wout;
    var r = gid / p.wout;
    let y = r % p.hout;
    let o = r / p.hout;

    let sub = p.cout * p.hout * p.wm;
    let row = (o * p.hout + y) * p.wm;
    let a0 = m0[row + x - p.m0_off];
    let a1 = m1[row + x - p.m1_off];
    let a2 = m2[row + x - p.m2_off];
    let border = p.stride * x + 1u >= p.win;
    let b = bias[o];
    let relu = (p.flags & 1u) != 0u;
    let ib = sub + row;
    let cell = y * p.wout + x;
    let dout = (p.dsrc + p.stride - 1u) / p.stride;
    let q = ccv_q(o, cell, p.cout, p.nw); // the hoistable part of a fused CCVNorm
    let npos = p.hout * p.wout;
    var io = (p.z0 * p.cout + o) * npos + y * p.wout + x - p.out_off;
    let dstep = p.total; // one output slice
    for (var z = 0u; z < p.nz; z++) {
        let d = p.z0 + z;
        let s0 = i32(p.stride * d) - 1; // level of tap row kd = 0
        let k = i32(x) - i32(d) + 2;    // right-view map column
        let j = u32(max(k, 0));
        var v = b;
        if (s0 >= 0) {
            v += a0;
            if (k >= 0) { v += m0[ib + j - p.m0_off]; if (border) { v -= m0[ib + sub + j - p.m0_off]; } }
        }
        v += a1;
        if (k >= 0) { v += m1[ib + j - p.m1_off]; if (border) { v -= m1[ib + sub + j - p.m1_off]; } }
        if (s0 + 2 < i32(p.dsrc)) {
            v += a2;
            if (k >= 0) { v += m2[ib + j - p.m2_off]; if (border) { v -= m2[ib + sub + j - p.m2_off]; } }
        }
        v = ccv_qx(v, q, o, d, cell, p.cout, dout, p.nw);
        if (relu) { v = max(v, 0.0); }
        outp[io] = to_out(v);
        io += dstep;
    }
}
