// Microbenchmarks of the device's measured peak, for the benches' "fraction of peak" columns.
// fma: every invocation runs `iters` rounds of 8 independent vec4 multiply-adds (a = a * m + c, 64 flops
// a round) from a seed of its index and writes the sum of its accumulators; copy: out = in as vec4s.

struct Params {
    iters: u32, n: u32, _p0: u32, _p1: u32,
    m: f32, c: f32, _p2: f32, _p3: f32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> a: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read_write> b: array<vec4<f32>>;

@compute @workgroup_size({{WG}})
fn fma(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
       @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.n) { return; }
    let s = f32(gid % 1024u) * 0.001;
    //@unroll 8
    var a$0 = vec4<f32>(s + f32($0), s - f32($0), s * 0.5, -s);
    for (var i = 0u; i < p.iters; i++) {
        //@unroll 8
        a$0 = a$0 * p.m + p.c;
    }
    b[gid] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7;
}

@compute @workgroup_size({{WG}})
fn copy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let gid = (wid.y * nwg.x + wid.x) * {{WG}}u + lid;
    if (gid >= p.n) { return; }
    b[gid] = a[gid];
}
