// Conv3d, kernel 3x3x3, stride 1 or 2, zero padding 1, gather form (spec §5.3), with bias and a fused
// epilogue (ReLU, then skip add). Register-blocked: each invocation computes 4*OCB4 output channels
// at one voxel. With COST = 1 the input is the feature pair and the cost volume of spec §4 is gathered
// on the fly, so the 64-channel volume is never stored.
//
// Grid: x = chunks of 64 positions of the output (y, x) plane, y = output slice of the dispatch,
// z = output-channel block. Control flow depends only on the workgroup (per-lane conditions are
// selects on clamped addresses), so weight loads stay uniform: one broadcast load per workgroup
// instead of a gather on SIMD CPUs such as lavapipe.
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

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let npos = p.hout * p.wout;
    let pos = wid.x * 64u + lid;
    let live = pos < npos;
    let q = min(pos, npos - 1u);
    let x = q % p.wout;
    let y = q / p.wout;
    let z = p.z0 + wid.y;
    let ob = wid.z;
    let s = i32(p.stride);
    let plane = p.hin * p.win;

    //@unroll {{OCB4}}
    var acc$ = vec4<f32>(0.0);
    for (var kd = 0; kd < 3; kd++) {
        let zi = i32(z) * s + kd - 1;
        if (zi < 0 || zi >= i32(p.din)) { continue; } // uniform: z is the workgroup's slice
        for (var kh = 0; kh < 3; kh++) {
            let yi = i32(y) * s + kh - 1;
            let vy = yi >= 0 && yi < i32(p.hin);
            let yc = u32(clamp(yi, 0, i32(p.hin) - 1));
            for (var kw = 0; kw < 3; kw++) {
                let xi = i32(x) * s + kw - 1;
                var ok = vy && xi >= 0 && xi < i32(p.win);
                var ibase: u32;
                var rbase: u32; // COST: the right view's address, shifted by the disparity zi
                var okr = ok;
                if (COST == 1u) {
                    ibase = yc * p.win + u32(clamp(xi, 0, i32(p.win) - 1));
                    let xs = xi - zi;
                    okr = ok && xs >= 0;
                    rbase = p.feat * plane + yc * p.win + u32(clamp(xs, 0, i32(p.win) - 1));
                } else {
                    ibase = u32(zi) * p.cin * plane + yc * p.win + u32(clamp(xi, 0, i32(p.win) - 1)) - p.in_off;
                }
                let tap = u32(kd * 9 + kh * 3 + kw);
                var wb = tap * p.cout4 + ob * OCB4;
                let wstep = 27u * p.cout4;
                for (var ci = 0u; ci < p.cin; ci++) {
                    var v: f32;
                    if (COST == 1u && ci >= p.feat) {
                        v = select(0.0, inp[rbase + (ci - p.feat) * plane], okr);
                    } else {
                        v = select(0.0, inp[ibase + ci * plane], ok);
                    }
                    //@unroll {{OCB4}}
                    acc$ += wt[wb + $u] * v;
                    wb += wstep;
                }
            }
        }
    }
    if (!live) { return; }
    var accs: array<vec4<f32>, OCB4>;
    //@unroll {{OCB4}}
    accs[$] = acc$;
    let obase = (z * p.cout) * npos + q;
    for (var j = 0u; j < OCB4; j++) {
        for (var e = 0u; e < 4u; e++) {
            let o = (ob * OCB4 + j) * 4u + e;
            if (o >= p.cout) { break; }
            var v = accs[j][e] + bias[o];
            if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
            let idx = obase + o * npos;
            if ((p.flags & 2u) != 0u) { v += skip[idx - p.skip_off]; }
            outp[idx - p.out_off] = v;
        }
    }
}
