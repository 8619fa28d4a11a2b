// Conv3d, kernel 3x3x3, stride 1 or 2, zero padding 1, gather form (spec §5.3), with bias and a fused
// epilogue (ReLU, then skip add). Register-blocked: each invocation computes 4*OCB4 output channels
// at one voxel. Grid: x = chunks of 64 positions of the (y, x) plane, y = output slice in the dispatch,
// z = output-channel block, so every weight address is uniform over the workgroup (a broadcast load,
// not a gather, on SIMD CPUs such as lavapipe). With COST = 1 the input is the feature pair and the cost volume of spec §4 is gathered
// on the fly, so the 64-channel volume is never stored.
//
// Tensors are D-major: [D][C][H][W] f32. A dispatch covers output slices z0 .. z0+nz; every binding may
// be a window of its tensor that starts at element *_off.

override COST: u32 = 0u;
const OCB4: u32 = {{OCB4}}u;

struct Params {
    cin: u32, cout: u32, din: u32, hin: u32,
    win: u32, dout: u32, hout: u32, wout: u32,
    stride: u32, z0: u32, nz: u32, flags: u32,     // flags: bit0 ReLU, bit1 skip add
    in_off: u32, out_off: u32, skip_off: u32, feat: u32, // feat: channels per view (COST only)
    total: u32, cout4: u32, _p0: u32, _p1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// [Din][Cin][Hin][Win] f32, window from element in_off; COST: features [2][feat][Hin][Win], left then right
@group(0) @binding(1) var<storage, read> inp: array<f32>;
// [Cin][27][cout4] vec4<f32>: packed weights, output channels padded to 4*OCB4
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;
// [cout padded] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from element skip_off (read only when flags bit1)
@group(0) @binding(4) var<storage, read> skip: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from element out_off
@group(0) @binding(5) var<storage, read_write> outp: array<f32>;

fn load(ci: u32, zi: i32, yi: i32, xi: i32) -> f32 {
    if (xi < 0 || u32(xi) >= p.win) { return 0.0; }
    if (COST == 1u) {
        // value(c, d, y, x) = fL[c, y, x] for c < feat; fR[c - feat, y, x - d] for x >= d; else 0
        var xs = xi;
        if (ci >= p.feat) { xs = xi - zi; }
        if (xs < 0) { return 0.0; }
        return inp[(ci * p.hin + u32(yi)) * p.win + u32(xs)];
    }
    return inp[((u32(zi) * p.cin + ci) * p.hin + u32(yi)) * p.win + u32(xi) - p.in_off];
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let pos = wid.x * 64u + lid;
    if (pos >= p.hout * p.wout) { return; }
    let x = pos % p.wout;
    let y = pos / p.wout;
    let z = p.z0 + wid.y;
    let ob = wid.z;

    //@unroll {{OCB4}}
    var acc$ = vec4<f32>(0.0);
    let s = i32(p.stride);
    for (var ci = 0u; ci < p.cin; ci++) {
        for (var kd = 0; kd < 3; kd++) {
            let zi = i32(z) * s + kd - 1;
            if (zi < 0 || u32(zi) >= p.din) { continue; }
            for (var kh = 0; kh < 3; kh++) {
                let yi = i32(y) * s + kh - 1;
                if (yi < 0 || u32(yi) >= p.hin) { continue; }
                let tap = ci * 27u + u32(kd * 9 + kh * 3);
                for (var kw = 0; kw < 3; kw++) {
                    let v = load(ci, zi, yi, i32(x) * s + kw - 1);
                    let wb = (tap + u32(kw)) * p.cout4 + ob * OCB4;
                    //@unroll {{OCB4}}
                    acc$ += wt[wb + $u] * v;
                }
            }
        }
    }
    let plane = p.hout * p.wout;
    let obase = (z * p.cout) * plane + y * p.wout + x;
    var accs: array<vec4<f32>, OCB4>;
    //@unroll {{OCB4}}
    accs[$] = acc$;
    for (var j = 0u; j < OCB4; j++) {
        for (var e = 0u; e < 4u; e++) {
            let o = (ob * OCB4 + j) * 4u + e;
            if (o >= p.cout) { break; }
            var v = accs[j][e] + bias[o];
            if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
            let idx = obase + o * plane;
            if ((p.flags & 2u) != 0u) { v += skip[idx - p.skip_off]; }
            outp[idx - p.out_off] = v;
        }
    }
}
