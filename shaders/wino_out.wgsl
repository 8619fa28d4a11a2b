{{ENABLE}}
// Conv3d 3x3x3 stride 1 by Winograd F(2x2x2, 3x3x3), split form, pass 3 of 3 (kernels::winograd_split):
// the output transform Y = A^T M A (along W, H and D) of every tile's 64 products into its 2x2x2
// outputs, then the conv3d epilogue: bias, CCVNorm where the layer has it, ReLU, skip add, ReLU after
// the add (flags as in conv3d.wgsl).
//   A^T (1D): y0 = m0 + m1 + m2, y1 = m1 - m2 - m3
//
// M: [64][coutp][ntp] f32 (pass 2). Tiles and slabs as in wino_in.wgsl. One invocation: one tile (x)
// and one output channel (y). Outputs outside the volume (ragged last tiles) are not stored.
// Output and skip are D-major [D][Cout][H][W], bound as windows from elements out_off / skip_off.

struct Params {
    cout: u32, coutp: u32, d: u32, h: u32,
    w: u32, r0: u32, nr: u32, ntx: u32,
    nty: u32, flags: u32, out_off: u32, skip_off: u32,
    nw: u32, ntp: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> m: array<f32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read_write> skip: array<{{TO}}>;
@group(0) @binding(4) var<storage, read_write> outp: array<{{TO}}>;
// CCVNorm epilogue (bindings 5, 6) or the identity
{{CCV}}

@compute @workgroup_size({{WG}})
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ntile = p.nr * p.ntx;
    let t = gid.x;
    if (t >= ntile) { return; }
    let co = gid.y;
    let mq = p.coutp * p.ntp;
    let mb = co * p.ntp + t;
    //@unroll 4 4 4
    let e$0_$1_$2 = m[mb + [[$0*16+$1*4+$2]]u * mq];
    // A^T along W, then H, then D: 4 -> 2 per axis
    //@unroll 4 4
    let s$0_$1_0 = e$0_$1_0 + e$0_$1_1 + e$0_$1_2;
    //@unroll 4 4
    let s$0_$1_1 = e$0_$1_1 - e$0_$1_2 - e$0_$1_3;
    //@unroll 4 2
    let r$0_0_$1 = s$0_0_$1 + s$0_1_$1 + s$0_2_$1;
    //@unroll 4 2
    let r$0_1_$1 = s$0_1_$1 - s$0_2_$1 - s$0_3_$1;
    //@unroll 2 2
    let y0_$0_$1 = r0_$0_$1 + r1_$0_$1 + r2_$0_$1;
    //@unroll 2 2
    let y1_$0_$1 = r1_$0_$1 - r2_$0_$1 - r3_$0_$1;
    // y[dz * 4 + dy * 2 + dx]
    let y = array<f32, 8>(y0_0_0, y0_0_1, y0_1_0, y0_1_1, y1_0_0, y1_0_1, y1_1_0, y1_1_1);
    let row = p.r0 + t / p.ntx;
    let x0 = (t % p.ntx) * 2u;
    let y0 = (row % p.nty) * 2u;
    let z0 = (row / p.nty) * 2u;
    let plane = p.h * p.w;
    let b = bias[co];
    for (var k = 0u; k < 8u; k++) {
        let z = z0 + k / 4u;
        let yy = y0 + (k / 2u) % 2u;
        let xx = x0 + k % 2u;
        if (z >= p.d || yy >= p.h || xx >= p.w) { continue; }
        let cl = yy * p.w + xx;
        let i = (z * p.cout + co) * plane + cl;
        var val = ccv(y[k] + b, co, z, cl, p.cout, p.d, p.nw);
        if ((p.flags & 1u) != 0u) { val = max(val, 0.0); }
        if ((p.flags & 2u) != 0u) { val += f32(skip[i - p.skip_off]); }
        if ((p.flags & 4u) != 0u) { val = max(val, 0.0); }
        outp[i - p.out_off] = to_out(val);
    }
}
