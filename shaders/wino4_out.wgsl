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
// NZ = 1 (Tile::F4Plane, see wino4_in.wgsl): 36 products per tile (M: [36][coutp][ntp]) transformed
// along W and H only into 4x4 outputs of the one D slice.

const NZ: u32 = {{NZ}}u;
// outputs per tile along D: 4, or 1 for the plane form
const MZ: u32 = {{MZ}}u;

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
    // The transform runs one D position of the products at a time (a loop, not unrolled; see
    // wino4_in.wgsl). r[a * 16 + dy * 4 + dx]: position a transformed along W and H
    var r: array<f32, 16u * NZ>;
    for (var a = 0u; a < NZ; a++) {
        let ma = mb + a * 36u * mq;
        //@unroll 6 6
        let e$0_$1 = m[ma + [[$0*6+$1]]u * mq];
        // A^T along W: 6 -> 4
        //@unroll 6
        let s$0_0 = e$0_0 + e$0_1 + e$0_2 + e$0_3 + e$0_4;
        //@unroll 6
        let s$0_1 = (e$0_1 - e$0_2) + (0.5 * e$0_3 - 2.0 * e$0_4);
        //@unroll 6
        let s$0_2 = (e$0_1 + e$0_2) + (0.25 * e$0_3 + 4.0 * e$0_4);
        //@unroll 6
        let s$0_3 = (e$0_1 - e$0_2) + (0.125 * e$0_3 - 8.0 * e$0_4) + e$0_5;
        // along H
        //@unroll 4
        r[a * 16u + [[0*4+$0]]u] = s0_$0 + s1_$0 + s2_$0 + s3_$0 + s4_$0;
        //@unroll 4
        r[a * 16u + [[1*4+$0]]u] = (s1_$0 - s2_$0) + (0.5 * s3_$0 - 2.0 * s4_$0);
        //@unroll 4
        r[a * 16u + [[2*4+$0]]u] = (s1_$0 + s2_$0) + (0.25 * s3_$0 + 4.0 * s4_$0);
        //@unroll 4
        r[a * 16u + [[3*4+$0]]u] = (s1_$0 - s2_$0) + (0.125 * s3_$0 - 8.0 * s4_$0) + s5_$0;
    }
    // along D, one (dy, dx) column at a time: y[dz * 16 + dy * 4 + dx] (the 2D form: dz = 0 only)
    var y: array<f32, 16u * MZ>;
    if (NZ == 1u) {
        for (var q = 0u; q < 16u; q++) { y[q] = r[q]; }
    } else {
        for (var q = 0u; q < 16u; q++) {
            //@unroll 6
            let g$0 = r[$0u * 16u + q];
            y[0u * 16u + q] = g0 + g1 + g2 + g3 + g4;
            y[1u * 16u + q] = (g1 - g2) + (0.5 * g3 - 2.0 * g4);
            y[2u * 16u + q] = (g1 + g2) + (0.25 * g3 + 4.0 * g4);
            y[3u * 16u + q] = (g1 - g2) + (0.125 * g3 - 8.0 * g4) + g5;
        }
    }
    let row = p.r0 + t / p.ntx;
    let x0 = (t % p.ntx) * 4u;
    let y0 = (row % p.nty) * 4u;
    let z0 = select((row / p.nty) * 4u, 0u, NZ == 1u);
    let plane = p.h * p.w;
    let b = bias[co];
    for (var k = 0u; k < 16u * MZ; k++) {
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
