// Conv3d 3x3x3 stride 1 by Winograd F(m x m x m, 3x3x3) (m = 2 or 4), split form, pass 2 of 3
// (kernels::winograd_split): the element-wise products summed over input channels, as n^3 independent
// matrix products (n = m + 2: 64 or 216, one per transformed position q):
//   M[q][co][t] = sum over ci of U[q][ci][co] * V[q][ci][t].
//
// U: the transformed weights (winograd::transform_weights), [n (a, along D)][cin][QA = n^2 (b * n + c,
// along H and W)][cout4] vec4<f32>, so U[q][ci] is at (a * cin + ci) * QA + q % QA with a = q / QA;
// output channels padded to a multiple of 16 (4 * OCB4 divides it).
// V: [n^3][cin][ntp], M: [n^3][cout4 * 4][ntp] f32, read and written here as vec4s of 4 consecutive
// tiles; ntp is ntile rounded up to a multiple of 4 (wino_in.wgsl, wino4_in.wgsl).
// One invocation: TB4 vec4s of tiles (vec4 k of the invocation: tiles 4 * (g + lane + k * WG) .. + 4,
// g the workgroup's first) times 4 * OCB4 output channels, in registers: each V vec4 loaded serves
// 4 * OCB4 channels, each (uniform) weight vec4 4 * TB4 tiles.
// Grid: x = chunks of 4 * TB4 * WG tiles, y = output-channel block, z = position q (n^3 of them). Control flow
// depends only on the workgroup; lanes past the last tile compute on a clamped vec4 and do not store.

const OCB4: u32 = {{OCB4}}u;
const TB4: u32 = {{TB4}}u;
const QA: u32 = {{QA}}u;

struct Params {
    cin: u32, cout4: u32, ntile: u32, ntp: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> v: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> u: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> m: array<vec4<f32>>;

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let q = wid.z;
    let ob = wid.y;
    let np4 = p.ntp / 4u;
    let first = wid.x * {{WG}}u * TB4 + lid;
    //@unroll {{TB4}}
    let t$0 = min(first + $0u * {{WG}}u, np4 - 1u);
    // a<k>_<c>: tiles of vec4 k, output channel c of the block
    //@unroll {{TB4}} {{OCB}}
    var a$0_$1 = vec4<f32>(0.0);
    var vb = q * p.cin * np4;
    var ub = ((q / QA) * p.cin * QA + q % QA) * p.cout4 + ob * OCB4;
    for (var ci = 0u; ci < p.cin; ci++) {
        //@unroll {{TB4}}
        let x$0 = v[vb + t$0];
        //@unroll {{OCB4}}
        let w$0 = u[ub + $0u];
        //@unroll {{TB4}} {{OCB4}}
        a$0_[[$1*4+0]] += x$0 * w$1.x; a$0_[[$1*4+1]] += x$0 * w$1.y; a$0_[[$1*4+2]] += x$0 * w$1.z; a$0_[[$1*4+3]] += x$0 * w$1.w;
        vb += np4;
        ub += QA * p.cout4;
    }
    let mb = q * p.cout4 * 4u + ob * OCB4 * 4u;
    // whole vec4s: the last may cover up to 3 tiles of padding (never read)
    //@unroll {{TB4}} {{OCB}}
    if (first + $0u * {{WG}}u < np4) { m[(mb + $1u) * np4 + t$0] = a$0_$1; }
}
