#!/usr/bin/env python3
"""Generate the committed golden fixtures under tests/fixtures/ (deterministic, seeded).

    python3 tools/make_fixtures.py            # regenerate everything
    python3 tools/make_fixtures.py --check    # regenerate into a temp dir and compare with the committed files

Layout (see tests/fixtures/README.md for the full description):
    tests/fixtures/<variant>/weights.safetensors
    tests/fixtures/<variant>/inputs_<H>x<W>.safetensors     left_rgb, right_rgb [1,3,H,W]; left_sd, right_sd [1,1,H,W]
    tests/fixtures/<variant>/expected_<H>x<W>.safetensors   disparity [1,1,H,W]; NAME.shape / NAME.idx / NAME.val

Expected outputs are computed with tools/reference/ccvnorm_ref.py in float64 (weights and inputs are the stored
float32 values, cast exactly), then stored as float32.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools" / "reference"))
sys.path.insert(0, str(ROOT / "tools"))
import ccvnorm_ref as R  # noqa: E402
from convert_checkpoint import detect_variant, save_safetensors  # noqa: E402

FIXDIR = ROOT / "tests" / "fixtures"

FULL = dict(F=32, c1=32, c2=64, c3=128, maxdisp=192)
REDUCED = dict(F=16, c1=16, c2=24, c3=32, maxdisp=192)
VARIANTS = OrderedDict([
    ("categorical_hier", FULL),
    ("gcnet", REDUCED),
    ("categorical", REDUCED),
    ("continuous", REDUCED),
])
SIZES = [(64, 128), (50, 90)]

WEIGHT_SEED = {"categorical_hier": 1001, "gcnet": 1002, "categorical": 1003, "continuous": 1004}
INPUT_SEED = {(64, 128): 2001, (50, 90): 2002}
SAMPLE_SEED = 3001          # rng = default_rng([SAMPLE_SEED, variant_index, size_index])
N_SAMPLES = 256             # per captured intermediate: N = min(numel, N_SAMPLES) (4096 would exceed 20 MB)

SD_CHANNEL_SCALE = 1.0 / 64.0   # conv1 weights of the sparse-disparity input channel are scaled by this
L37_TARGET_MAXPROB = 0.15       # l37 weights are scaled so the mean softmax max-probability is about this

# acceptance thresholds (per fixture, over the H x W output)
MIN_DISP_RANGE = 20.0
MIN_DISP_STD = 4.0
MAX_MEAN_MAXPROB = 0.3
MAX_FRAC_SATURATED = 0.05   # fraction of pixels whose max-probability exceeds 0.9


# ----------------------------------------------------------------------------------------------------------
# random weights
# ----------------------------------------------------------------------------------------------------------

def init_weights(model: R.CCVNormRef, seed: int) -> "OrderedDict[str, torch.Tensor]":
    """Deterministic random float32 state_dict for `model` (numpy PCG64; independent of torch's RNG)."""
    rng = np.random.default_rng(seed)
    sd = OrderedDict((k, v.clone()) for k, v in model.state_dict().items())

    def U(shape, lo, hi):
        return torch.from_numpy(rng.uniform(lo, hi, size=shape).astype(np.float32))

    def N(shape, std):
        return torch.from_numpy((rng.standard_normal(size=shape) * std).astype(np.float32))

    for mname, mod in model.named_modules():
        p = mname + "." if mname else ""
        if isinstance(mod, (R.CategoricalHierCCVNorm, R.CategoricalCCVNorm, R.ContinuousCCVNorm)):
            for pname, par in mod.named_parameters(recurse=False):
                shape = tuple(par.shape)
                weight_like = pname in ("catcbn_weight_weight", "catcbn_bias_weight", "catcbn_weight",
                                        "invalid_weight", "weight")
                sd[p + pname] = U(shape, 0.5, 1.5) if weight_like else U(shape, -0.2, 0.2)
            sd[p + "running_mean"] = U((mod.C,), -0.2, 0.2)
            sd[p + "running_var"] = U((mod.C,), 0.5, 1.5)
            if isinstance(mod, R.ContinuousCCVNorm):
                n = mod.C * mod.Dc
                # gamma = w * P + b with P up to ~400 px: keep gamma O(1)
                sd[p + "gamma_conv.weight"] = U((n, 1, 1, 1), -0.005, 0.005)
                sd[p + "gamma_conv.bias"] = U((n,), 0.5, 1.5)
                sd[p + "beta_conv.weight"] = U((n, 1, 1, 1), -0.002, 0.002)
                sd[p + "beta_conv.bias"] = U((n,), -0.2, 0.2)
        elif isinstance(mod, (R.BatchNorm2dInfer, R.BatchNorm3dInfer)):
            c = mod.num_features
            sd[p + "weight"] = U((c,), 0.5, 1.5)
            sd[p + "bias"] = U((c,), -0.2, 0.2)
            sd[p + "running_mean"] = U((c,), -0.2, 0.2)
            sd[p + "running_var"] = U((c,), 0.5, 1.5)
        elif isinstance(mod, torch.nn.ConvTranspose3d):
            cin = mod.in_channels
            # stride-2 transposed conv: on average 27/8 taps per input channel reach an output voxel
            std = np.sqrt(2.0 / (cin * 27.0 / 8.0))
            sd[p + "weight"] = N(tuple(mod.weight.shape), std)
            sd[p + "bias"] = U((mod.out_channels,), -0.1, 0.1)
        elif isinstance(mod, (torch.nn.Conv2d, torch.nn.Conv3d)):
            if ".gamma_conv" in mname or ".beta_conv" in mname:
                continue  # handled with their CCVNorm
            fan_in = mod.in_channels * int(np.prod(mod.kernel_size))
            gain = 1.0
            if mname.endswith(".conv2") and ".block1." in mname:
                gain = 0.5  # keep the 8 residual additions from growing the 2D activations
            w = N(tuple(mod.weight.shape), gain * np.sqrt(2.0 / fan_in))
            if mname == "layer2d.conv1.0" and mod.in_channels == 4:
                w[:, 3] *= np.float32(SD_CHANNEL_SCALE)  # disparity channel is in px (up to ~400)
            sd[p + "weight"] = w
            if mod.bias is not None:
                sd[p + "bias"] = U((mod.out_channels,), -0.1, 0.1)
    for k, v in sd.items():
        if k.endswith("num_batches_tracked"):
            sd[k] = torch.tensor(0, dtype=torch.int64)
        else:
            assert v.dtype == torch.float32, k
            sd[k] = v.contiguous()
    return sd


# ----------------------------------------------------------------------------------------------------------
# random inputs
# ----------------------------------------------------------------------------------------------------------

def smooth_noise(rng, h, w, sigma):
    """White noise low-passed with a Gaussian (FFT, periodic), scaled to zero mean, unit std."""
    x = rng.standard_normal((h, w))
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    filt = np.exp(-2.0 * (np.pi * sigma) ** 2 * (fy ** 2 + fx ** 2))
    y = np.real(np.fft.ifft2(np.fft.fft2(x) * filt))
    return (y - y.mean()) / (y.std() + 1e-12)


def make_rgb(rng, h, w):
    """Left/right RGB in [0,1]: multi-scale smooth texture; right(y, x) = left-texture(y, x + d(y))."""
    dmax = 48
    wext = w + dmax
    chans = []
    for _ in range(3):
        t = 0.6 * smooth_noise(rng, h, wext, 6.0) + 0.3 * smooth_noise(rng, h, wext, 2.0) \
            + 0.1 * smooth_noise(rng, h, wext, 0.7)
        chans.append(t)
    tex = np.stack(chans)                       # [3, h, wext]
    tex = 0.5 + 0.18 * tex
    left = tex[:, :, :w]
    d_row = np.round(8 + 32 * np.arange(h) / max(h - 1, 1)).astype(int)   # full-res px, 8..40
    right = np.stack([tex[:, y, d_row[y]: d_row[y] + w] for y in range(h)], axis=1)
    right = right + 0.02 * rng.standard_normal(right.shape)                # sensor noise
    left = np.clip(left, 0.0, 1.0).astype(np.float32)[None]
    right = np.clip(right, 0.0, 1.0).astype(np.float32)[None]
    return left, right


def f32(x):
    return np.float32(x)


def make_left_sd(rng, h, w):
    """Left sparse disparity with the spec's edge cases (§7.1, §15.4, §16). Returns ([1,1,h,w] f32, notes)."""
    assert h >= 48 and w >= 88
    sd = np.zeros((h, w), np.float32)
    density = 0.18
    mask = rng.random((h, w)) < density
    vals = (191.0 * (1.0 - rng.random((h, w)))).astype(np.float32)        # (0, 191]
    vals = np.maximum(vals, f32(1e-3))
    sd[mask] = vals[mask]
    # ~3% of valid pixels: exact odd integers (binless)
    ys, xs = np.nonzero(mask)
    sel = rng.random(ys.size) < 0.03
    sd[ys[sel], xs[sel]] = (2 * rng.integers(0, 95, size=sel.sum()) + 1).astype(np.float32)
    # ~1%: even integers (bin centres) and half-integers
    sel = rng.random(ys.size) < 0.01
    sd[ys[sel], xs[sel]] = (2 * rng.integers(0, 96, size=sel.sum())).astype(np.float32) + 0.0
    sd[ys[sel], xs[sel]] = np.where(sd[ys[sel], xs[sel]] == 0, f32(2.0), sd[ys[sel], xs[sel]])

    notes = {}
    if (h, w) == (64, 128):
        empty = (32, 96)      # 32x32 aligned block with no valid pixel (all levels invalid)
        binless32 = (0, 0)    # 32x32 aligned block whose valid pixels are all binless (M32 all-zero)
    else:
        empty = (0, 32)
        binless32 = (0, 0)
    ey, ex = empty
    sd[ey:ey + 32, ex:ex + 32] = 0.0
    notes["empty_32x32_block_rows_cols"] = (ey, ex)
    by, bx = binless32
    blk = sd[by:by + 32, bx:bx + 32]
    m = blk > 0
    odd = (2 * rng.integers(0, 96, size=blk.shape) + 1).astype(np.float32)      # odd integers 1..191
    big = np.array([383.0, 383.5, 400.5, 512.0, 1000.25], np.float32)[rng.integers(0, 5, size=blk.shape)]
    blk[m] = np.where(rng.random(blk.shape) < 0.8, odd, big)[m]
    blk[0, 0], blk[0, 2], blk[1, 1] = 1.0, 3.0, 77.0
    blk[2, 3] = 5.0
    notes["binless_32x32_block_rows_cols"] = (by, bx)

    # fixed special pixels in the normal region (outside both blocks), rows 32.. / cols 96.. (64x128) or
    # rows 32..47 (50x90)
    ry, rx = 36, 4
    specials = [
        (ry + 0, rx + 0, 5.0),                       # exactly 5.0 px (odd integer: binless)
        (ry + 0, rx + 9, 1.0), (ry + 1, rx + 13, 3.0), (ry + 2, rx + 17, 77.0),
        (ry + 3, rx + 21, 191.0),                    # odd integers
        (ry + 0, rx + 25, 383.0), (ry + 1, rx + 29, 400.5), (ry + 2, rx + 33, 1000.0),  # >= 383: binless
        (ry + 3, rx + 37, 382.75), (ry + 0, rx + 41, 250.5), (ry + 1, rx + 45, 192.0),  # valid bins >= 96
        (ry + 2, rx + 49, float(np.nextafter(f32(5.0), f32(0.0)))),   # just below 5: bin 2
        (ry + 3, rx + 53, float(np.nextafter(f32(5.0), f32(10.0)))),  # just above 5: bin 3
        (ry + 0, rx + 57, float(np.nextafter(f32(1.0), f32(0.0)))),   # just below 1: bin 0
        (ry + 1, rx + 61, float(np.nextafter(f32(77.0), f32(100.0)))),  # just above 77: bin 39
        (ry + 2, rx + 65, 0.5), (ry + 3, rx + 69, 2.0), (ry + 0, rx + 73, 190.0),
    ]
    for y, x, v in specials:
        if y < h and x < w:
            sd[y, x] = np.float32(v)
    notes["special_pixels"] = [(y, x, float(np.float32(v))) for y, x, v in specials if y < h and x < w]

    # aligned 4x4 cells holding several distinct disparities (multi-hot at every level)
    multi = [
        (40, 8, [10.25, 50.75, 120.125, 180.875]),
        (40, 12, [2.0, 4.0, 6.0, 8.0]),          # adjacent 2-px bins: 2 entries at level 4
        (44, 16, [0.25, 7.5, 8.5, 15.5]),        # straddle the level-4 8-px bin edge at 7
        (44, 20, [30.5, 31.5, 33.0, 63.5]),
    ]
    for y, x, vs in multi:
        sd[y:y + 4, x:x + 4] = 0.0
        for i, v in enumerate(vs):
            sd[y + (i // 2) * 2, x + (i % 2) * 2 + (i // 2)] = np.float32(v)
    notes["multi_hot_4x4_cells"] = [(y, x) for y, x, _ in multi]

    # aligned 4x4 cell whose only valid pixels are odd integers (all-zero condition at level 4 only)
    cy, cx = 40, 28
    sd[cy:cy + 4, cx:cx + 4] = 0.0
    sd[cy, cx], sd[cy + 1, cx + 2], sd[cy + 3, cx + 3], sd[cy + 2, cx] = 5.0, 77.0, 13.0, 3.0
    notes["binless_4x4_cell"] = (cy, cx)

    # self-checks of the edge cases
    assert not (sd[ey:ey + 32, ex:ex + 32] > 0).any()
    b = sd[by:by + 32, bx:bx + 32]
    bv = b[b > 0]
    assert bv.size > 0 and np.all((bv >= 383) | ((bv == np.round(bv)) & (np.round(bv) % 2 == 1)))
    c = sd[cy:cy + 4, cx:cx + 4]
    assert np.all(c[c > 0] % 2 == 1)
    return sd[None, None].copy(), notes


def make_right_sd(rng, h, w):
    sd = np.zeros((h, w), np.float32)
    mask = rng.random((h, w)) < 0.15
    vals = (191.0 * (1.0 - rng.random((h, w)))).astype(np.float32)
    sd[mask] = np.maximum(vals[mask], f32(1e-3))
    ys, xs = np.nonzero(mask)
    sel = rng.random(ys.size) < 0.03
    sd[ys[sel], xs[sel]] = (2 * rng.integers(0, 95, size=sel.sum()) + 1).astype(np.float32)
    sd[h // 2, w // 2] = 5.0
    sd[h // 2, w // 2 + 3] = 400.5
    return sd[None, None].copy()


def make_inputs(h, w):
    rng = np.random.default_rng(INPUT_SEED[(h, w)])
    lrgb, rrgb = make_rgb(rng, h, w)
    lsd, notes = make_left_sd(rng, h, w)
    rsd = make_right_sd(rng, h, w)
    inputs = OrderedDict(left_rgb=lrgb, right_rgb=rrgb, left_sd=lsd, right_sd=rsd)
    return OrderedDict((k, torch.from_numpy(np.ascontiguousarray(v))) for k, v in inputs.items()), notes


# ----------------------------------------------------------------------------------------------------------
# run + statistics
# ----------------------------------------------------------------------------------------------------------

def run(model, inputs, capture=True):
    cap = {} if capture else None
    disp = R.forward(model, inputs["left_rgb"], inputs["right_rgb"], inputs["left_sd"], inputs["right_sd"], cap)
    return disp, cap


def softmax_stats(l37_raw, h, w):
    """mean max-probability and disparity of softmax(-c) over the H x W output region."""
    c = l37_raw[:, 0, :, :h, :w].double()
    p = torch.softmax(-c, dim=1)
    d = torch.arange(c.shape[1], dtype=c.dtype).view(1, -1, 1, 1)
    disp = (p * d).sum(1)
    mp = p.max(dim=1).values
    return mp.mean().item(), disp, (mp > 0.9).double().mean().item()


def round_sig(x, digits=2):
    return float("%.*g" % (digits, x))


def calibrate_convs(model: R.CCVNormRef, sd, inputs):
    """LSUV-style: walk the network once (float32, on `inputs`) and rescale every conv's weight by a scalar,
    rounded to 2 significant digits, so that its output minus bias has RMS ~1 given the already-rescaled
    layers before it. Keeps activations O(1) although running statistics are random (not data-matched).
    The continuous CCVNorm's 1x1 gamma/beta convs are not touched. Returns (new state_dict, scales)."""
    model.load_state_dict(sd)
    scales = OrderedDict()
    handles = []

    def hook(name):
        def fn(mod, args, out):
            if name in scales:
                return None
            b = mod.bias.detach().view(1, -1, *([1] * (out.dim() - 2))) if mod.bias is not None else 0.0
            rms = float(torch.sqrt(((out - b) ** 2).mean()))
            s = round_sig(1.0 / rms)
            scales[name] = s
            with torch.no_grad():
                mod.weight.mul_(s)
            return (out - b) * s + b
        return fn

    for name, mod in model.named_modules():
        if isinstance(mod, (torch.nn.Conv2d, torch.nn.Conv3d, torch.nn.ConvTranspose3d)) \
                and not (name.endswith(".gamma_conv") or name.endswith(".beta_conv")):
            handles.append(mod.register_forward_hook(hook(name)))
    try:
        run(model, inputs, capture=False)
    finally:
        for h in handles:
            h.remove()
    new = OrderedDict()
    for k, v in sd.items():
        mname = k.rsplit(".", 1)[0]
        if k.endswith(".weight") and mname in scales:
            new[k] = (v * np.float32(scales[mname])).contiguous()
        else:
            new[k] = v
    return new, scales


def make_weights(variant, widths, calib_inputs, l37_scale=1.0):
    """Kaiming-like random weights, LSUV-rescaled on the calibration inputs, l37 weights times l37_scale."""
    model = R.build_model(variant, **widths)
    sd = init_weights(model, WEIGHT_SEED[variant])
    sd, scales = calibrate_convs(model, sd, calib_inputs)
    if l37_scale != 1.0:
        sd["layer3d.l37.weight"] = (sd["layer3d.l37.weight"] * np.float32(l37_scale)).contiguous()
    return sd, scales


def tune_l37_scale(variant, widths, inputs_by_size):
    """Pick the l37 weight scale (l37 is linear; its bias cancels in the softmax) so that the mean
    max-probability over all sizes is about L37_TARGET_MAXPROB. Done in float32 with scale 1."""
    model = R.build_model(variant, **widths)
    sd, _ = make_weights(variant, widths, inputs_by_size[SIZES[0]])
    model.load_state_dict(sd)
    raws = []
    for (h, w), inp in inputs_by_size.items():
        _, cap = run(model, inp)
        b = model.layer3d.l37.bias.detach()
        raws.append(((cap["l37"] - b.view(1, -1, 1, 1, 1)).double(), h, w))

    def mean_maxprob(s):
        return float(np.mean([softmax_stats(a * s, h, w)[0] for a, h, w in raws]))

    lo, hi = np.log(1e-4), np.log(1e2)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mean_maxprob(np.exp(mid)) < L37_TARGET_MAXPROB:
            lo = mid
        else:
            hi = mid
    s = float(np.exp(0.5 * (lo + hi)))
    # round to 3 significant digits so the README number reproduces exactly
    return float("%.3g" % s)


def activation_report(cap):
    return {k: (float(v.abs().mean()), float(v.std()), float(v.abs().max())) for k, v in cap.items()}


def sample_capture(cap, rng):
    out = OrderedDict()
    for name in R.CAPTURE_NAMES:
        t = cap[name].detach().double().contiguous()
        flat = t.reshape(-1)
        n = min(flat.numel(), N_SAMPLES)
        idx = np.sort(rng.choice(flat.numel(), size=n, replace=False)).astype(np.int64)
        out[name + ".shape"] = torch.tensor(list(t.shape), dtype=torch.int64)
        out[name + ".idx"] = torch.from_numpy(idx)
        out[name + ".val"] = flat[torch.from_numpy(idx)].to(torch.float32)
    return out


def du(path):
    total = 0
    for dp, _, fns in os.walk(path):
        for fn in fns:
            total += os.path.getsize(os.path.join(dp, fn))
    return total


def generate(outdir: Path, verbose=True):
    outdir.mkdir(parents=True, exist_ok=True)
    inputs_by_size = OrderedDict()
    notes_by_size = {}
    for h, w in SIZES:
        inputs_by_size[(h, w)], notes_by_size[(h, w)] = make_inputs(h, w)
    summary = []
    for vi, (variant, widths) in enumerate(VARIANTS.items()):
        vdir = outdir / variant
        vdir.mkdir(parents=True, exist_ok=True)
        scale = tune_l37_scale(variant, widths, inputs_by_size)
        model = R.build_model(variant, **widths)
        sd32, conv_scales = make_weights(variant, widths, inputs_by_size[SIZES[0]], scale)
        info = detect_variant(sd32)
        assert info["variant"] == variant, info
        meta = dict(variant=variant, seed=WEIGHT_SEED[variant], l37_scale=scale, **widths)
        save_safetensors(sd32, str(vdir / "weights.safetensors"), meta)
        model.load_state_dict(sd32)
        model32 = R.build_model(variant, **widths)
        model32.load_state_dict(sd32)
        model = model.double().eval()
        if verbose:
            print("[%s] widths %s, weight seed %d, l37 scale %g" % (variant, widths, WEIGHT_SEED[variant], scale))
        for si, ((h, w), inp) in enumerate(inputs_by_size.items()):
            tag = "%dx%d" % (h, w)
            save_safetensors(inp, str(vdir / ("inputs_%s.safetensors" % tag)),
                             dict(H=h, W=w, seed=INPUT_SEED[(h, w)]))
            disp, cap = run(model, inp)                         # float64 throughout
            rng = np.random.default_rng([SAMPLE_SEED, vi, si])
            exp = OrderedDict(disparity=disp.to(torch.float32).contiguous())
            exp.update(sample_capture(cap, rng))
            hp, wp = R.padded_size(h, w)
            save_safetensors(exp, str(vdir / ("expected_%s.safetensors" % tag)),
                             dict(variant=variant, H=h, W=w, Hp=hp, Wp=wp, n_samples=N_SAMPLES,
                                  sample_seed="[%d,%d,%d]" % (SAMPLE_SEED, vi, si)))
            mp, _, sat = softmax_stats(cap["l37"], h, w)
            # how far a float32 PyTorch run of the same model lands from the float64 expected values
            disp32, cap32 = run(model32, inp)
            err32 = float((disp32.double() - disp).abs().max())
            rel32 = max(float((cap32[n].double() - cap[n]).abs().max() / cap[n].abs().max().clamp_min(1e-30))
                        for n in R.CAPTURE_NAMES)
            d = disp.double()
            st = dict(variant=variant, size=tag, dmin=d.min().item(), dmax=d.max().item(),
                      dmean=d.mean().item(), dstd=d.std().item(), maxprob=mp, saturated=sat,
                      dp1=float(np.percentile(d.numpy(), 1)), dp99=float(np.percentile(d.numpy(), 99)),
                      err32=err32, rel32=rel32, l37_scale=scale, seed=WEIGHT_SEED[variant],
                      widths=dict(widths), nkeys=len(sd32))
            summary.append(st)
            if verbose:
                print("  %s: disparity min %.2f p1 %.2f mean %.2f p99 %.2f max %.2f std %.2f px; "
                      "mean max-prob %.3f, pixels with max-prob > 0.9: %.2f%%"
                      % (tag, st["dmin"], st["dp1"], st["dmean"], st["dp99"], st["dmax"], st["dstd"], mp,
                         100 * sat))
                print("    float32 PyTorch vs float64: disparity max |err| %.2e px, worst intermediate "
                      "max|err|/max|x| %.2e" % (err32, rel32))
                act = activation_report(cap)
                print("    activations |x| mean / std / max: " + ", ".join(
                    "%s %.2f/%.2f/%.1f" % (k, *act[k]) for k in R.CAPTURE_NAMES if k != "l37"))
            ok = (st["dmax"] - st["dmin"] >= MIN_DISP_RANGE and st["dstd"] >= MIN_DISP_STD
                  and mp <= MAX_MEAN_MAXPROB and sat <= MAX_FRAC_SATURATED)
            if not ok:
                raise SystemExit("fixture %s/%s fails the spread/saturation requirement: %s" % (variant, tag, st))
    return summary, notes_by_size


def write_readme(outdir: Path, summary, notes, total_bytes):
    rows = []
    for st in summary:
        rows.append("| %s | %s | %.2f | %.2f | %.2f | %.2f | %.2f | %.2f | %.3f | %.2f%% | %.1e | %.1e |" % (
            st["variant"], st["size"], st["dmin"], st["dp1"], st["dmean"], st["dp99"], st["dmax"], st["dstd"],
            st["maxprob"], 100 * st["saturated"], st["err32"], st["rel32"]))
    vrows = []
    seen = set()
    for st in summary:
        if st["variant"] in seen:
            continue
        seen.add(st["variant"])
        w = st["widths"]
        size = os.path.getsize(outdir / st["variant"] / "weights.safetensors")
        vrows.append("| `%s` | %d | %d | %d | %d | %d | %d | %g | %d | %.2f MB |" % (
            st["variant"], w["F"], w["c1"], w["c2"], w["c3"], w["maxdisp"], st["seed"], st["l37_scale"],
            st["nkeys"], size / 1e6))
    n64 = notes[(64, 128)]
    n50 = notes[(50, 90)]
    sp = "; ".join("(%d,%d)=%r" % (y, x, v) for y, x, v in n64["special_pixels"])
    text = README_TEMPLATE.format(
        variant_rows="\n".join(vrows), stat_rows="\n".join(rows), total_mb=total_bytes / 1e6,
        n_samples=N_SAMPLES, sample_seed=SAMPLE_SEED, seed64=INPUT_SEED[(64, 128)], seed50=INPUT_SEED[(50, 90)],
        empty64=n64["empty_32x32_block_rows_cols"], empty50=n50["empty_32x32_block_rows_cols"],
        binless=n64["binless_32x32_block_rows_cols"], multi=n64["multi_hot_4x4_cells"],
        binless4=n64["binless_4x4_cell"], special=sp, target=L37_TARGET_MAXPROB, sdscale=SD_CHANNEL_SCALE,
        min_range=MIN_DISP_RANGE, min_std=MIN_DISP_STD, max_mp=MAX_MEAN_MAXPROB, max_sat=MAX_FRAC_SATURATED)
    (outdir / "README.md").write_text(text)


README_TEMPLATE = """# Golden fixtures for the ccvnorm engine

Generated by **`python3 tools/make_fixtures.py`** (deterministic and seeded; about 1 minute on 2 CPU cores;
needs `torch`, `numpy`, `safetensors`). This README is written by the same command, so the numbers below
always match the files. `python3 tools/make_fixtures.py --check` regenerates into a temporary directory and
compares with the committed files (weights, inputs, indices and shapes exactly; expected float values to 1e-6).

Expected values come from `tools/reference/ccvnorm_ref.py`, a PyTorch reference written from
`shared/reference/ARCHITECTURE.md` (self-checks: `python3 tools/reference/test_ref.py`). They are computed in
**float64** (weights and inputs are the stored float32 values cast exactly to float64) and stored as float32.

Total size of the fixture files: {total_mb:.2f} MB (1 MB = 1e6 bytes).

## Variants and widths

| variant | F | c1 | c2 | c3 | maxdisp | weight seed | l37 scale | tensors | weights.safetensors |
|---|---|---|---|---|---|---|---|---|---|
{variant_rows}

F = 2D feature width (conv1 out, blocks, conv2; cost volume has 2F channels), c1 = l19/l20/l36 out,
c2 = l21..l29 and l33..l35 out, c3 = l30..l32 out. maxdisp = 192 everywhere: cost volume D = 96, LiDAR one-hot
n_level = 192, CCVNorm Dc = 48 / 24 / 12 / 6. The full model (`categorical_hier`) has the authors' widths
(32/32/64/128, 275 tensors); the other three use reduced widths 16/16/24/32 to keep the files small.
The widths, seed and l37 scale are also in each weights file's safetensors metadata (`F`, `c1`, `c2`, `c3`,
`maxdisp`, `variant`, `seed`, `l37_scale`; all strings).

## Files

For each variant directory `tests/fixtures/<variant>/` and each size S in {{`64x128`, `50x90`}}:

* `weights.safetensors` — the model state_dict with exactly the PyTorch names of spec §13 (e.g.
  `layer2d.conv1.0.weight`, `layer3d.l21.bn_layer.catcbn_weight_weight`, `layer3d.l37.weight`). All tensors
  float32, except every `*.num_batches_tracked`, which is an int64 scalar of shape `[]` (value 0, unused at
  inference). Note: safetensors stores tensors sorted by name, not in state_dict order.
* `inputs_S.safetensors` — `left_rgb`, `right_rgb`: f32 `[1,3,H,W]` in [0,1] (already divided by 255, i.e. the
  engine's API convention); `left_sd`, `right_sd`: f32 `[1,1,H,W]` sparse disparity in full-resolution pixels,
  0 = invalid. The inputs are identical across variants (stored per variant for convenience); `gcnet` ignores
  the two sd maps.
* `expected_S.safetensors`:
  * `disparity`: f32 `[1,1,H,W]`, the final output (already cropped back to H x W);
  * for every captured intermediate NAME in `feat_left, feat_right, l19, l20, ..., l36, l37`:
    * `NAME.shape`: int64 `[ndim]`, the tensor's shape at the **padded** size (NCHW `[1,F,Hp/2,Wp/2]` for
      `feat_*`, NCDHW for l19..l37, e.g. `l37` is `[1,1,192,Hp,Wp]`);
    * `NAME.idx`: int64 `[N]`, flat C-order indices into that tensor, N = min(numel, {n_samples}), drawn without
      replacement (numpy `default_rng([{sample_seed}, variant_index, size_index])`, variant_index in the order
      categorical_hier, gcnet, categorical, continuous; size_index 0 = 64x128, 1 = 50x90), sorted ascending;
    * `NAME.val`: f32 `[N]`, the values at those indices.

  What each NAME holds: `feat_left`/`feat_right` = output of `layer2d.conv2` (no BN/ReLU); `l19`..`l32` = the
  layer output after its ReLU; `l33`, `l34`, `l35`, `l36` = **after** the skip addition (ReLU(up(...)) + x29 /
  x26 / x23 / x20); `l37` = the raw l37 output before the softmax (the disparity is softmax over d of **−l37**,
  then the expectation over d = 0..191).

## Padding rule (engine extension, not in the authors' code)

`64x128` is a multiple of 32 and runs as is. `50x90` is padded at the bottom and right to 64x96: RGB by edge
replication, both sd maps with 0 (invalid); the network runs at 64x96 (all intermediates have the padded
shapes) and the disparity is cropped back to `[:50, :90]`. The same rule is applied to `gcnet`.

## Inputs

Seeds: numpy `default_rng({seed64})` for 64x128, `default_rng({seed50})` for 50x90.

* RGB: multi-scale Gaussian-filtered noise in [0,1]; the right image is the left texture shifted by a
  per-row disparity of 8..40 px plus a little noise.
* `left_sd`: ~15-18 % random valid pixels with sub-pixel values in (0, 191]; ~3 % of them replaced by exact
  odd integers (binless) and ~1 % by even integers (bin centres). Edge cases (row, col; 64x128, mostly the same
  positions at 50x90):
  * a 32x32 block aligned to 32 without any valid pixel at (row, col) = {empty64} (64x128) / {empty50}
    (50x90): invalid cell at every level;
  * a 32x32 aligned block at {binless} whose valid pixels are all binless (odd integers 1..191, or 383, 383.5,
    400.5, 512, 1000.25), so the condition is all-zero at every level up to M32 (hier: gamma = psi^g);
  * aligned 4x4 cells holding several distinct disparities (multi-hot), top-left corners {multi};
  * an aligned 4x4 cell at {binless4} whose only valid pixels are odd integers (5, 77, 13, 3): all-zero at M4;
  * single pixels: {special}
    (exactly 5.0; odd integers 1, 3, 77, 191; values >= 383; valid bins >= 96 such as 192, 250.5, 382.75;
    the float32 neighbours of 5.0, 1.0 and 77.0, which land in the neighbouring bins).
* `right_sd`: ~15 % random valid pixels in (0, 191], ~3 % odd integers, plus 5.0 and 400.5.

## Weights

Random, numpy `default_rng(weight seed)`, drawn module by module in state_dict order:

* Conv2d/Conv3d weights ~ N(0, 2/fan_in) (ResNet-block conv2 with gain 0.5); ConvTranspose3d weights
  ~ N(0, 2/(C_in·27/8)); conv biases U[-0.1, 0.1]. The conv1 weights of the sparse-disparity input channel are
  multiplied by {sdscale}. Then every conv weight tensor (not the continuous 1x1 gamma/beta convs) is multiplied
  by a scalar (2 significant digits), chosen in one float32 pass over the 64x128 inputs so that the conv output
  minus bias has RMS ~1 (LSUV-style), which keeps activations O(1) although the running statistics are random.
* BN (eps 1e-5): weight U[0.5,1.5], bias U[-0.2,0.2], running_mean U[-0.2,0.2], running_var U[0.5,1.5].
* CCVNorm (eps 2e-5): running_mean U[-0.2,0.2], running_var U[0.5,1.5]; weight-like tables
  (`catcbn_weight_weight`, `catcbn_bias_weight`, `catcbn_weight`, `invalid_weight`, categorical `weight`,
  continuous (dead) `weight`) U[0.5,1.5]; bias-like tables (`catcbn_weight_bias`, `catcbn_bias_bias`,
  `catcbn_bias`, `invalid_bias`, categorical `bias`, continuous (dead) `bias`) U[-0.2,0.2]. Continuous:
  `gamma_conv.weight` U[-0.005,0.005], `gamma_conv.bias` U[0.5,1.5], `beta_conv.weight` U[-0.002,0.002],
  `beta_conv.bias` U[-0.2,0.2].
* `layer3d.l37.weight` is finally multiplied by the "l37 scale" above, found by bisection so that the mean
  softmax max-probability over both sizes is about {target} (l37's bias cancels in the softmax), so the
  soft-argmin is not saturated.

## Measured spread and saturation (over the H x W output)

Requirements enforced by the generator: disparity range >= {min_range:g} px, std >= {min_std:g} px, mean
max-probability <= {max_mp:g}, fraction of pixels with max-probability > 0.9 <= {max_sat:g}.

"f32 err" = max |disparity| difference of a float32 PyTorch run of the same weights/inputs vs the stored
float64 result; "f32 rel" = worst over the captured tensors of max|err| / max|x|. These indicate the
tolerance an fp32 engine needs (a few times these numbers).

| variant | size | min | p1 | mean | p99 | max | std | mean max-prob | max-prob > 0.9 | f32 err (px) | f32 rel |
|---|---|---|---|---|---|---|---|---|---|---|---|
{stat_rows}

## Deviation from the original brief

The brief asked for N = min(numel, 4096) samples per intermediate. With 4096 the fixtures are ~27 MB (the
full-width `categorical_hier` weights alone are 11.8 MB), over the 20 MB budget, so N = {n_samples} is used.
Readers should take N from the length of `NAME.idx` (`python3 tools/make_fixtures.py --samples 4096 --max-mb 30` regenerates with the denser sampling).
"""


def check_against(ref_dir: Path) -> int:
    from safetensors.torch import load_file
    with tempfile.TemporaryDirectory() as td:
        generate(Path(td), verbose=False)
        bad = []
        for dp, _, fns in os.walk(td):
            for fn in sorted(fns):
                if not fn.endswith(".safetensors"):
                    continue
                rel = os.path.relpath(os.path.join(dp, fn), td)
                ref = ref_dir / rel
                if not ref.exists():
                    bad.append("%s: missing" % rel)
                    continue
                new_t, old_t = load_file(os.path.join(dp, fn)), load_file(str(ref))
                if list(new_t) != list(old_t):
                    bad.append("%s: tensor names differ" % rel)
                    continue
                exact = not fn.startswith("expected_")
                for k in new_t:
                    x, y = new_t[k], old_t[k]
                    if x.dtype != y.dtype or x.shape != y.shape:
                        bad.append("%s:%s dtype/shape" % (rel, k))
                    elif exact or not x.is_floating_point():
                        if not torch.equal(x, y):
                            bad.append("%s:%s differs" % (rel, k))
                    elif not torch.allclose(x.double(), y.double(), rtol=1e-6, atol=1e-6):
                        bad.append("%s:%s max diff %.3g" % (rel, k, (x.double() - y.double()).abs().max()))
        if bad:
            print("fixtures do NOT reproduce:\n  " + "\n  ".join(bad))
            return 1
        print("fixtures reproduce (weights/inputs/indices exactly, expected values within 1e-6)")
        return 0


def main(argv=None):
    global N_SAMPLES
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(FIXDIR), help="output directory (default tests/fixtures)")
    ap.add_argument("--check", action="store_true",
                    help="regenerate into a temp dir and compare with --out (weights, inputs, idx, shapes "
                         "exactly; float expected values to 1e-6 relative)")
    ap.add_argument("--samples", type=int, default=N_SAMPLES,
                    help="samples per captured intermediate (default %(default)s; 4096 gives ~27 MB)")
    ap.add_argument("--max-mb", type=float, default=20.0, help="fail if the fixtures exceed this (1e6 bytes)")
    a = ap.parse_args(argv)
    N_SAMPLES = a.samples
    torch.set_num_threads(max(1, os.cpu_count() or 1))
    if a.check:
        return check_against(Path(a.out))
    summary, notes = generate(Path(a.out))
    total = du(a.out)
    write_readme(Path(a.out), summary, notes, total)
    total = du(a.out)
    print("total fixture size: %.2f MB (%d bytes)" % (total / 1e6, total))
    if total >= a.max_mb * 1e6:
        raise SystemExit("fixtures exceed %g MB" % a.max_mb)
    return 0


if __name__ == "__main__":
    sys.exit(main())
