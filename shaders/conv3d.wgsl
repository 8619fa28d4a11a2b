{{ENABLE}}
// Conv3d, kernel 3x3x3, stride S (1 or 2), zero padding 1, gather form (spec §5.3), with bias and a
// fused epilogue (CCVNorm where the layer has it, ReLU, then skip add). With COST = 1 the input is the feature pair and the cost volume
// of spec §4 is gathered on the fly, so the 64-channel volume is never stored.
//
// Register blocking: each invocation computes XB consecutive x positions times 4*OCB4 output channels.
// Per input channel and (kd, kh) it loads one row segment of NL = (XB-1)*S+3 values and 3*OCB4 weight
// vectors, and does 3*XB*4*OCB4 multiply-adds. Loops over x, taps and channels are unrolled by the
// host's preprocessor (`//@unroll`), so accumulators stay in registers.
//
// Grid: x = chunks of 64 blocks of the output (y, x) plane, y = output slice of the dispatch; one
// dispatch per output-channel block (p.ob). Control flow depends only on the workgroup (per-lane
// conditions are selects on clamped addresses), so weight loads are uniform. The dispatch's weights
// are its block, bound as a uniform buffer where it fits one (see deconv3d.wgsl), else as storage.
//
// Tensors are D-major: [D][C][H][W] f32. A dispatch covers output slices z0 .. z0+nz; every binding may
// be a window of its tensor that starts at element *_off.

const COST: u32 = {{COST}}u;
const OCB4: u32 = {{OCB4}}u;
const XB: u32 = {{XB}}u;
const S: i32 = {{S}};

struct Params {
    cin: u32, cout: u32, din: u32, hin: u32,
    win: u32, dout: u32, hout: u32, wout: u32,
    stride: u32, z0: u32, nz: u32, flags: u32,     // flags: bit0 ReLU, bit1 skip add, bit2 ReLU after the add
    in_off: u32, out_off: u32, skip_off: u32, feat: u32, // feat: channels per view (COST only)
    ob: u32, nw: u32, _p1: u32, _p2: u32,         // ob: output-channel block; nw: CCVNorm mask words
}

@group(0) @binding(0) var<uniform> p: Params;
// [Din][Cin][Hin][Win] f32, window from element in_off; COST: features [2][feat][Hin][Win], left then right
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
// the block's weights, [Cin][27][OCB4] vec4<f32> (output channels past cout zero):
// `var<uniform> wt: array<vec4<f32>, 4096>` or a storage array
{{WDECL}}
// [cout padded] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from element skip_off (read only when flags bit1)
@group(0) @binding(4) var<storage, read_write> skip: array<{{TO}}>;
// [Dout][Cout][Hout][Wout] f32, window from element out_off
@group(0) @binding(5) var<storage, read_write> outp: array<{{TO}}>;
// CCVNorm epilogue (bindings 6, 7) or the identity
{{CCV}}

const FUSED: u32 = {{CCVON}}u;

