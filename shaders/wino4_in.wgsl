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
    let z0 = i32((row / p.nty) * 4u) - 1;
    let plane = p.h * p.w;
    // the 6x6x6 patch: clamped addresses, zero outside the volume
    //@unroll 6
    let zok$0 = z0 + $0 >= 0 && z0 + $0 < i32(p.d);
    //@unroll 6
    let zb$0 = (u32(clamp(z0 + $0, 0, i32(p.d) - 1)) * p.cin + ci) * plane - p.in_off;
    //@unroll 6
    let yok$0 = y0 + $0 >= 0 && y0 + $0 < i32(p.h);
    //@unroll 6
    let yo$0 = u32(clamp(y0 + $0, 0, i32(p.h) - 1)) * p.w;
    //@unroll 6
    let xok$0 = x0 + $0 >= 0 && x0 + $0 < i32(p.w);
    //@unroll 6
    let xo$0 = u32(clamp(x0 + $0, 0, i32(p.w) - 1));
    //@unroll 6 6 6
    let d$0_$1_$2 = select(0.0, f32(inp[zb$0 + yo$1 + xo$2]), zok$0 && yok$1 && xok$2);
    // B^T along W
    //@unroll 6 6
    let a$0_$1_0 = d$0_$1_0 - 1.5 * d$0_$1_1 - 2.0 * d$0_$1_2 + 1.5 * d$0_$1_3 + d$0_$1_4;
    //@unroll 6 6
    let a$0_$1_1 = (2.5 * d$0_$1_3 + d$0_$1_4) + (0.5 * d$0_$1_2 - d$0_$1_1);
    //@unroll 6 6
    let a$0_$1_2 = (d$0_$1_1 + 0.5 * d$0_$1_3) + (d$0_$1_4 - 2.5 * d$0_$1_2);
    //@unroll 6 6
    let a$0_$1_3 = 2.0 * (d$0_$1_3 - d$0_$1_1) + (d$0_$1_4 - d$0_$1_2);
    //@unroll 6 6
    let a$0_$1_4 = 0.5 * (d$0_$1_1 - d$0_$1_3) + (d$0_$1_4 - d$0_$1_2);
    //@unroll 6 6
    let a$0_$1_5 = d$0_$1_1 - 1.5 * d$0_$1_2 - 2.0 * d$0_$1_3 + 1.5 * d$0_$1_4 + d$0_$1_5;
    // along H
    //@unroll 6 6
    let b$0_0_$1 = a$0_0_$1 - 1.5 * a$0_1_$1 - 2.0 * a$0_2_$1 + 1.5 * a$0_3_$1 + a$0_4_$1;
    //@unroll 6 6
    let b$0_1_$1 = (2.5 * a$0_3_$1 + a$0_4_$1) + (0.5 * a$0_2_$1 - a$0_1_$1);
    //@unroll 6 6
    let b$0_2_$1 = (a$0_1_$1 + 0.5 * a$0_3_$1) + (a$0_4_$1 - 2.5 * a$0_2_$1);
    //@unroll 6 6
    let b$0_3_$1 = 2.0 * (a$0_3_$1 - a$0_1_$1) + (a$0_4_$1 - a$0_2_$1);
    //@unroll 6 6
    let b$0_4_$1 = 0.5 * (a$0_1_$1 - a$0_3_$1) + (a$0_4_$1 - a$0_2_$1);
    //@unroll 6 6
    let b$0_5_$1 = a$0_1_$1 - 1.5 * a$0_2_$1 - 2.0 * a$0_3_$1 + 1.5 * a$0_4_$1 + a$0_5_$1;
    // along D
    //@unroll 6 6
    let c0_$0_$1 = b0_$0_$1 - 1.5 * b1_$0_$1 - 2.0 * b2_$0_$1 + 1.5 * b3_$0_$1 + b4_$0_$1;
    //@unroll 6 6
    let c1_$0_$1 = (2.5 * b3_$0_$1 + b4_$0_$1) + (0.5 * b2_$0_$1 - b1_$0_$1);
    //@unroll 6 6
    let c2_$0_$1 = (b1_$0_$1 + 0.5 * b3_$0_$1) + (b4_$0_$1 - 2.5 * b2_$0_$1);
    //@unroll 6 6
    let c3_$0_$1 = 2.0 * (b3_$0_$1 - b1_$0_$1) + (b4_$0_$1 - b2_$0_$1);
    //@unroll 6 6
    let c4_$0_$1 = 0.5 * (b1_$0_$1 - b3_$0_$1) + (b4_$0_$1 - b2_$0_$1);
    //@unroll 6 6
    let c5_$0_$1 = b1_$0_$1 - 1.5 * b2_$0_$1 - 2.0 * b3_$0_$1 + 1.5 * b4_$0_$1 + b5_$0_$1;
    let vb = ci * p.ntp + t;
    let vq = p.cin * p.ntp;
    //@unroll 6 6 6
    v[vb + [[$0*36+$1*6+$2]]u * vq] = c$0_$1_$2;
}
