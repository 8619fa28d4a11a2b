{{ENABLE}}
// The last layer fused with the disparity regression: l37 (ConvTranspose3d k3 s2 p1 op1, Cin -> 1,
// gather form of spec §5.3) computed level by level and fed straight into an online soft-argmin over
// the disparity axis (spec §6), so the [2D][H][W] cost volume is never stored. A dispatch covers output
// levels d0 .. d0+nd; the running (max, sum, weighted sum) per pixel lives in `state` between slabs.
// The confidence comes from the same softmax, as in soft_argmin.wgsl: the mode and the first two moments
// about it are in the state too.
//
// Grid: x = chunks of 64 positions (ty, tx) of one parity class, z = parity class (py * 2 + px) of the
// output pixel, so every tap choice is uniform over the workgroup.

struct Params {
    cin: u32, din: u32, hin: u32, win: u32,     // l36 output: [din][cin][hin][win]
    d0: u32, nd: u32, first: u32, last: u32,     // output levels of this slab, first/last slab
    in_off: u32, ho: u32, wo: u32, _p0: u32,     // input window start, cropped output size
}

@group(0) @binding(0) var<uniform> p: Params;
// [din][cin][hin][win] f32, window from element in_off
@group(0) @binding(1) var<storage, read_write> inp: array<{{TI}}>;
// [cin][27] f32: weight[i][0][kd][kh][kw]
@group(0) @binding(2) var<storage, read> wt: array<f32>;
// [1] f32
@group(0) @binding(3) var<storage, read> bias: array<f32>;
// [2 hin][2 win][6] f32 running state: max, sum, d-weighted sum, mode level, first and second moment
// about it
@group(0) @binding(4) var<storage, read_write> state: array<f32>;
// [ho][wo] f32 disparity
@group(0) @binding(5) var<storage, read_write> outp: array<f32>;
// [ho][wo] f32 confidence in [0, 1]
@group(0) @binding(6) var<storage, read_write> conf: array<f32>;

// confidence(s, s1, s2): shaders/confidence.wgsl, appended to this file by the registry

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n = p.hin * p.win;
    let live = wid.x * {{WG}}u + lid < n;
    let t = min(wid.x * {{WG}}u + lid, n - 1u);
    let ty = t / p.win;
    let tx = t % p.win;
    let py = wid.z / 2u;
    let px = wid.z % 2u;
    let y = 2u * ty + py;
    let x = 2u * tx + px;
    let wo2 = 2u * p.win;
    let pix = y * wo2 + x;
    let plane = n;
    // taps per spatial dim: even output -> (t, k=1); odd -> (t, k=2) and (t+1, k=0) when t+1 < n
    let ny = 1u + py;
    let nx = 1u + px;
    let y1ok = ty + 1u < p.hin;
    let x1ok = tx + 1u < p.win;
    var yb = array<u32, 2>(ty, min(ty + 1u, p.hin - 1u));
    var xb = array<u32, 2>(tx, min(tx + 1u, p.win - 1u));
    var ky = array<u32, 2>(1u, 1u);
    if (py == 1u) { ky = array<u32, 2>(2u, 0u); }
    var kx = array<u32, 2>(1u, 1u);
    if (px == 1u) { kx = array<u32, 2>(2u, 0u); }

    var m = -3.4028235e38;
    var s = 0.0;
    var ws = 0.0;
    var a = 0.0;
    var s1 = 0.0;
    var s2 = 0.0;
    if (p.first == 0u) {
        m = state[pix * 6u];
        s = state[pix * 6u + 1u];
        ws = state[pix * 6u + 2u];
        a = state[pix * 6u + 3u];
        s1 = state[pix * 6u + 4u];
        s2 = state[pix * 6u + 5u];
    }
    for (var i = 0u; i < p.nd; i++) {
        let d = p.d0 + i;
        let td = d / 2u;
        var c = bias[0];
        for (var az = 0u; az < 1u + (d & 1u); az++) {
            let iz = td + az;
            if (iz >= p.din) { continue; } // uniform
            var kz = 1u;
            if ((d & 1u) == 1u) { kz = select(0u, 2u, az == 0u); }
            for (var ay = 0u; ay < ny; ay++) {
                let vy = ay == 0u || y1ok;
                for (var ax = 0u; ax < nx; ax++) {
                    let v = vy && (ax == 0u || x1ok);
                    let k = kz * 9u + ky[ay] * 3u + kx[ax];
                    var ib = (iz * p.cin * p.hin + yb[ay]) * p.win + xb[ax] - p.in_off;
                    var acc = 0.0;
                    for (var ci = 0u; ci < p.cin; ci++) {
                        acc += wt[ci * 27u + k] * f32(inp[ib]);
                        ib += plane;
                    }
                    c += select(0.0, acc, v);
                }
            }
        }
        // online softmax of -cost
        let e = -c;
        let mm = max(m, e);
        let sc = exp(m - mm);
        let ee = exp(e - mm);
        if (e > m) {
            // a new mode: rescale the moments to the new max and re-centre them on it (otherwise sc is
            // exactly 1 and nothing needs rescaling)
            let so = s * sc;
            s1 *= sc;
            s2 *= sc;
            let h = a - f32(d);
            s2 = s2 + h * (2.0 * s1 + h * so);
            s1 = s1 + h * so;
            a = f32(d);
        }
        s = s * sc + ee;
        ws = ws * sc + f32(d) * ee;
        let dd = f32(d) - a;
        s1 += dd * ee;
        s2 += dd * dd * ee;
        m = mm;
    }
    if (!live) { return; }
    if (p.last != 0u) {
        if (y < p.ho && x < p.wo) {
            outp[y * p.wo + x] = ws / s;
            conf[y * p.wo + x] = confidence(s, s1, s2);
        }
    } else {
        state[pix * 6u] = m;
        state[pix * 6u + 1u] = s;
        state[pix * 6u + 2u] = ws;
        state[pix * 6u + 3u] = a;
        state[pix * 6u + 4u] = s1;
        state[pix * 6u + 5u] = s2;
    }
}
