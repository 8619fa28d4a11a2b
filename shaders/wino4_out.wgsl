{{ENABLE}}
// Conv3d 3x3x3 stride 1 by Winograd F(4x4x4, 3x3x3), split form, pass 3 of 3 (kernels::winograd_split
// with Tile::F4): the output transform Y = A^T M A (along W, H and D) of every tile's 216 products into
// its 4x4x4 outputs, then the conv3d epilogue: bias, CCVNorm where the layer has it, ReLU, skip add,
// ReLU after the add (flags as in conv3d.wgsl). A^T (1D, points 0, 1, -1, 1/2, -2, infinity as in
// wino4_in.wgsl):
//   y0 = m0 + m1 + m2 + m3 + m4              y1 = (m1 - m2) + m3 / 2 - 2 m4
//   y2 = (m1 + m2) + m3 / 4 + 4 m4           y3 = (m1 - m2) + m3 / 8 - 8 m4 + m5
//
// M: [216][coutp][ntp] f32 (pass 2). Tiles and slabs as in wino4_in.wgsl. One invocation: one tile (x)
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
    //@unroll 6 6 6
    let e$0_$1_$2 = m[mb + [[$0*36+$1*6+$2]]u * mq];
    // A^T along W: 6 -> 4
    //@unroll 6 6
    let s$0_$1_0 = e$0_$1_0 + e$0_$1_1 + e$0_$1_2 + e$0_$1_3 + e$0_$1_4;
    //@unroll 6 6
    let s$0_$1_1 = (e$0_$1_1 - e$0_$1_2) + (0.5 * e$0_$1_3 - 2.0 * e$0_$1_4);
    //@unroll 6 6
    let s$0_$1_2 = (e$0_$1_1 + e$0_$1_2) + (0.25 * e$0_$1_3 + 4.0 * e$0_$1_4);
    //@unroll 6 6
    let s$0_$1_3 = (e$0_$1_1 - e$0_$1_2) + (0.125 * e$0_$1_3 - 8.0 * e$0_$1_4) + e$0_$1_5;
    // along H
    //@unroll 6 4
    let r$0_0_$1 = s$0_0_$1 + s$0_1_$1 + s$0_2_$1 + s$0_3_$1 + s$0_4_$1;
    //@unroll 6 4
    let r$0_1_$1 = (s$0_1_$1 - s$0_2_$1) + (0.5 * s$0_3_$1 - 2.0 * s$0_4_$1);
    //@unroll 6 4
    let r$0_2_$1 = (s$0_1_$1 + s$0_2_$1) + (0.25 * s$0_3_$1 + 4.0 * s$0_4_$1);
    //@unroll 6 4
    let r$0_3_$1 = (s$0_1_$1 - s$0_2_$1) + (0.125 * s$0_3_$1 - 8.0 * s$0_4_$1) + s$0_5_$1;
    // along D
    //@unroll 4 4
    let y0_$0_$1 = r0_$0_$1 + r1_$0_$1 + r2_$0_$1 + r3_$0_$1 + r4_$0_$1;
    //@unroll 4 4
    let y1_$0_$1 = (r1_$0_$1 - r2_$0_$1) + (0.5 * r3_$0_$1 - 2.0 * r4_$0_$1);
    //@unroll 4 4
    let y2_$0_$1 = (r1_$0_$1 + r2_$0_$1) + (0.25 * r3_$0_$1 + 4.0 * r4_$0_$1);
    //@unroll 4 4
    let y3_$0_$1 = (r1_$0_$1 - r2_$0_$1) + (0.125 * r3_$0_$1 - 8.0 * r4_$0_$1) + r5_$0_$1;
    // y[dz * 16 + dy * 4 + dx]: through a private array, so that the epilogue is one loop body
    var y: array<f32, 64>;
    //@unroll 4 4 4
    y[ [[$0*16+$1*4+$2]] ] = y$0_$1_$2;
    let row = p.r0 + t / p.ntx;
    let x0 = (t % p.ntx) * 4u;
    let y0 = (row % p.nty) * 4u;
    let z0 = (row / p.nty) * 4u;
    let plane = p.h * p.w;
    let b = bias[co];
    for (var k = 0u; k < 64u; k++) {
        let z = z0 + k / 16u;
        let yy = y0 + (k / 4u) % 4u;
        let xx = x0 + k % 4u;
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
