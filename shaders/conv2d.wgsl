// Conv2d with a square kernel (3x3 pad 1 or 5x5 pad 2), stride 1 or 2, zero padding, bias (batch norm
// folded in on the host), and a fused epilogue: ReLU, residual add, ReLU after the add.
// Both views run in one dispatch as a batch of N images.
//
// Tensors: [N][C][H][W] f32.

const OCB4: u32 = {{OCB4}}u;

struct Params {
    cin: u32, cout: u32, hin: u32, win: u32,
    hout: u32, wout: u32, k: u32, stride: u32,
    pad: u32, n: u32, flags: u32, _p3: u32,   // flags: bit0 ReLU before add, bit1 residual add, bit2 ReLU after add
    cout4: u32, _p0: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// [N][Cin][Hin][Win] f32
@group(0) @binding(1) var<storage, read_write> inp: array<f32>;
// [Cin][k*k][cout4] vec4<f32>
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;
// [cout padded] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [N][Cout][Hout][Wout] f32 (read only when flags bit1)
@group(0) @binding(4) var<storage, read_write> res: array<f32>;
// [N][Cout][Hout][Wout] f32
@group(0) @binding(5) var<storage, read_write> outp: array<f32>;

// Grid: x = chunks of 64 output positions, y = output-channel block, z = image (weights uniform over
// a workgroup).
@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let pos = wid.x * {{WG}}u + lid;
    if (pos >= p.hout * p.wout) { return; }
    let x = pos % p.wout;
    let y = pos / p.wout;
    let ob = wid.y;
    let b = wid.z;

    //@unroll {{OCB4}}
    var acc$0 = vec4<f32>(0.0);
    let kk = p.k * p.k;
    for (var ci = 0u; ci < p.cin; ci++) {
        let ibase = (b * p.cin + ci) * p.hin;
        for (var kh = 0u; kh < p.k; kh++) {
            let yi = i32(y * p.stride + kh) - i32(p.pad);
            if (yi < 0 || u32(yi) >= p.hin) { continue; }
            for (var kw = 0u; kw < p.k; kw++) {
                let xi = i32(x * p.stride + kw) - i32(p.pad);
                var v = 0.0;
                if (xi >= 0 && u32(xi) < p.win) { v = inp[(ibase + u32(yi)) * p.win + u32(xi)]; }
                let wb = (ci * kk + kh * p.k + kw) * p.cout4 + ob * OCB4;
                //@unroll {{OCB4}}
                    acc$0 += wt[wb + $0u] * v;
            }
        }
    }
    let plane = p.hout * p.wout;
    var accs: array<vec4<f32>, OCB4>;
    //@unroll {{OCB4}}
    accs[$0] = acc$0;
    for (var j = 0u; j < OCB4; j++) {
        for (var e = 0u; e < 4u; e++) {
            let o = (ob * OCB4 + j) * 4u + e;
            if (o >= p.cout) { break; }
            var v = accs[j][e] + bias[o];
            if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
            let idx = (b * p.cout + o) * plane + y * p.wout + x;
            if ((p.flags & 2u) != 0u) { v += res[idx]; }
            if ((p.flags & 4u) != 0u) { v = max(v, 0.0); }
            outp[idx] = v;
        }
    }
}
