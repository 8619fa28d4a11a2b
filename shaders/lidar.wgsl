// LiDAR conditioning maps of spec §7, computed in closed form from the full-resolution left sparse
// disparity (0 or less = invalid).
//
// categorical: per cell of a level with factor f (block f x f), one flags word (bit0: no valid pixel in
// the block) then nw words of multi-hot bits: bit j is set when a valid pixel in the block has a
// full-resolution bin k (2k-1 < s < 2k+1, strict, f32) with floor(k / f) = j and j < dc. This equals the
// authors' cascaded 2x2x2 max-pool of the 192-bin one-hot volume.
// continuous: per cell, the maximum raw value over the block (the cascaded MaxPool2d), as f32 bits.

struct Params {
    h: u32, w: u32, f: u32, dc: u32,     // full-res size, block factor, bins at this level
    nw: u32, nlevel: u32, hc: u32, wc: u32, // bitmask words, full-res bin count, cell grid
    total: u32, _p0: u32, _p1: u32, _p2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
// [H][W] f32: left sparse disparity, pixels, 0 = invalid
@group(0) @binding(1) var<storage, read_write> sd: array<f32>;
// categorical: [hc][wc][1 + nw] u32; continuous: [hc][wc] f32 bits
@group(0) @binding(2) var<storage, read_write> cond: array<u32>;

// Full-resolution bin of a valid disparity, or nlevel when it falls in no bin.
fn bin_of(s: f32) -> u32 {
    let k0 = floor((s + 1.0) * 0.5);
    for (var dk = -1.0; dk <= 1.0; dk += 1.0) {
        let k = k0 + dk;
        if (k >= 0.0 && 2.0 * k - 1.0 < s && s < 2.0 * k + 1.0) {
            if (k < f32(p.nlevel)) { return u32(k); }
            return p.nlevel;
        }
    }
    return p.nlevel;
}

@compute @workgroup_size({{WG}})
fn categorical(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
               @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.total) { return; }
    let cx = gid % p.wc;
    let cy = gid / p.wc;
    var bits: array<u32, 8>;
    for (var i = 0u; i < 8u; i++) { bits[i] = 0u; }
    var valid = false;
    for (var dy = 0u; dy < p.f; dy++) {
        let row = (cy * p.f + dy) * p.w + cx * p.f;
        for (var dx = 0u; dx < p.f; dx++) {
            let s = sd[row + dx];
            if (!(s > 0.0)) { continue; }
            valid = true;
            let k = bin_of(s);
            if (k >= p.nlevel) { continue; }
            let j = k / p.f;
            if (j < p.dc && j < 32u * p.nw) { bits[j / 32u] |= 1u << (j % 32u); }
        }
    }
    let base = gid * (1u + p.nw);
    cond[base] = select(1u, 0u, valid);
    for (var i = 0u; i < p.nw; i++) { cond[base + 1u + i] = bits[i]; }
}

@compute @workgroup_size({{WG}})
fn continuous(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.total) { return; }
    let cx = gid % p.wc;
    let cy = gid / p.wc;
    var m = -3.4028235e38;
    for (var dy = 0u; dy < p.f; dy++) {
        let row = (cy * p.f + dy) * p.w + cx * p.f;
        for (var dx = 0u; dx < p.f; dx++) { m = max(m, sd[row + dx]); }
    }
    cond[gid] = bitcast<u32>(m);
}
