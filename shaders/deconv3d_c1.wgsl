{{ENABLE}}
// ConvTranspose3d to ONE output channel (l37), kernel 3, stride 2, padding 1, output_padding 1, in the
// gather form of deconv3d.wgsl (parity classes, no zero taps). With one output channel the general
// kernel would fill a quarter of its vec4 accumulators; here the vec4 runs over four input channels
// instead (a dot product per tap). Each invocation computes all four (y, x) parity classes of XB input
// columns in BOTH output slices 2t and 2t+1 of one input slice pair: rows ty and ty+1 of input slice
// t, loaded once per channel group, feed the even slice (tap kz = 1) and the odd one (kz = 2); the
// same rows of slice t+1 feed the odd slice only (kz = 0). Per output slice that is 1.5 input rows
// loaded instead of 1 (even) and 2 (odd) when each slice was its own workgroup: the kernel is bound
// by its per-lane loads on lavapipe, so a third fewer of them. The taps of class (py, px) are ky in
// {1} or {2, 0} and kx likewise. Requires cin % 4 == 0. Bias and ReLU epilogue.
//
// Grid: x = chunks of WG blocks of (ty, tx) input positions, y = output slice pair (z0 even, so the
// pair is input slice z0 / 2 + wid.y). Tensors are D-major: [D][C][H][W] f32; bindings may be windows
// starting at element *_off.

const XB: u32 = {{XB}}u;

struct Params {
    cin: u32, cout: u32, din: u32, hin: u32,
    win: u32, dout: u32, hout: u32, wout: u32,
    z0: u32, ob: u32, flags: u32, in_off: u32,      // flags: bit0 ReLU; z0 even (the slab's slice count: the grid)
    out_off: u32, skip_off: u32, cls: u32, nw: u32, // ob, skip_off, cls, nw: unused here (the Params of deconv3d.rs)
}

