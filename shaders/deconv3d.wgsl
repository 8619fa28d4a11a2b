{{ENABLE}}
// ConvTranspose3d, kernel 3, stride 2, padding 1, output_padding 1 (output = 2n per dim), in the gather
// form of spec §5.3: even output o = 2t takes input t through tap 1; odd o = 2t+1 takes input t through
// tap 2 and input t+1 through tap 0 (when t+1 < n). No multiply-by-zero taps. Bias and a fused epilogue
// (CCVNorm where the layer has it, ReLU, then skip add; or the skip read from the output itself, for in-place accumulation).
//
// One dispatch per output-channel block (p.ob), parity of the output slice (z) and (y, x) parity
// class (p.cls): grid x = chunks of blocks of (ty, tx) input positions, y = the slab's output
// slices of that parity. Every tap choice depends only on the dispatch, and each invocation computes
// XB outputs of the class along x (x = 2 (tx0 + j) + px) times 4*OCB4 channels, loading XB+1 inputs per
// channel and tap row: register blocking unrolled by the host.
//
// The weights of one dispatch are its own block, [cin][z taps][y taps][x taps][OCB4] vec4s (taps in the
// order: tap 1 for an even output, taps 2 then 0 for an odd one), bound as a uniform buffer where it
// fits one (llvmpipe loads a uniform-buffer element with one scalar load where a storage-buffer load
// takes a bounds-checked branch per component: the kernel ran 1.6-2x as fast), else as storage.
//
// Tensors are D-major: [D][C][H][W] f32; bindings may be windows starting at element *_off.
const OCB4: u32 = {{OCB4}}u;
const XB: u32 = {{XB}}u;

struct Params {
    cin: u32, cout: u32, din: u32, hin: u32,
    win: u32, dout: u32, hout: u32, wout: u32,
    z0: u32, ob: u32, flags: u32, in_off: u32,      // z0: the dispatch's first output slice; ob: its channel block
    out_off: u32, skip_off: u32, cls: u32, nw: u32, // flags: bit0 ReLU, bit1 skip add, bit2 skip add from outp
}                                                   // itself; cls: 2 py + px; nw: CCVNorm mask words

@group(0) @binding(0) var<uniform> p: Params;
// [Din][Cin][Hin][Win] f32, window from element in_off
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
// the dispatch's weight block (see above): `var<uniform> wt: array<vec4<f32>, 4096>` or a storage array
{{WDECL}}
// [cout padded] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [Dout][Cout][Hout][Wout] f32, window from skip_off
@group(0) @binding(4) var<storage, read_write> skip: array<{{TO}}>;
// [Dout][Cout][Hout][Wout] f32, window from out_off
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
    if ((p.flags & 4u) != 0u) { v += f32(outp[idx - p.out_off]); }
    outp[idx - p.out_off] = to_out(v);
}

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let nxb = (p.win + XB - 1u) / XB;
    let nblk = p.hin * nxb;
    let live = wid.x * {{WG}}u + lid < nblk;
    let blk = min(wid.x * {{WG}}u + lid, nblk - 1u);
    let ty = blk / nxb;
    let tx0 = (blk % nxb) * XB;
    let ob = p.ob;
    let py = p.cls / 2u;
    let px = p.cls % 2u;
    let z = p.z0 + 2u * wid.y;
    let plane = p.hin * p.win;
    let wl = p.win - 1u;

    //@unroll {{XB}} {{OCB4}}
    var a$0_$1 = vec4<f32>(0.0);
    for (var az = 0u; az < 1u + (z & 1u); az++) {
        let iz = z / 2u + az;
        if (iz >= p.din) { continue; } // uniform: z is the workgroup's slice
        for (var ay = 0u; ay < 1u + py; ay++) {
            let iy = ty + ay;
            let vy = iy < p.hin;
            let row = (iz * p.cin * p.hin + min(iy, p.hin - 1u)) * p.win - p.in_off;
            //@unroll {{NL}}
            let ok$0 = vy && tx0 + $0u <= wl;
            //@unroll {{NL}}
            var ix$0 = row + min(tx0 + $0u, wl);
            // the block's taps per input channel: (1 + z odd) (1 + py) (1 + px), OCB4 vec4s each
            var wb = (az * (1u + py) + ay) * (1u + px) * OCB4;
            let wstep = (1u + (z & 1u)) * (1u + py) * (1u + px) * OCB4;
            for (var ci = 0u; ci < p.cin; ci++) {
                //@unroll {{NL}}
                let r$0 = select(0.0, f32(inp[ix$0]), ok$0);
                if (px == 0u) {
                    //@unroll {{OCB4}}
                    let w$0 = wt[wb + $0u];
                    //@unroll {{XB}} {{OCB4}}
                    a$0_$1 += w$1 * r$0;
                } else {
                    //@unroll {{OCB4}}
                    let u$0 = wt[wb + $0u];
                    //@unroll {{OCB4}}
                    let v$0 = wt[wb + OCB4 + $0u];
                    //@unroll {{XB}} {{OCB4}}
                    a$0_$1 += u$1 * r$0 + v$1 * r[[$0 + 1]];
                }
                //@unroll {{NL}}
                ix$0 += plane;
                wb += wstep;
            }
        }
    }
    if (!live) { return; }
    let npos = p.hout * p.wout;
    let obase = (z * p.cout) * npos + (2u * ty + py) * p.wout + px;
    // the epilogue as one loop body over a private array of the accumulators (see conv3d.wgsl)
    var acc: array<vec4<f32>, XB * OCB4>;
    //@unroll {{XB}} {{OCB4}}
    acc[$0u * OCB4 + $1u] = a$0_$1;
    // channels outside, positions inside (see conv3d.wgsl): the per-(channel, level) CCVNorm tables
    // once per channel
    for (var oo = 0u; oo < 4u * OCB4; oo++) {
        let o = ob * OCB4 * 4u + oo;
        if (o >= p.cout) { break; }
        var t = mat2x4<f32>();
        if (FUSED == 1u) { t = ccv_t(o, z, p.dout); }
        for (var xi = 0u; xi < XB; xi++) {
            if (tx0 + xi > wl) { break; }
            let x = 2u * (tx0 + xi) + px;
            store(o, obase + 2u * (tx0 + xi) + o * npos, acc[xi * OCB4 + oo / 4u][oo % 4u], (2u * ty + py) * p.wout + x, z, t);
        }
    }
}
