// Hierarchical CCVNorm (spec §8) as a fused epilogue, from the per-(cell, channel) sums of
// ccv_hier_prep.wgsl: gamma = phi_g[c,d] * g + psi_g[c,d], beta = phi_h[c,d] * h + psi_h[c,d]; invalid
// cells read inv_w[c,d], inv_b[c,d]. Same function as ccv_epilogue.wgsl's MODE 1, with the bin sums
// hoisted out of the per-level work. `nw` carries the layer's number of cells here (there are no mask
// words to read). ({{CCVMODE}} is unused.)

// [nc][cells] vec4<f32>: (g, h, valid, 0)
@group(0) @binding({{CCVB0}}) var<storage, read_write> gh: array<vec4<f32>>;
// [c*dc][2] vec4<f32>: (phi_g, psi_g, phi_h, psi_h), (inv_w, inv_b, 0, 0) (ccvnorm::hoist_hier_tables)
@group(0) @binding({{CCVB1}}) var<storage, read> tab: array<vec4<f32>>;

// The per-(cell, channel) part, loaded once where a kernel loops over levels at a fixed cell.
fn ccv_q(c: u32, cell: u32, nc: u32, nw: u32) -> vec4<f32> {
    return gh[c * nw + cell];
}

// The per-(channel, level) part, loaded once where a kernel loops over cells at a fixed channel and level:
// columns (phi_g, psi_g, phi_h, psi_h) and (inv_w, inv_b, 0, 0).
fn ccv_t(c: u32, d: u32, dc: u32) -> mat2x4<f32> {
    let cd = c * dc + d;
    return mat2x4<f32>(tab[2u * cd], tab[2u * cd + 1u]);
}

fn ccv_tqx(x: f32, t: mat2x4<f32>, q: vec4<f32>) -> f32 {
    let valid = q.z != 0.0;
    let gamma = select(t[1].x, t[0].x * q.x + t[0].y, valid);
    let beta = select(t[1].y, t[0].z * q.y + t[0].w, valid);
    return x * gamma + beta;
}

fn ccv_qx(x: f32, q: vec4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 {
    return ccv_tqx(x, ccv_t(c, d, dc), q);
}

fn ccv_tx(x: f32, t: mat2x4<f32>, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 {
    return ccv_tqx(x, t, ccv_q(c, cell, nc, nw));
}

fn ccv(x: f32, c: u32, d: u32, cell: u32, nc: u32, dc: u32, nw: u32) -> f32 {
    return ccv_qx(x, ccv_q(c, cell, nc, nw), c, d, cell, nc, dc, nw);
}
