{{ENABLE}}
// ConvTranspose3d to ONE output channel (l37), kernel 3, stride 2, padding 1, output_padding 1, in the
// gather form of deconv3d.wgsl (parity classes, no zero taps). With one output channel the general
// kernel would fill a quarter of its vec4 accumulators; here the vec4 runs over four input channels
// instead (a dot product per tap). Each invocation computes all four (y, x) parity classes of XB input
// columns: rows ty and ty+1 of the input, loaded once per channel group, feed all of them (the taps of
// class (py, px) are ky in {1} or {2, 0} and kx likewise). Requires cin % 4 == 0. Bias and ReLU epilogue.
//
// Grid: x = chunks of 64 blocks of (ty, tx) input positions, y = output slice. Tensors are D-major: [D][C][H][W] f32; bindings may be windows starting at element *_off.

const XB: u32 = {{XB}}u;

struct Params {
    cin: u32, cout: u32, din: u32, hin: u32,
    win: u32, dout: u32, hout: u32, wout: u32,
    z0: u32, nz: u32, flags: u32, in_off: u32,      // flags: bit0 ReLU
    out_off: u32, skip_off: u32, cout4: u32, nw: u32,  // nw: unused (no CCVNorm here), the Params of deconv3d.rs
}

@group(0) @binding(0) var<uniform> p: Params;
// [Din][Cin][Hin][Win] f32, window from element in_off
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
// [Cin/4][27] vec4<f32>: weight[i][0][kd][kh][kw] with four consecutive input channels per vec4
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;
// [1] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [Dout][1][Hout][Wout] f32, window from out_off
@group(0) @binding(4) var<storage, read_write> outp: array<{{TO}}>;

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let nxb = (p.win + XB - 1u) / XB;
    let nblk = p.hin * nxb;
    let live = wid.x * {{WG}}u + lid < nblk;
    let blk = min(wid.x * {{WG}}u + lid, nblk - 1u);
    let ty = blk / nxb;
    let tx0 = (blk % nxb) * XB;
    let z = p.z0 + wid.y;
    let plane = p.hin * p.win;
    let wl = p.win - 1u;

    // accumulators per class: e = (py 0, px 0), f = (0, 1), g = (1, 0), h = (1, 1)
    //@unroll {{XB}}
    var e$0 = vec4<f32>(0.0); var f$0 = vec4<f32>(0.0); var g$0 = vec4<f32>(0.0); var h$0 = vec4<f32>(0.0);
    for (var az = 0u; az < 1u + (z & 1u); az++) {
        let iz = z / 2u + az;
        if (iz >= p.din) { continue; } // uniform: z is the workgroup's slice
        var kz = 1u;
        if ((z & 1u) == 1u) { kz = select(0u, 2u, az == 0u); }
        let v1 = ty + 1u < p.hin;
        let row0 = (iz * p.cin * p.hin + ty) * p.win - p.in_off;
        let row1 = row0 + select(0u, p.win, v1);
        //@unroll {{NL}}
        let ok$0 = tx0 + $0u <= wl;
        //@unroll {{NL}}
        let okb$0 = v1 && tx0 + $0u <= wl;
        //@unroll {{NL}}
        var ix$0 = row0 + min(tx0 + $0u, wl);
        let d1 = row1 - row0;
        var wb = kz * 9u;
        for (var ci = 0u; ci < p.cin; ci += 4u) {
            //@unroll {{NL}}
            let r$0 = select(vec4<f32>(0.0), vec4<f32>(f32(inp[ix$0]), f32(inp[ix$0 + plane]), f32(inp[ix$0 + 2u * plane]), f32(inp[ix$0 + 3u * plane])), ok$0);
            //@unroll {{NL}}
            let s$0 = select(vec4<f32>(0.0), vec4<f32>(f32(inp[ix$0 + d1]), f32(inp[ix$0 + d1 + plane]), f32(inp[ix$0 + d1 + 2u * plane]), f32(inp[ix$0 + d1 + 3u * plane])), okb$0);
            // w<ky><kx>
            let w00 = wt[wb]; let w01 = wt[wb + 1u]; let w02 = wt[wb + 2u];
            let w10 = wt[wb + 3u]; let w11 = wt[wb + 4u]; let w12 = wt[wb + 5u];
            let w20 = wt[wb + 6u]; let w21 = wt[wb + 7u]; let w22 = wt[wb + 8u];
            //@unroll {{XB}}
            e$0 += w11 * r$0; f$0 += w12 * r$0 + w10 * r[[$0 + 1]]; g$0 += w21 * r$0 + w01 * s$0; h$0 += w22 * r$0 + w20 * r[[$0 + 1]] + w02 * s$0 + w00 * s[[$0 + 1]];
            //@unroll {{NL}}
            ix$0 += 4u * plane;
            wb += 27u;
        }
    }
    if (!live) { return; }
    let ob0 = z * p.hout * p.wout + 2u * ty * p.wout;
    let ob1 = ob0 + p.wout;
    let b = bias[0];
    let relu = (p.flags & 1u) != 0u;
    //@unroll {{XB}}
    if (tx0 + $0u <= wl) { let xo = 2u * (tx0 + $0u) - p.out_off; outp[ob0 + xo] = to_out(act(e$0, b, relu)); outp[ob0 + xo + 1u] = to_out(act(f$0, b, relu)); outp[ob1 + xo] = to_out(act(g$0, b, relu)); outp[ob1 + xo + 1u] = to_out(act(h$0, b, relu)); }
}

fn act(a: vec4<f32>, b: f32, relu: bool) -> f32 {
    let v = a.x + a.y + a.z + a.w + b;
    return select(v, max(v, 0.0), relu);
}
