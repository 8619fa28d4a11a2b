{{ENABLE}}
// Soft-argmin over the disparity axis (spec §6): disparity = sum_d d * softmax_d(-cost_d), computed as an
// online (running max) softmax so the cost volume can arrive in slabs of slices d0 .. d0+nd. The state
// per pixel is (max of -cost, sum of exp, sum of d * exp); the last slab writes the disparity, cropped to
// the output size.
//
// The confidence comes from the same softmax in the same pass: its variance, accumulated as the first two
// moments about the running mode a (the first argmax of -cost so far), which keeps the f32 sums small.
// When a later level becomes the mode, the moments are re-centred on it exactly
// (s2' = s2 + h (2 s1 + h s), s1' = s1 + h s with h = a - a'). Like s and ws they are relative to the
// running max, so one rescale per slab keeps them consistent.

struct Params {
    h: u32, w: u32, d0: u32, nd: u32,        // padded size, first slice, slices in this slab
    first: u32, last: u32, in_off: u32, ho: u32, // first/last slab flags, cost window start, output rows
    wo: u32, total: u32, _p0: u32, _p1: u32,  // output cols, h*w
}

@group(0) @binding(0) var<uniform> p: Params;
// [D][1][h][w] f32 cost (l37 output), window from element in_off
@group(0) @binding(1) var<storage, read_write> cost: array<{{TI}}>;
// [h*w][6] f32 running state: max, sum, d-weighted sum, mode level, first and second moment about it
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
// [ho][wo] f32 disparity
@group(0) @binding(3) var<storage, read_write> outp: array<f32>;
// [ho][wo] f32 confidence in [0, 1]
@group(0) @binding(4) var<storage, read_write> conf: array<f32>;

// confidence(s, s1, s2): shaders/confidence.wgsl, appended to this file by the registry

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.total) { return; }
    let plane = p.h * p.w;
    var m = -3.4028235e38;
    var s = 0.0;
    var ws = 0.0;
    var a = 0.0;
    var s1 = 0.0;
    var s2 = 0.0;
    if (p.first == 0u) {
        m = state[gid * 6u];
        s = state[gid * 6u + 1u];
        ws = state[gid * 6u + 2u];
        a = state[gid * 6u + 3u];
        s1 = state[gid * 6u + 4u];
        s2 = state[gid * 6u + 5u];
    }
    // max of this slab first, then one rescale, then the sums: one exp per level
    var mm = m;
    for (var i = 0u; i < p.nd; i++) { mm = max(mm, -f32(cost[(p.d0 + i) * plane + gid - p.in_off])); }
    let scale = exp(m - mm);
    s = s * scale;
    ws = ws * scale;
    s1 = s1 * scale;
    s2 = s2 * scale;
    var best = m;
    for (var i = 0u; i < p.nd; i++) {
        let v = -f32(cost[(p.d0 + i) * plane + gid - p.in_off]);
        let e = exp(v - mm);
        let d = f32(p.d0 + i);
        if (v > best) {
            // a new mode: re-centre the moments on it (before this level is added)
            best = v;
            let h = a - d;
            s2 = s2 + h * (2.0 * s1 + h * s);
            s1 = s1 + h * s;
            a = d;
        }
        s += e;
        ws += f32(p.d0 + i) * e;
        let dd = d - a;
        s1 += dd * e;
        s2 += dd * dd * e;
    }
    if (p.last != 0u) {
        let y = gid / p.w;
        let x = gid % p.w;
        if (y < p.ho && x < p.wo) {
            outp[y * p.wo + x] = ws / s;
            conf[y * p.wo + x] = confidence(s, s1, s2);
        }
    } else {
        state[gid * 6u] = mm;
        state[gid * 6u + 1u] = s;
        state[gid * 6u + 2u] = ws;
        state[gid * 6u + 3u] = a;
        state[gid * 6u + 4u] = s1;
        state[gid * 6u + 5u] = s2;
    }
}
