{{ENABLE}}
// Soft-argmin over the disparity axis (spec §6): disparity = sum_d d * softmax_d(-cost_d), computed as an
// online (running max) softmax so the cost volume can arrive in slabs of slices d0 .. d0+nd. The state
// per pixel is (max of -cost, sum of exp, sum of d * exp); the last slab writes the disparity, cropped to
// the output size.
//
// Confidence from the same softmax (no second read of the cost volume): the probability mass within ±2
// levels of the distribution's mode (its first argmax). The state also carries the mode level a, the
// window's running sum (levels a-2 ..= a+2 seen so far) and the exps of the last two levels, which
// enter the window when a later level becomes the mode. All sums are relative to the running max, like
// s and ws, so one rescale per slab keeps them consistent.

struct Params {
    h: u32, w: u32, d0: u32, nd: u32,        // padded size, first slice, slices in this slab
    first: u32, last: u32, in_off: u32, ho: u32, // first/last slab flags, cost window start, output rows
    wo: u32, total: u32, _p0: u32, _p1: u32,  // output cols, h*w
}

@group(0) @binding(0) var<uniform> p: Params;
// [D][1][h][w] f32 cost (l37 output), window from element in_off
@group(0) @binding(1) var<storage, read_write> cost: array<{{TI}}>;
// [h*w][7] f32 running state: max, sum, d-weighted sum, mode level, window sum, exp of levels d-1, d-2
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
// [ho][wo] f32 disparity
@group(0) @binding(3) var<storage, read_write> outp: array<f32>;
// [ho][wo] f32 confidence (softmax mass within ±2 levels of the mode)
@group(0) @binding(4) var<storage, read_write> conf: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * 64u + lid;
    if (gid >= p.total) { return; }
    let plane = p.h * p.w;
    var m = -3.4028235e38;
    var s = 0.0;
    var ws = 0.0;
    var a = 0.0;
    var wn = 0.0;
    var p1 = 0.0;
    var p2 = 0.0;
    if (p.first == 0u) {
        m = state[gid * 7u];
        s = state[gid * 7u + 1u];
        ws = state[gid * 7u + 2u];
        a = state[gid * 7u + 3u];
        wn = state[gid * 7u + 4u];
        p1 = state[gid * 7u + 5u];
        p2 = state[gid * 7u + 6u];
    }
    // max of this slab first, then one rescale, then the sums: one exp per level
    var mm = m;
    for (var i = 0u; i < p.nd; i++) { mm = max(mm, -f32(cost[(p.d0 + i) * plane + gid - p.in_off])); }
    let scale = exp(m - mm);
    s = s * scale;
    ws = ws * scale;
    wn = wn * scale;
    p1 = p1 * scale;
    p2 = p2 * scale;
    var best = m;
    for (var i = 0u; i < p.nd; i++) {
        let v = -f32(cost[(p.d0 + i) * plane + gid - p.in_off]);
        let e = exp(v - mm);
        s += e;
        ws += f32(p.d0 + i) * e;
        let d = f32(p.d0 + i);
        if (v > best) {
            best = v;
            a = d;
            wn = p2 + p1 + e;
        } else if (d <= a + 2.0) {
            wn += e;
        }
        p2 = p1;
        p1 = e;
    }
    if (p.last != 0u) {
        let y = gid / p.w;
        let x = gid % p.w;
        if (y < p.ho && x < p.wo) {
            outp[y * p.wo + x] = ws / s;
            conf[y * p.wo + x] = wn / s;
        }
    } else {
        state[gid * 7u] = mm;
        state[gid * 7u + 1u] = s;
        state[gid * 7u + 2u] = ws;
        state[gid * 7u + 3u] = a;
        state[gid * 7u + 4u] = wn;
        state[gid * 7u + 5u] = p1;
        state[gid * 7u + 6u] = p2;
    }
}
