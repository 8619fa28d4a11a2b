{{ENABLE}}
// Soft-argmin over the disparity axis (spec §6): disparity = sum_d d * softmax_d(-cost_d), computed as an
// online (running max) softmax so the cost volume can arrive in slabs of slices d0 .. d0+nd. The state
// per pixel is (max of -cost, sum of exp, sum of d * exp); the last slab writes the disparity, cropped to
// the output size.

struct Params {
    h: u32, w: u32, d0: u32, nd: u32,        // padded size, first slice, slices in this slab
    first: u32, last: u32, in_off: u32, ho: u32, // first/last slab flags, cost window start, output rows
    wo: u32, total: u32, _p0: u32, _p1: u32,  // output cols, h*w
}

@group(0) @binding(0) var<uniform> p: Params;
// [D][1][h][w] f32 cost (l37 output), window from element in_off
@group(0) @binding(1) var<storage, read_write> cost: array<{{TI}}>;
// [h*w][3] f32 running state
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
// [ho][wo] f32 disparity
@group(0) @binding(3) var<storage, read_write> outp: array<f32>;

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.total) { return; }
    let plane = p.h * p.w;
    var m = -3.4028235e38;
    var s = 0.0;
    var ws = 0.0;
    if (p.first == 0u) {
        m = state[gid * 3u];
        s = state[gid * 3u + 1u];
        ws = state[gid * 3u + 2u];
    }
    // max of this slab first, then one rescale, then the sums: one exp per level
    var mm = m;
    for (var i = 0u; i < p.nd; i++) { mm = max(mm, -f32(cost[(p.d0 + i) * plane + gid - p.in_off])); }
    let scale = exp(m - mm);
    s = s * scale;
    ws = ws * scale;
    for (var i = 0u; i < p.nd; i++) {
        let e = exp(-f32(cost[(p.d0 + i) * plane + gid - p.in_off]) - mm);
        s += e;
        ws += f32(p.d0 + i) * e;
    }
    if (p.last != 0u) {
        let y = gid / p.w;
        let x = gid % p.w;
        if (y < p.ho && x < p.wo) { outp[y * p.wo + x] = ws / s; }
    } else {
        state[gid * 3u] = mm;
        state[gid * 3u + 1u] = s;
        state[gid * 3u + 2u] = ws;
    }
}