@group(0) @binding(0) var<uniform> p: Params;
// [Din][Cin][Hin][Win] f32, window from element in_off
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
// [Cin/4][27] vec4<f32>: weight[i][0][kd][kh][kw] with four consecutive input channels per vec4; a
// uniform buffer where they fit one (see deconv3d.wgsl), else storage
{{WDECL}}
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
    let iz = p.z0 / 2u + wid.y;
    let z = 2u * iz; // the even output slice; z + 1 the odd one
    let next = iz + 1u < p.din; // uniform: the odd slice's second input slice exists
    let plane = p.hin * p.win;
    let wl = p.win - 1u;
    let v1 = ty + 1u < p.hin;

    // accumulators per class: e = (py 0, px 0), f = (0, 1), g = (1, 0), h = (1, 1); E* the even
    // output slice, O* the odd one
    //@unroll {{XB}}
    var Ee$0 = vec4<f32>(0.0); var Ef$0 = vec4<f32>(0.0); var Eg$0 = vec4<f32>(0.0); var Eh$0 = vec4<f32>(0.0);
    //@unroll {{XB}}
    var Oe$0 = vec4<f32>(0.0); var Of$0 = vec4<f32>(0.0); var Og$0 = vec4<f32>(0.0); var Oh$0 = vec4<f32>(0.0);
    let row0 = (iz * p.cin * p.hin + ty) * p.win - p.in_off;
    let d1 = select(0u, p.win, v1);
    let dz = p.cin * plane; // from slice iz to iz + 1
    //@unroll {{NL}}
    let ok$0 = tx0 + $0u <= wl;
    //@unroll {{NL}}
    let okb$0 = v1 && tx0 + $0u <= wl;
    // the two input slices in a loop (not unrolled: every per-lane load is a loop over the lanes in
    // lavapipe's code, so unrolling both slices doubled the JIT time for no gain)
    for (var az = 0u; az < select(1u, 2u, next); az++) {
        // slice iz: tap kz = 1 for the even slice, kz = 2 for the odd one; slice iz + 1: kz = 0 for
        // the odd slice only
        let ko = select(18u, 0u, az == 1u);
        var wb = 0u;
        //@unroll {{NL}}
        var ix$0 = row0 + az * dz + min(tx0 + $0u, wl);
        for (var ci = 0u; ci < p.cin; ci += 4u) {
            //@unroll {{NL}}
            let r$0 = select(vec4<f32>(0.0), vec4<f32>(f32(inp[ix$0]), f32(inp[ix$0 + plane]), f32(inp[ix$0 + 2u * plane]), f32(inp[ix$0 + 3u * plane])), ok$0);
            //@unroll {{NL}}
            let s$0 = select(vec4<f32>(0.0), vec4<f32>(f32(inp[ix$0 + d1]), f32(inp[ix$0 + d1 + plane]), f32(inp[ix$0 + d1 + 2u * plane]), f32(inp[ix$0 + d1 + 3u * plane])), okb$0);
            if (az == 0u) {
                // w<ky><kx> of kz = 1
                let w00 = wt[wb + 9u]; let w01 = wt[wb + 10u]; let w02 = wt[wb + 11u];
                let w10 = wt[wb + 12u]; let w11 = wt[wb + 13u]; let w12 = wt[wb + 14u];
                let w20 = wt[wb + 15u]; let w21 = wt[wb + 16u]; let w22 = wt[wb + 17u];
                //@unroll {{XB}}
                Ee$0 += w11 * r$0; Ef$0 += w12 * r$0 + w10 * r[[$0 + 1]]; Eg$0 += w21 * r$0 + w01 * s$0; Eh$0 += w22 * r$0 + w20 * r[[$0 + 1]] + w02 * s$0 + w00 * s[[$0 + 1]];
            }
            let wo = wb + ko;
            let u00 = wt[wo]; let u01 = wt[wo + 1u]; let u02 = wt[wo + 2u];
            let u10 = wt[wo + 3u]; let u11 = wt[wo + 4u]; let u12 = wt[wo + 5u];
            let u20 = wt[wo + 6u]; let u21 = wt[wo + 7u]; let u22 = wt[wo + 8u];
            //@unroll {{XB}}
            Oe$0 += u11 * r$0; Of$0 += u12 * r$0 + u10 * r[[$0 + 1]]; Og$0 += u21 * r$0 + u01 * s$0; Oh$0 += u22 * r$0 + u20 * r[[$0 + 1]] + u02 * s$0 + u00 * s[[$0 + 1]];
            //@unroll {{NL}}
            ix$0 += 4u * plane;
            wb += 27u;
        }
    }
    if (!live) { return; }
    let b = bias[0];
    let relu = (p.flags & 1u) != 0u;
    let npos = p.hout * p.wout;
    let ob0 = z * npos + 2u * ty * p.wout - p.out_off;
    let ob1 = ob0 + p.wout;
    //@unroll {{XB}}
    if (tx0 + $0u <= wl) { let xo = 2u * (tx0 + $0u); outp[ob0 + xo] = to_out(act(Ee$0, b, relu)); outp[ob0 + xo + 1u] = to_out(act(Ef$0, b, relu)); outp[ob1 + xo] = to_out(act(Eg$0, b, relu)); outp[ob1 + xo + 1u] = to_out(act(Eh$0, b, relu)); }
    //@unroll {{XB}}
    if (tx0 + $0u <= wl) { let xo = 2u * (tx0 + $0u) + npos; outp[ob0 + xo] = to_out(act(Oe$0, b, relu)); outp[ob0 + xo + 1u] = to_out(act(Of$0, b, relu)); outp[ob1 + xo] = to_out(act(Og$0, b, relu)); outp[ob1 + xo + 1u] = to_out(act(Oh$0, b, relu)); }
}

fn act(a: vec4<f32>, b: f32, relu: bool) -> f32 {
    let v = a.x + a.y + a.z + a.w + b;
    return select(v, max(v, 0.0), relu);
}
