// ConvTranspose3d, kernel 3, stride 2, padding 1, output_padding 1 (output = 2n per dim), in the gather
// form of spec §5.3: even output o = 2t takes input t through tap 1; odd o = 2t+1 takes input t through
// tap 2 and input t+1 through tap 0 (when t+1 < n). No multiply-by-zero taps. Bias and a fused epilogue
// (ReLU, then skip add). Lanes are grouped by x parity so neighbouring invocations take the same taps.
//
// Tensors are D-major: [D][C][H][W] f32; bindings may be windows starting at element *_off.

const OCB4: u32 = {{OCB4}}u;

struct Params {
    cin: u32, cout: u32, din: u32, hin: u32,
    win: u32, dout: u32, hout: u32, wout: u32,
    z0: u32, nz: u32, flags: u32, in_off: u32,      // flags: bit0 ReLU, bit1 skip add, bit2 skip add from outp itself
    out_off: u32, skip_off: u32, total: u32, cout4: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// [Din][Cin][Hin][Win] f32, window from element in_off
@group(0) @binding(1) var<storage, read_write> inp: array<f32>;
// [Cin][27][cout4] vec4<f32>: weight[i][o][kd][kh][kw] packed, output channels padded
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;
// [cout padded] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from skip_off
@group(0) @binding(4) var<storage, read_write> skip: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from out_off
@group(0) @binding(5) var<storage, read_write> outp: array<f32>;

// Tap a (0 or 1) of output index o: vec2(input index, kernel index); input index n means "no tap".
fn tap(o: u32, a: u32, n: u32) -> vec2<u32> {
    let t = o / 2u;
    if ((o & 1u) == 0u) {
        if (a == 0u) { return vec2<u32>(t, 1u); }
        return vec2<u32>(n, 0u);
    }
    if (a == 0u) { return vec2<u32>(t, 2u); }
    if (t + 1u < n) { return vec2<u32>(t + 1u, 0u); }
    return vec2<u32>(n, 0u);
}

// Grid: x = chunks of 64 positions of the output plane, y = output slice, z = output-channel block
// (weights uniform over a workgroup).
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let pos = wid.x * 64u + lid;
    if (pos >= p.hout * p.wout) { return; }
    let xl = pos % p.wout;
    let half = (p.wout + 1u) / 2u;
    var x = 2u * xl;
    if (xl >= half) { x = 2u * (xl - half) + 1u; }
    let y = pos / p.wout;
    let z = p.z0 + wid.y;
    let ob = wid.z;

    //@unroll {{OCB4}}
    var acc$0 = vec4<f32>(0.0);
    for (var az = 0u; az < 2u; az++) {
        let tz = tap(z, az, p.din);
        if (tz.x >= p.din) { continue; }
        for (var ay = 0u; ay < 2u; ay++) {
            let ty = tap(y, ay, p.hin);
            if (ty.x >= p.hin) { continue; }
            for (var ax = 0u; ax < 2u; ax++) {
                let tx = tap(x, ax, p.win);
                if (tx.x >= p.win) { continue; }
                let k = tz.y * 9u + ty.y * 3u + tx.y;
                let ibase = ((tz.x * p.cin) * p.hin + ty.x) * p.win + tx.x - p.in_off;
                let istep = p.hin * p.win;
                for (var ci = 0u; ci < p.cin; ci++) {
                    let v = inp[ibase + ci * istep];
                    let wb = (ci * 27u + k) * p.cout4 + ob * OCB4;
                    //@unroll {{OCB4}}
                    acc$0 += wt[wb + $0u] * v;
                }
            }
        }
    }
    let plane = p.hout * p.wout;
    let obase = (z * p.cout) * plane + y * p.wout + x;
    var accs: array<vec4<f32>, OCB4>;
    //@unroll {{OCB4}}
    accs[$0] = acc$0;
    for (var j = 0u; j < OCB4; j++) {
        for (var e = 0u; e < 4u; e++) {
            let o = (ob * OCB4 + j) * 4u + e;
            if (o >= p.cout) { break; }
            var v = accs[j][e] + bias[o];
            if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
            let idx = obase + o * plane;
            if ((p.flags & 2u) != 0u) { v += skip[idx - p.skip_off]; }
            if ((p.flags & 4u) != 0u) { v += outp[idx - p.out_off]; }
            outp[idx - p.out_off] = v;
        }
    }
}
