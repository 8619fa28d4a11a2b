{{ENABLE}}
// CCVNorm lookup-and-affine (spec §8) as a pass of its own, fused with the ReLU and the skip addition
// that follow it, in place on the conv output: x = relu(x * gamma + beta) (+ skip). The model fuses the
// same function (ccv_epilogue.wgsl) into the conv kernels' epilogues; this pass is the unfused form,
// for tests and the before/after bench.

struct Params {
    c: u32, dc: u32, h: u32, w: u32,       // channels, disparity levels (= bins), layer height, width
    z0: u32, nz: u32, flags: u32, nw: u32, // first slice of the dispatch, slices, bit0 ReLU bit1 skip, mask words
    x_off: u32, skip_off: u32, total: u32, _p0: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
{{CCV}}
// [dc][c][h][w] f32, window from skip_off (read only when flags bit1)
@group(0) @binding(3) var<storage, read_write> skip: array<{{TO}}>;
// [dc][c][h][w] f32, window from x_off; overwritten with the result
@group(0) @binding(4) var<storage, read_write> x: array<{{TO}}>;

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.total) { return; }
    let plane = p.h * p.w;
    let cell = gid % plane;
    var r = gid / plane;
    let c = r % p.c;
    let d = p.z0 + r / p.c;
    let idx = (d * p.c + c) * plane + cell;
    var v = ccv(f32(x[idx - p.x_off]), c, d, cell, p.c, p.dc, p.nw);
    if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
    if ((p.flags & 2u) != 0u) { v += f32(skip[idx - p.skip_off]); }
    x[idx - p.x_off] = to_out(v);
}
