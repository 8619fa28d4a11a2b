{{ENABLE}}
// Conv3d 3x3x3 stride 1 by Winograd F(4x4x4, 3x3x3), split form, pass 1 of 3 (kernels::winograd_split
// with Tile::F4): the input transform V = B^T d B, along D, H and W, of the 6x6x6 input patch of every
// 4x4x4 output tile of a slab, for every input channel. Zero padding 1: patch elements outside the
// volume are 0. B^T (1D) for the interpolation points 0, 1, -1, 1/2, -2 and infinity, which round
// about 3x less than the usual 0, ±1, ±2 in f32 (3D products summed over 32-128 channels: relative
// error 3-5e-6 against 0.9-1.4e-5; Barabasz et al., "Error analysis and improving the accuracy of
// Winograd convolution for deep neural networks", 2020, on the choice of points):
//   v0 = d0 - 1.5 d1 - 2 d2 + 1.5 d3 + d4      v1 = -d1 + 0.5 d2 + 2.5 d3 + d4
//   v2 = d1 - 2.5 d2 + 0.5 d3 + d4             v3 = -2 d1 - d2 + 2 d3 + d4
//   v4 = 0.5 d1 - d2 - 0.5 d3 + d4             v5 = d1 - 1.5 d2 - 2 d3 + 1.5 d4 + d5
//
// Tiles: tz < ceil(D/4), ty < ceil(H/4), tx < ceil(W/4); a slab is the tile rows (tz, ty) numbered
// row = tz * nty + ty from r0 to r0 + nr, and its tile t = (row - r0) * ntx + tx.
// V: [216][cin][ntp] f32 (ntp = the slab's tile count rounded up to a multiple of 4, so that the
// product pass reads vec4s of tiles), position q = a * 36 + b * 6 + c (a along D, b along H, c along W).
// One invocation: one tile (x, consecutive lanes take consecutive tiles) and one input channel (y).
// The input is D-major [D][Cin][H][W], bound as a window that starts at element in_off.
// NZ = 1 (Tile::F4Plane): a volume of one D slice whose kernel has only its middle D tap row (a 3x3
// conv2d run as a conv3d), so F(4x4, 3x3): the 6x6 patch of that slice, transformed along H and W
// only, 36 positions (V: [36][cin][ntp]); NZ = 6: the 3D form above.

const NZ: i32 = {{NZ}};

