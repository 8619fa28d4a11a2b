{{ENABLE}}
// Conv3d 3x3x3, stride 1, zero padding 1, by Winograd's minimal filtering F(2x2x2, 3x3x3) (Lavin & Gray,
// "Fast Algorithms for Convolutional Neural Networks", 2016, in three dimensions), with bias and the
// same fused epilogue as conv3d.wgsl (CCVNorm where the layer has it, ReLU, skip add).
//
// One invocation computes one 2x2x2 output tile times 4*OCB4 output channels, all in registers:
// input transform, the element-wise products summed over input channels (the batched "GEMM" over the
// 64 transformed positions), output transform and epilogue, in one pass. Per output tile and input
// channel that is 64 multiply-adds per output channel instead of the direct form's 8 * 27 = 216.
//
// Transforms (1D; 3D applies each along D, H and W):
//   input  V = B^T d:  v0 = d0 - d2, v1 = d1 + d2, v2 = d2 - d1, v3 = d1 - d3
//   weight U = G g (host, winograd::transform_weights): g0, (g0+g1+g2)/2, (g0-g1+g2)/2, g2
//   output Y = A^T M:  y0 = m0 + m1 + m2, y1 = m1 - m2 - m3
// The D transform is the outer loop (`a`, one transformed slice at a time: each row of B^T reads two
// input slices), so only 16 transformed positions x 4*OCB4 channels of sums are live at once; after
// each `a` they are transformed along H and W and added into the 2x2x2 tile with weights A^T[.][a].
//
// Grid: x = chunks of WG tiles of the output (y, x) plane, y = the dispatch's D tile, z = output-channel
// block. Control flow depends only on the workgroup (per-lane borders are selects on clamped
// addresses), so weight loads are uniform.
//
// Tensors are D-major: [D][C][H][W]. A dispatch covers output D tiles t0 .. t0+nt (output slices
// 2*t0 .. 2*(t0+nt)); every binding may be a window of its tensor that starts at element *_off.

const OCB4: u32 = {{OCB4}}u;

struct Params {
    cin: u32, cout: u32, d: u32, h: u32,
    w: u32, t0: u32, nt: u32, flags: u32,       // flags: bit0 ReLU, bit1 skip add, bit2 ReLU after the add
    in_off: u32, out_off: u32, skip_off: u32, cout4: u32,
    nw: u32, ntx: u32, nty: u32, _p: u32,       // nw: CCVNorm mask words; tiles along x and y
}

@group(0) @binding(0) var<uniform> p: Params;
// [D][Cin][H][W], window from element in_off
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
// [4][Cin][16][cout4] vec4<f32>: transformed weights U[a][ci][b*4+c][co], output channels padded to 4*OCB4
@group(0) @binding(2) var<storage, read> wt: array<vec4<f32>>;
// [cout padded] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [D][Cout][H][W], window from element skip_off (read only when flags bit1)
@group(0) @binding(4) var<storage, read_write> skip: array<{{TO}}>;
// [D][Cout][H][W], window from element out_off
@group(0) @binding(5) var<storage, read_write> outp: array<{{TO}}>;
// CCVNorm epilogue (bindings 6, 7) or the identity
{{CCV}}

const FUSED: u32 = {{CCVON}}u;

// FUSED 1 (a CCVNorm epilogue): the sums with bias are stored here, and the CCVNorm lookup, ReLU and
// skip run in a loop after all stores (one copy of the lookup instead of one per unrolled store)
fn store(o: u32, idx: u32, a: f32, cell: u32, z: u32) {
    var v = a + bias[o];
    if (FUSED == 1u) { outp[idx - p.out_off] = to_out(v); return; }
    if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
    if ((p.flags & 2u) != 0u) { v += f32(skip[idx - p.skip_off]); }
    if ((p.flags & 4u) != 0u) { v = max(v, 0.0); }
    outp[idx - p.out_off] = to_out(v);
}

