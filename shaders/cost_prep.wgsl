// Factored cost-volume conv, step 1 of 2: per-view 2D partial convolutions ("maps").
//
// The cost volume of spec §4 is V[s] = [fL ; shift_s(fR)] (left channels unshifted at every level s,
// right channels shifted right by s with zeros where x < s). A 3x3x3 conv over it splits, tap row kd
// by tap row kd, into a 2D conv of fL, which does not depend on the disparity at all, and a 2D conv of
// fR evaluated at a position shifted by the disparity. So instead of 27 * 2F multiply-adds per output
// element, this kernel computes, once per kd (a dispatch), three 2D maps over the features:
//   sub-map 0 (A):  sum over c, ky, kx of W[o][c][kd][ky][kx]     * fL[c][S*y + ky-1][S*j + kx-1]
//   sub-map 1 (B):  sum over c, ky, kx of W[o][F+c][kd][ky][kx] * fR[c][S*y + ky-1][S*(j-2) + kx-1 - (kd-1)]
//   sub-map 2 (Bp): the same with kx = 2 only
// (zero outside the feature map), and cost_combine.wgsl adds, for every level, the A map at x and the
// B maps at x - d. Bp is subtracted again where the kx = 2 tap leaves the cost volume at its right
// border: there the cost volume is zero padding, but the shifted right view it stands for is not.
//
// Register blocking: each invocation computes XB consecutive map columns times 4*OCB4 output channels;
// weights for excluded taps are packed as zeros. Grid: x = chunks of 64 blocks of the (y, j) plane;
// one dispatch per (kd, sub-map, output-channel block), its weights that block, bound as a uniform
// buffer where it fits one (see deconv3d.wgsl), else as storage.

const OCB4: u32 = {{OCB4}}u;
const XB: u32 = {{XB}}u;
const S: i32 = {{S}};

struct Params {
    feat: u32, cout: u32, hin: u32, win: u32,  // channels per view, output channels, feature map size
    hm: u32, wm: u32, kd: u32, m: u32,         // map height and width, tap row kd (0..2), sub-map
    out_off: u32, ob: u32, _p0: u32, _p1: u32, // ob: output-channel block
}

@group(0) @binding(0) var<uniform> p: Params;
// [2][feat][hin][win] f32: left then right features
@group(0) @binding(1) var<storage, read_write> fin: array<f32>;
// the dispatch's block [feat][9 taps][OCB4] vec4<f32>: `var<uniform> wt: array<vec4<f32>, 4096>` or
// a storage array
{{WDECL}}
// [3 sub][cout][hm][wm] f32 of this kd, window from element out_off
@group(0) @binding(3) var<storage, read_write> maps: array<f32>;

fn store(m: u32, o: u32, y: u32, j: u32, v: f32) {
    if (o < p.cout && j < p.wm) {
        maps[((m * p.cout + o) * p.hm + y) * p.wm + j - p.out_off] = v;
    }
}

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let nxb = (p.wm + XB - 1u) / XB;
    let nblk = p.hm * nxb;
    let blk = min(wid.x * {{WG}}u + lid, nblk - 1u);
    let live = wid.x * {{WG}}u + lid < nblk;
    let x0 = (blk % nxb) * XB;
    let y = blk / nxb;
    let m = p.m;
    let ob = p.ob;
    let plane = p.hin * p.win;
    let wl = i32(p.win) - 1;
    // sub-map 0 reads the left view in place; 1 and 2 the right view, shifted (see above)
    let side = select(1u, 0u, m == 0u);
    let off = select(-2 * S - (i32(p.kd) - 1), 0, m == 0u);

    //@unroll {{XB}} {{OCB4}}
    var a$0_$1 = vec4<f32>(0.0);
    for (var ky = 0; ky < 3; ky++) {
        let yi = i32(y) * S + ky - 1;
        let vy = yi >= 0 && yi < i32(p.hin);
        let row = u32(clamp(yi, 0, i32(p.hin) - 1)) * p.win;
        let xs0 = i32(x0) * S - 1 + off; // input x of row element 0
        //@unroll {{NL}}
        let ok$0 = vy && xs0 + $0 >= 0 && xs0 + $0 <= wl;
        //@unroll {{NL}}
        let ix$0 = row + u32(clamp(xs0 + $0, 0, wl));
        var base = side * p.feat * plane;
        var wb = u32(ky) * 3u * OCB4;
        let wstep = 9u * OCB4;
        for (var ci = 0u; ci < p.feat; ci++) {
            //@unroll {{NL}}
            let r$0 = select(0.0, fin[base + ix$0], ok$0);
            //@unroll 3 {{OCB4}}
            let w$0_$1 = wt[wb + $0u * OCB4 + $1u];
            //@unroll 3 {{XB}} {{OCB4}}
            a$1_$2 += w$0_$2 * r[[$1 * {{S}} + $0]];
            base += plane;
            wb += wstep;
        }
    }
    if (!live) { return; }
    //@unroll {{XB}} {{OCB4}}
    { let o = (ob * OCB4 + $1u) * 4u; let j = x0 + $0u; store(m, o, y, j, a$0_$1.x); store(m, o + 1u, y, j, a$0_$1.y); store(m, o + 2u, y, j, a$0_$1.z); store(m, o + 3u, y, j, a$0_$1.w); }
}