struct Params {
    cin: u32, d: u32, h: u32, w: u32,
    r0: u32, nr: u32, ntx: u32, nty: u32,
    in_off: u32, ntp: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
@group(0) @binding(2) var<storage, read_write> v: array<f32>;

@compute @workgroup_size({{WG}})
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let ntile = p.nr * p.ntx;
    let t = gid.x;
    if (t >= ntile) { return; }
    let ci = gid.y;
    let row = p.r0 + t / p.ntx;
    let x0 = i32((t % p.ntx) * 4u) - 1;
    let y0 = i32((row % p.nty) * 4u) - 1;
    // the 2D form's one slice is z = 0 (its only tile row along D is 0)
    let z0 = select(i32((row / p.nty) * 4u) - 1, 0, NZ == 1);
    let plane = p.h * p.w;
    // the 6x6x6 patch: clamped addresses, zero outside the volume
    //@unroll 6
    let yok$0 = y0 + $0 >= 0 && y0 + $0 < i32(p.h);
    //@unroll 6
    let yo$0 = u32(clamp(y0 + $0, 0, i32(p.h) - 1)) * p.w;
    //@unroll 6
    let xok$0 = x0 + $0 >= 0 && x0 + $0 < i32(p.w);
    //@unroll 6
    let xo$0 = u32(clamp(x0 + $0, 0, i32(p.w) - 1));
    // The transform runs one D slice of the patch at a time (a loop, not unrolled): a fully unrolled
    // 6x6x6 transform (216 values live at once) took llvmpipe's JIT tens of seconds per variant.
    // hw[j * 36 + b * 6 + c]: slice j transformed along W (c) and H (b)
    var hw: array<f32, 36 * NZ>;
    for (var j = 0; j < NZ; j++) {
        let zok = z0 + j >= 0 && z0 + j < i32(p.d);
        let zb = (u32(clamp(z0 + j, 0, i32(p.d) - 1)) * p.cin + ci) * plane - p.in_off;
        //@unroll 6 6
        let d$0_$1 = select(0.0, f32(inp[zb + yo$0 + xo$1]), zok && yok$0 && xok$1);
        // B^T along W: row y's 6 values d<y>_<x> -> a<y>_<c>
        //@unroll 6
        let a$0_0 = d$0_0 - 1.5 * d$0_1 - 2.0 * d$0_2 + 1.5 * d$0_3 + d$0_4;
        //@unroll 6
        let a$0_1 = (2.5 * d$0_3 + d$0_4) + (0.5 * d$0_2 - d$0_1);
        //@unroll 6
        let a$0_2 = (d$0_1 + 0.5 * d$0_3) + (d$0_4 - 2.5 * d$0_2);
        //@unroll 6
        let a$0_3 = 2.0 * (d$0_3 - d$0_1) + (d$0_4 - d$0_2);
        //@unroll 6
        let a$0_4 = 0.5 * (d$0_1 - d$0_3) + (d$0_4 - d$0_2);
        //@unroll 6
        let a$0_5 = d$0_1 - 1.5 * d$0_2 - 2.0 * d$0_3 + 1.5 * d$0_4 + d$0_5;
        // along H: a<y>_<c> -> hw[j][b][c]
        //@unroll 6
        hw[j * 36 + [[0*6+$0]]] = a0_$0 - 1.5 * a1_$0 - 2.0 * a2_$0 + 1.5 * a3_$0 + a4_$0;
        //@unroll 6
        hw[j * 36 + [[1*6+$0]]] = (2.5 * a3_$0 + a4_$0) + (0.5 * a2_$0 - a1_$0);
        //@unroll 6
        hw[j * 36 + [[2*6+$0]]] = (a1_$0 + 0.5 * a3_$0) + (a4_$0 - 2.5 * a2_$0);
        //@unroll 6
        hw[j * 36 + [[3*6+$0]]] = 2.0 * (a3_$0 - a1_$0) + (a4_$0 - a2_$0);
        //@unroll 6
        hw[j * 36 + [[4*6+$0]]] = 0.5 * (a1_$0 - a3_$0) + (a4_$0 - a2_$0);
        //@unroll 6
        hw[j * 36 + [[5*6+$0]]] = a1_$0 - 1.5 * a2_$0 - 2.0 * a3_$0 + 1.5 * a4_$0 + a5_$0;
    }
    let vb = ci * p.ntp + t;
    let vq = p.cin * p.ntp;
    if (NZ == 1) {
        for (var q = 0u; q < 36u; q++) { v[vb + q * vq] = hw[q]; }
        return;
    }
    // along D, one (b, c) column at a time: V[a][b][c]
    for (var q = 0u; q < 36u; q++) {
        //@unroll 6
        let e$0 = hw[$0u * 36u + q];
        v[vb + (0u * 36u + q) * vq] = e0 - 1.5 * e1 - 2.0 * e2 + 1.5 * e3 + e4;
        v[vb + (1u * 36u + q) * vq] = (2.5 * e3 + e4) + (0.5 * e2 - e1);
        v[vb + (2u * 36u + q) * vq] = (e1 + 0.5 * e3) + (e4 - 2.5 * e2);
        v[vb + (3u * 36u + q) * vq] = 2.0 * (e3 - e1) + (e4 - e2);
        v[vb + (4u * 36u + q) * vq] = 0.5 * (e1 - e3) + (e4 - e2);
        v[vb + (5u * 36u + q) * vq] = e1 - 1.5 * e2 - 2.0 * e3 + 1.5 * e4 + e5;
    }
}