// stores one output position's 4*OCB4 channels (j: the channel vec4)
fn store4(j: u32, ob: u32, i: u32, npos: u32, a: vec4<f32>, cell: u32, z: u32) {
    let o = (ob * OCB4 + j) * 4u;
    let k = i + o * npos;
    if (o < p.cout) { store(o, k, a.x, cell, z); }
    if (o + 1u < p.cout) { store(o + 1u, k + npos, a.y, cell, z); }
    if (o + 2u < p.cout) { store(o + 2u, k + 2u * npos, a.z, cell, z); }
    if (o + 3u < p.cout) { store(o + 3u, k + 3u * npos, a.w, cell, z); }
}

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let ntile = p.nty * p.ntx;
    let blk = min(wid.x * {{WG}}u + lid, ntile - 1u);
    let live = wid.x * {{WG}}u + lid < ntile;
    let x0 = (blk % p.ntx) * 2u;
    let y0 = (blk / p.ntx) * 2u;
    let z0 = (p.t0 + wid.y) * 2u;
    let ob = wid.z;
    let plane = p.h * p.w;
    let hl = i32(p.h) - 1;
    let wl = i32(p.w) - 1;

    // the 4x4 input patch of the tile in the (y, x) plane: clamped indices, zero outside
    //@unroll 4
    let oky$0 = i32(y0) - 1 + $0 >= 0 && i32(y0) - 1 + $0 <= hl;
    //@unroll 4
    let okx$0 = i32(x0) - 1 + $0 >= 0 && i32(x0) - 1 + $0 <= wl;
    //@unroll 4 4
    let ix$0_$1 = u32(clamp(i32(y0) - 1 + $0, 0, hl)) * p.w + u32(clamp(i32(x0) - 1 + $1, 0, wl));
    //@unroll 4 4
    let ok$0_$1 = oky$0 && okx$1;

    //@unroll 8 {{OCB4}}
    var y$0_$1 = vec4<f32>(0.0);
    let wstep = 16u * p.cout4;
    for (var a = 0u; a < 4u; a++) {
        // row a of B^T along D: c0 * slice i0 + c1 * slice i1 (input slice i is z0 - 1 + i)
        var i0 = 0u; var i1 = 2u; var c0 = 1.0; var c1 = -1.0;
        if (a == 1u) { i0 = 1u; i1 = 2u; c1 = 1.0; }
        if (a == 2u) { i0 = 2u; i1 = 1u; }
        if (a == 3u) { i0 = 1u; i1 = 3u; }
        let zi0 = i32(z0) - 1 + i32(i0);
        let zi1 = i32(z0) - 1 + i32(i1);
        // slices outside the volume are zero padding (uniform: z0 is the workgroup's)
        if (zi0 < 0 || zi0 >= i32(p.d)) { c0 = 0.0; }
        if (zi1 < 0 || zi1 >= i32(p.d)) { c1 = 0.0; }
        var b0 = u32(clamp(zi0, 0, i32(p.d) - 1)) * p.cin * plane - p.in_off;
        var b1 = u32(clamp(zi1, 0, i32(p.d) - 1)) * p.cin * plane - p.in_off;
        var wb = a * p.cin * wstep + ob * OCB4;
        //@unroll 16 {{OCB4}}
        var m$0_$1 = vec4<f32>(0.0);
        for (var ci = 0u; ci < p.cin; ci++) {
            //@unroll 4 4
            let e$0_$1 = select(0.0, c0 * f32(inp[b0 + ix$0_$1]) + c1 * f32(inp[b1 + ix$0_$1]), ok$0_$1);
            // B^T along H (rows), then along W (columns)
            //@unroll 4
            let t0_$0 = e0_$0 - e2_$0;
            //@unroll 4
            let t1_$0 = e1_$0 + e2_$0;
            //@unroll 4
            let t2_$0 = e2_$0 - e1_$0;
            //@unroll 4
            let t3_$0 = e1_$0 - e3_$0;
            //@unroll 4
            let v$0_0 = t$0_0 - t$0_2;
            //@unroll 4
            let v$0_1 = t$0_1 + t$0_2;
            //@unroll 4
            let v$0_2 = t$0_2 - t$0_1;
            //@unroll 4
            let v$0_3 = t$0_1 - t$0_3;
            //@unroll 4 4 {{OCB4}}
            m[[$0*4+$1]]_$2 += wt[wb + [[$0*4+$1]]u * p.cout4 + $2u] * v$0_$1;
            b0 += plane;
            b1 += plane;
            wb += wstep;
        }
        // A^T along H, then W: the 2x2 of this transformed slice
        //@unroll 4 {{OCB4}}
        let s0_$0_$1 = m[[0+$0]]_$1 + m[[4+$0]]_$1 + m[[8+$0]]_$1;
        //@unroll 4 {{OCB4}}
        let s1_$0_$1 = m[[4+$0]]_$1 - m[[8+$0]]_$1 - m[[12+$0]]_$1;
        //@unroll 2 {{OCB4}}
        let q$0_0_$1 = s$0_0_$1 + s$0_1_$1 + s$0_2_$1;
        //@unroll 2 {{OCB4}}
        let q$0_1_$1 = s$0_1_$1 - s$0_2_$1 - s$0_3_$1;
        // A^T along D: output slice 0 takes a = 0, 1, 2 with +1; slice 1 takes a = 1, 2, 3 with +1, -1, -1
        let f0 = select(1.0, 0.0, a == 3u);
        let f1 = select(select(-1.0, 1.0, a == 1u), 0.0, a == 0u);
        //@unroll 2 2 {{OCB4}}
        y[[0+$0*2+$1]]_$2 += f0 * q$0_$1_$2;
        //@unroll 2 2 {{OCB4}}
        y[[4+$0*2+$1]]_$2 += f1 * q$0_$1_$2;
    }
    if (!live) { return; }
    let npos = plane;
    // output position k = dz*4 + dy*2 + dx of the tile
    //@unroll 2 2 2 {{OCB4}}
    if (z0 + $0u < p.d && y0 + $1u < p.h && x0 + $2u < p.w) { let z = z0 + $0u; let cl = (y0 + $1u) * p.w + x0 + $2u; store4($3u, ob, z * p.cout * npos + cl, npos, y[[$0*4+$1*2+$2]]_$3, cl, z); }
    if (FUSED == 1u) {
        // CCVNorm, ReLU, skip over this invocation's outputs, in a loop (one copy of the lookup code)
        for (var k = 0u; k < 8u; k++) {
            let z = z0 + k / 4u;
            let yy = y0 + (k / 2u) % 2u;
            let xx = x0 + k % 2u;
            if (z >= p.d || yy >= p.h || xx >= p.w) { continue; }
            let cl = yy * p.w + xx;
            for (var oo = 0u; oo < 4u * OCB4; oo++) {
                let o = ob * OCB4 * 4u + oo;
                if (o >= p.cout) { break; }
                let i = (z * p.cout + o) * npos + cl;
                var v = ccv(f32(outp[i - p.out_off]), o, z, cl, p.cout, p.d, p.nw);
                if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
                if ((p.flags & 2u) != 0u) { v += f32(skip[i - p.skip_off]); }
                if ((p.flags & 4u) != 0u) { v = max(v, 0.0); }
                outp[i - p.out_off] = to_out(v);
            }
        }
    }
}
