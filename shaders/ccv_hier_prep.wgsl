// Hierarchical CCVNorm (spec §8), the part that does not depend on the disparity level: for every cell
// and channel, g = sum over the cell's set bins k of gtab[c][k] and h likewise with htab, once per layer
// and frame. The fused epilogue (ccv_hier_epilogue.wgsl) then needs four table reads per element instead
// of a loop over the bins at every level. Output `[c][cells]` vec4(g, h, valid, 0): channel-major, so that
// neighbouring cells (neighbouring invocations of the conv kernels) read neighbouring entries.

struct Params {
    c: u32, dc: u32, cells: u32, nw: u32, // channels, levels (= bins), cells of the layer, mask words
}

@group(0) @binding(0) var<uniform> p: Params;
// [cells][1 + nw] u32 (flags, multi-hot bits)
@group(0) @binding(1) var<storage, read_write> cond: array<u32>;
// [8][c][dc] f32: phi_g, psi_g, phi_h, psi_h, gtab, htab, inv_w, inv_b
@group(0) @binding(2) var<storage, read> tab: array<f32>;
// [c][cells] vec4<f32>
@group(0) @binding(3) var<storage, read_write> gh: array<vec4<f32>>;

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.cells * p.c) { return; }
    let cell = gid % p.cells;
    let c = gid / p.cells;
    let base = cell * (1u + p.nw);
    let n = p.c * p.dc;
    var g = 0.0;
    var h = 0.0;
    let valid = (cond[base] & 1u) == 0u;
    if (valid) {
        for (var wi = 0u; wi < p.nw; wi++) {
            var bits = cond[base + 1u + wi];
            while (bits != 0u) {
                let k = wi * 32u + countTrailingZeros(bits);
                bits &= bits - 1u;
                g += tab[4u * n + c * p.dc + k];
                h += tab[5u * n + c * p.dc + k];
            }
        }
    }
    gh[gid] = vec4<f32>(g, h, select(0.0, 1.0, valid), 0.0);
}