// FUSED: 1 with the CCVNorm lookup, 0 without. The epilogue runs in a loop over this invocation's
// outputs (see the end of main), so its code, the lookup's included, exists once.
// `t`: the per-(channel, level) part of the lookup (ccv_t), loaded once per channel by the caller.
fn store(o: u32, idx: u32, a: f32, cell: u32, z: u32, t: mat2x4<f32>) {
    var v = a + bias[o];
    if (FUSED == 1u) { v = ccv_tx(v, t, o, z, cell, p.cout, p.dout, p.nw); }
    if ((p.flags & 1u) != 0u) { v = max(v, 0.0); }
    if ((p.flags & 2u) != 0u) { v += f32(skip[idx - p.skip_off]); }
    if ((p.flags & 4u) != 0u) { v = max(v, 0.0); }
    outp[idx - p.out_off] = to_out(v);
}

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let nxb = (p.wout + XB - 1u) / XB;
    let nblk = p.hout * nxb;
    let blk = min(wid.x * {{WG}}u + lid, nblk - 1u);
    let live = wid.x * {{WG}}u + lid < nblk;
    let x0 = (blk % nxb) * XB;
    let y = blk / nxb;
    let z = p.z0 + wid.y;
    let ob = p.ob;
    let plane = p.hin * p.win;
    let wl = i32(p.win) - 1;

    //@unroll {{XB}} {{OCB4}}
    var a$0_$1 = vec4<f32>(0.0);
    for (var kd = 0; kd < 3; kd++) {
        let zi = i32(z) * S + kd - 1;
        if (zi < 0 || zi >= i32(p.din)) { continue; } // uniform: z is the workgroup's slice
        for (var kh = 0; kh < 3; kh++) {
            let yi = i32(y) * S + kh - 1;
            let vy = yi >= 0 && yi < i32(p.hin);
            let row = u32(clamp(yi, 0, i32(p.hin) - 1)) * p.win;
            let xs0 = i32(x0) * S - 1; // input x of row element 0
            //@unroll {{NL}}
            let ok$0 = vy && xs0 + $0 >= 0 && xs0 + $0 <= wl;
            //@unroll {{NL}}
            let ix$0 = row + u32(clamp(xs0 + $0, 0, wl));
            var base = 0u;
            if (COST == 0u) { base = u32(zi) * p.cin * plane - p.in_off; }
            var wb = u32(kd * 9 + kh * 3) * OCB4;
            let wstep = 27u * OCB4;
            let nleft = select(p.cin, p.feat, COST == 1u);
            for (var ci = 0u; ci < nleft; ci++) {
                //@unroll {{NL}}
                let r$0 = select(0.0, f32(inp[base + ix$0]), ok$0);
                //@unroll 3 {{OCB4}}
                let w$0_$1 = wt[wb + $0u * OCB4 + $1u];
                //@unroll 3 {{XB}} {{OCB4}}
                a$1_$2 += w$0_$2 * r[[$1 * {{S}} + $0]];
                base += plane;
                wb += wstep;
            }
            if (COST == 1u) {
                // right-view channels: the same row shifted left by the disparity zi (0 where x < d)
                let xr0 = xs0 - zi;
                //@unroll {{NL}}
                let okr$0 = ok$0 && xr0 + $0 >= 0;
                //@unroll {{NL}}
                let ixr$0 = row + u32(clamp(xr0 + $0, 0, wl));
                for (var ci = p.feat; ci < p.cin; ci++) {
                    //@unroll {{NL}}
                    let r$0 = select(0.0, f32(inp[base + ixr$0]), okr$0);
                    //@unroll 3 {{OCB4}}
                    let w$0_$1 = wt[wb + $0u * OCB4 + $1u];
                    //@unroll 3 {{XB}} {{OCB4}}
                    a$1_$2 += w$0_$2 * r[[$1 * {{S}} + $0]];
                    base += plane;
                    wb += wstep;
                }
            }
        }
    }
    if (!live) { return; }
    let npos = p.hout * p.wout;
    let obase = (z * p.cout) * npos + y * p.wout + x0;
    // The accumulators go through a private array so that the epilogue is one loop body instead of
    // XB * 4 * OCB4 inlined copies: with the copies, llvmpipe's JIT spent seconds on each variant
    // (measured with examples/profile.rs --first-use), for no gain at run time.
    var acc: array<vec4<f32>, XB * OCB4>;
    //@unroll {{XB}} {{OCB4}}
    acc[$0u * OCB4 + $1u] = a$0_$1;
    // channels outside, positions inside: a fused CCVNorm's per-(channel, level) tables are read once per
    // channel (z is the workgroup's level), only its per-cell part once per output
    for (var oo = 0u; oo < 4u * OCB4; oo++) {
        let o = ob * OCB4 * 4u + oo;
        if (o >= p.cout) { break; }
        var t = mat2x4<f32>();
        if (FUSED == 1u) { t = ccv_t(o, z, p.dout); }
        for (var xi = 0u; xi < XB; xi++) {
            if (x0 + xi >= p.wout) { break; }
            store(o, obase + xi + o * npos, acc[xi * OCB4 + oo / 4u][oo % 4u], y * p.wout + x0 + xi, z, t);
        }
    }
}
