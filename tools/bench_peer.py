#!/usr/bin/env python3
"""Peer benchmark: ccvnorm against PyTorch on the same weights, the same input and the same kind of device.

It runs the PyTorch reference (tools/reference/ccvnorm_ref.py) and the ccvnorm binary on one input and prints
one table: size, variant, GMAC, PyTorch ms, ccvnorm first-frame ms, ccvnorm steady-state ms, the ratio
ccvnorm / PyTorch and the largest |disparity difference| in px between the two (an end-to-end cross-check).

    tools/.venv/bin/python tools/bench_peer.py [--weights W.safetensors] [--size HxW | --inputs IN.safetensors]
        [--device cpu|cuda] [--threads 2] [--repeats 3] [--ccvnorm target/release/ccvnorm]
        [--ccvnorm-device cpu|gpu|auto] [--storage f32|f16] [--memory-format auto|contiguous|channels_last_3d]
        [--json OUT.json]

`--storage f16` runs ccvnorm with f16 activation storage in the cost-volume network (CCVNORM_STORAGE=f16 for
run-tensors and the stream example); PyTorch stays float32, so max |diff| then includes f16's rounding.

Devices. `--device cpu` (the default) runs PyTorch on the CPU with `torch.set_num_threads(--threads)` and
ccvnorm on lavapipe (Vulkan on the CPU) with LP_NUM_THREADS=--threads (lavapipe's compute thread pool) and
VK_DRIVER_FILES pointing at lavapipe unless a driver is already chosen in the environment. `--device cuda` runs
PyTorch on the GPU (strict float32: TF32 is switched off for convolutions and matmuls unless --allow-tf32,
since ccvnorm computes in f32; cudnn.benchmark on) and ccvnorm with `--device gpu`.

PyTorch side. The model is built from the weights file: variant and widths are detected from the tensor names
and shapes with tools/convert_checkpoint.py's `detect_variant` (maxdisp from the CCVNorm tables; for plain
GC-Net from the file's metadata, else 192), loaded strictly, float32, eval mode, run under
torch.inference_mode() through the reference `forward`. Memory format: with `channels_last_3d` every Conv3d /
ConvTranspose3d weight is made channels_last_3d and the cost volume is built directly in NDHWC layout (a
drop-in for the reference's build_cost_volume: same values, channels-last strides), so every 5D activation
after it stays channels_last_3d (PyTorch's convolutions and element-wise ops keep the format). The 2D feature
extractor is left NCHW. `--memory-format auto` (default) times both layouts, interleaved (one warm-up each,
then ABAB... --repeats times) so background load hits both alike, and reports the faster one; both medians
are printed and written to the JSON. Timing is one warm-up, then the median of --repeats runs
(torch.cuda.synchronize() around each run on CUDA). GMAC counts the multiply-accumulates of every conv /
transposed conv (forward hooks on one warm-up run; CCVNorm and the rest are not counted). A transposed conv
counts in x cout x 27, which includes the taps that the padding crops away, so the number is ~0.5 % above
the engine's own count (examples/macs: 28.1 vs 28.2 GMAC for the authors' widths at 64x128).

ccvnorm side.
  * first frame: `ccvnorm run-tensors --weights W --inputs IN --out OUT --device D` on the very same input
    (the number it prints on stderr: "frame WxH: X (first frame, includes pipeline compilation)"); its OUT is
    compared with PyTorch's disparity (max |diff| px).
  * steady state, `--steady auto` (default) tries in order:
      1. `target/release/examples/stream WEIGHTS FRAMES H W` (CCVNORM_DEVICE=D), FRAMES = repeats + 2. stream
         submits frame i+1 before it collects frame i and prints "frame i: X ms" = time from submitting frame i
         to collecting it. That printed number is not a per-frame cost: Engine::collect reads back through
         Gpu::map_read -> Gpu::wait = device.poll(wait_indefinitely), which waits for *all* submitted work, so
         collecting frame i also waits for frame i+1 (printed latency ~2x the frame time; the last frame's
         collect then returns at once). By default (--stream-metric period) steady = the median interval
         between successive completions of frames 0..FRAMES-2 (each line is timestamped as it arrives; Rust's
         stdout is line-buffered): `repeats` intervals, each one frame of device work plus the host-side
         preparation of the next. The last completion is left out (it comes from the same wait as the one
         before). This estimate is also right if collect ever waits for its own submission only (then the
         device is never idle and completions are one frame time apart). --stream-metric latency uses the
         median printed latency of frames >= 1 instead; both, and every completion time, go to the JSON.
         stream uses its own synthetic frames of the same size (the work does not depend on pixel values).
      2. if stream is missing or fails: `ccvnorm eval --layout middlebury` over repeats + 1 copies of the same
         input written as 8-bit PNGs with a constant ground-truth disparity (LiDAR is then simulated by ccvnorm
         from the GT, ~5 %); steady = median of its per-frame seconds after the first (metrics.json). Those
         per-frame seconds also hold PNG decoding, LiDAR simulation, metrics and one error-map PNG per frame
         (milliseconds at these sizes; they matter only for GPU timings).
      3. otherwise no steady number; the ratio then uses the first frame (marked with *).
    Which one was used is printed under the table and written to the JSON.

Synthetic input (when --inputs is not given): deterministic (seed --seed) smooth random texture (bicubic-upsampled
noise at 4 scales, per channel, in [0,1]); right view = left view shifted by a constant disparity d
(--shift, default max(4, W/32) px: right(x) = left(x + d)); sparse LiDAR disparity = d at ~5 % of the pixels
(independent random masks for the two views), 0 elsewhere. It is written to a temporary safetensors file in the
run-tensors format (left_rgb, right_rgb [1,3,H,W]; left_sd, right_sd [1,1,H,W]; f32), removed at the end
(--keep-inputs PATH keeps a copy).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as TF
from safetensors import safe_open
from safetensors.torch import load_file, save_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(HERE, "reference"))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "train"))
import ccvnorm_ref as R  # noqa: E402
from convert_checkpoint import ConvertError, detect_variant  # noqa: E402
import pngio  # noqa: E402

LVP_ICD = "/usr/share/vulkan/icd.d/lvp_icd.json"


class BenchError(Exception):
    pass


def log(msg):
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------------------------

def load_model(path):
    if not os.path.isfile(path):
        raise BenchError("%s: no such file" % path)
    sd = load_file(path)
    sd = {(k[len("module."):] if k.startswith("module.") else k): v for k, v in sd.items()}
    with safe_open(path, "pt") as f:
        meta = f.metadata() or {}
    try:
        info = detect_variant(sd)
    except ConvertError as e:
        raise BenchError("%s: %s" % (path, e)) from e
    if info["variant"] not in R.VARIANTS:
        raise BenchError("%s: variant %s has no reference model" % (path, info["variant"]))
    md = info["maxdisp"] or int(meta.get("maxdisp", 192))
    model = R.build_model(info["variant"], info["F"], info["c1"], info["c2"], info["c3"], md)
    model.load_state_dict(sd, strict=True)
    model = model.float().eval()
    info = dict(info, maxdisp=md)
    return model, info


def set_memory_format(model, channels_last):
    """Conv3d / ConvTranspose3d weights to channels_last_3d (or back to contiguous)."""
    fmt = torch.channels_last_3d if channels_last else torch.contiguous_format
    for m in model.modules():
        if isinstance(m, (nn.Conv3d, nn.ConvTranspose3d)):
            m.weight.data = m.weight.data.contiguous(memory_format=fmt)


_REF_COST_VOLUME = R.build_cost_volume
_CHANNELS_LAST = [False]


def _cost_volume_ndhwc(fl, fr, D):
    """Same values as R.build_cost_volume, allocated as NDHWC and returned as an NCDHW view (channels_last_3d)."""
    n, c, h, w = fl.shape
    flh = fl.permute(0, 2, 3, 1)               # [n, h, w, c]
    frh = fr.permute(0, 2, 3, 1)
    cost = fl.new_zeros(n, D, h, w, 2 * c)
    for d in range(D):
        cost[:, d, :, :, :c] = flh
        if d < w:
            cost[:, d, :, d:, c:] = frh[:, :, : w - d]
    return cost.permute(0, 4, 1, 2, 3)


def _cost_volume(fl, fr, D):
    return _cost_volume_ndhwc(fl, fr, D) if _CHANNELS_LAST[0] else _REF_COST_VOLUME(fl, fr, D)


R.build_cost_volume = _cost_volume  # R.forward looks the name up in the module at call time


def count_macs(model, run):
    """Run `run()` once with hooks on every conv; returns multiply-accumulates."""
    total = [0]

    def conv_hook(m, inp, out):
        k = math.prod(m.kernel_size)
        if isinstance(m, nn.ConvTranspose3d):
            total[0] += inp[0].numel() * (m.out_channels // m.groups) * k
        else:
            total[0] += out.numel() * (m.in_channels // m.groups) * k

    hs = [m.register_forward_hook(conv_hook) for m in model.modules()
          if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose3d))]
    try:
        out = run()
    finally:
        for h in hs:
            h.remove()
    return total[0], out


# ----------------------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------------------

def synth_inputs(h, w, seed, shift):
    g = torch.Generator().manual_seed(seed)
    wt = w + shift
    tex = torch.zeros(1, 3, h, wt, dtype=torch.float64)
    for i, s in enumerate((4, 8, 16, 32)):
        lo = torch.rand(1, 3, h // s + 3, wt // s + 3, generator=g, dtype=torch.float64)
        up = TF.interpolate(lo, scale_factor=s, mode="bicubic", align_corners=False)
        tex += up[:, :, s: s + h, s: s + wt] * (0.5 ** i)
    lo = tex.amin(dim=(2, 3), keepdim=True)
    hi = tex.amax(dim=(2, 3), keepdim=True)
    tex = ((tex - lo) / (hi - lo)).float()
    left = tex[:, :, :, :w].contiguous()
    right = tex[:, :, :, shift: shift + w].contiguous()   # right(x) = left(x + d)
    ls = (torch.rand(1, 1, h, w, generator=g) < 0.05).float() * float(shift)
    rs = (torch.rand(1, 1, h, w, generator=g) < 0.05).float() * float(shift)
    return dict(left_rgb=left, right_rgb=right, left_sd=ls, right_sd=rs)


def read_inputs(path):
    t = load_file(path)
    for k in ("left_rgb", "right_rgb"):
        if k not in t:
            raise BenchError("%s: no tensor %r" % (path, k))
    l = t["left_rgb"].float()
    if l.dim() != 4 or l.shape[:2] != (1, 3):
        raise BenchError("%s: left_rgb is %s, expected [1,3,H,W]" % (path, tuple(l.shape)))
    h, w = l.shape[2:]
    z = torch.zeros(1, 1, h, w)
    return dict(left_rgb=l, right_rgb=t["right_rgb"].float(),
                left_sd=t.get("left_sd", z).float(), right_sd=t.get("right_sd", z).float())


# ----------------------------------------------------------------------------------------------------------
# PyTorch timing
# ----------------------------------------------------------------------------------------------------------

def torch_runner(model, inp, cuda):
    args = [inp[k] for k in ("left_rgb", "right_rgb", "left_sd", "right_sd")]

    def run():
        if cuda:
            torch.cuda.synchronize()
        t = time.perf_counter()
        out = R.forward(model, *args)
        if cuda:
            torch.cuda.synchronize()
        return time.perf_counter() - t, out

    return run


def time_torch(model, inp, modes, repeats, cuda):
    """modes: list of 'contiguous' / 'channels_last_3d'. Interleaved: warm-up each, then rounds of one run per mode."""
    run = torch_runner(model, inp, cuda)
    res = {m: dict(times=[], out=None) for m in modes}
    macs = None

    def use(mode):
        cl = mode == "channels_last_3d"
        set_memory_format(model, cl)
        _CHANNELS_LAST[0] = cl

    with torch.inference_mode():
        for m in modes:
            use(m)
            if macs is None:
                macs, (t, out) = count_macs(model, run)
            else:
                t, out = run()
            res[m]["warmup"] = t
            res[m]["out"] = out.float().cpu()
            log("  pytorch %-16s warm-up %8.1f ms" % (m, t * 1e3))
        for r in range(repeats):
            for m in modes:
                use(m)
                t, _ = run()
                res[m]["times"].append(t)
                log("  pytorch %-16s run %d   %8.1f ms" % (m, r + 1, t * 1e3))
    for m in modes:
        res[m]["median"] = statistics.median(res[m]["times"])
    return res, macs


# ----------------------------------------------------------------------------------------------------------
# ccvnorm
# ----------------------------------------------------------------------------------------------------------

_DUR = re.compile(r"frame (\d+)x(\d+): ([0-9.]+)(ns|µs|us|ms|s) \(first frame")
_UNIT = {"ns": 1e-9, "µs": 1e-6, "us": 1e-6, "ms": 1e-3, "s": 1.0}
_STREAM = re.compile(r"^frame\s+(\d+):\s+(?:latency\s+)?([0-9.]+) ms")


def ccvnorm_env(ccv_dev, threads):
    env = os.environ.copy()
    if ccv_dev == "cpu":
        if not env.get("VK_DRIVER_FILES") and not env.get("VK_ICD_FILENAMES") and os.path.isfile(LVP_ICD):
            env["VK_DRIVER_FILES"] = LVP_ICD
        env.setdefault("LP_NUM_THREADS", str(threads))
    elif ccv_dev == "auto" and not env.get("VK_DRIVER_FILES") and not env.get("VK_ICD_FILENAMES"):
        icd = "/usr/share/vulkan/icd.d"
        if not (os.path.isdir(icd) and any(n.startswith("nvidia") for n in os.listdir(icd))) \
                and os.path.isfile(LVP_ICD):
            env["VK_DRIVER_FILES"] = LVP_ICD
        env.setdefault("LP_NUM_THREADS", str(threads))
    env["CCVNORM_DEVICE"] = ccv_dev
    env.setdefault("RUST_BACKTRACE", "0")
    return env


def short_error(text, n=6):
    lines = [l for l in text.strip().splitlines() if l.strip() and not l.lstrip().startswith(("at ", "0:", "1:"))]
    keep = []
    for l in lines:
        if "Stack backtrace" in l:
            break
        keep.append(l.strip())
    return " | ".join(keep[:n])


def run_tensors(exe, weights, inputs, out, ccv_dev, env, timeout):
    cmd = [exe, "run-tensors", "--weights", weights, "--inputs", inputs, "--out", out, "--device", ccv_dev]
    log("  $ " + " ".join(cmd))
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise BenchError("ccvnorm run-tensors failed (exit %d): %s" % (p.returncode, short_error(p.stderr)))
    m = _DUR.search(p.stderr)
    if not m:
        raise BenchError("no 'frame WxH: ... (first frame' line in run-tensors' stderr:\n" + p.stderr)
    dev_line = next((l for l in p.stderr.splitlines() if l.startswith("device:")), "")
    first = float(m.group(3)) * _UNIT[m.group(4)]
    disp = load_file(out)["disparity"]
    return dict(first_s=first, wall_s=wall, device=dev_line[len("device:"):].strip(), disparity=disp)


def steady_stream(exe, weights, frames, h, w, env, timeout, metric):
    if not os.path.isfile(exe):
        return None, "stream example not found at %s (cargo build --release --examples)" % exe
    cmd = [exe, weights, str(frames), str(h), str(w)]
    log("  $ CCVNORM_DEVICE=%s %s" % (env["CCVNORM_DEVICE"], " ".join(cmd)))
    start = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, bufsize=1)
    lat, arrive = {}, {}
    deadline = time.monotonic() + timeout
    try:
        for line in p.stdout:  # Rust's stdout is line-buffered: each line arrives as the frame is collected
            now = time.perf_counter()
            m = _STREAM.match(line)
            if m:
                i = int(m.group(1))
                lat[i] = float(m.group(2)) / 1e3
                arrive[i] = now
                log("    stream frame %d: latency %.1f ms, completed at %.1f s" % (i, lat[i] * 1e3, now - start))
            if time.monotonic() > deadline:
                p.kill()
                break
        err = p.stderr.read()
        rc = p.wait(timeout=30)
    except Exception:
        p.kill()
        raise
    if rc != 0 or len(lat) < 2:
        return None, "stream example failed (exit %s): %s" % (rc, short_error(err))
    later = [lat[i] for i in sorted(lat) if i >= 1]
    last = max(arrive)
    gaps = [arrive[i] - arrive[i - 1] for i in sorted(arrive) if 1 <= i < last and i - 1 in arrive]
    if metric == "period" and not gaps:
        return None, "stream printed too few frames for a completion interval"
    res = dict(source="stream", first_s=lat.get(0), latency_s=statistics.median(later), latencies_s=later,
               period_s=statistics.median(gaps) if gaps else None, periods_s=gaps,
               completions_s=[arrive[i] - start for i in sorted(arrive)], metric=metric)
    res["steady_s"] = res["period_s"] if metric == "period" else res["latency_s"]
    res["per_frame_s"] = gaps if metric == "period" else later
    return res, None


def steady_eval(exe, weights, inp, frames, ccv_dev, env, tmp, timeout):
    ds = os.path.join(tmp, "middlebury")
    h, w = inp["left_rgb"].shape[2:]
    shift = None
    nz = inp["left_sd"][inp["left_sd"] > 0]
    shift = float(nz.median()) if nz.numel() else 8.0
    # the same frame, `frames` times: 8-bit images and the constant ground truth made once
    rgb = {k: (inp[k][0].clamp(0, 1) * 255 + 0.5).to(torch.uint8).permute(1, 2, 0).numpy()
           for k in ("left_rgb", "right_rgb")}
    gt = np.full((h, w), shift, np.float32)
    for i in range(frames):
        d = os.path.join(ds, "f%02d" % i)
        os.makedirs(d, exist_ok=True)
        pngio.write_png(os.path.join(d, "left.png"), rgb["left_rgb"])
        pngio.write_png(os.path.join(d, "right.png"), rgb["right_rgb"])
        pngio.write_pfm(os.path.join(d, "disp_gt.pfm"), gt)
    out = os.path.join(tmp, "eval_out")
    cmd = [exe, "eval", "--dataset", ds, "--layout", "middlebury", "--out", out, "--weights", weights,
           "--device", ccv_dev, "--limit", str(frames), "--scale", "1"]  # the peer runs at the frame's size
    log("  $ " + " ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    mj = os.path.join(out, "metrics.json")
    if p.returncode != 0 or not os.path.isfile(mj):
        return None, "ccvnorm eval failed (exit %d): %s" % (p.returncode, short_error(p.stderr))
    with open(mj) as f:
        secs = [x["seconds"] for x in json.load(f)["seconds"]["per_frame"]]
    if len(secs) < 2:
        return None, "ccvnorm eval timed only %d frame(s)" % len(secs)
    for i, s in enumerate(secs):
        log("    eval frame %d: %.1f ms" % (i, s * 1e3))
    return dict(source="eval", first_s=secs[0], steady_s=statistics.median(secs[1:]), per_frame_s=secs[1:],
                period_s=None), None


# ----------------------------------------------------------------------------------------------------------
# Main
# ----------------------------------------------------------------------------------------------------------

def parse_size(s):
    m = re.fullmatch(r"(\d+)[xX](\d+)", s)
    if not m:
        raise argparse.ArgumentTypeError("expected HxW, e.g. 128x256")
    return int(m.group(1)), int(m.group(2))


def fmt_ms(s):
    return "-" if s is None else "%.1f" % (s * 1e3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", default=os.path.join(ROOT, "weights", "ccvnorm_full.safetensors"))
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--size", type=parse_size, default=None, help="HxW of the synthetic input (default 128x256)")
    g.add_argument("--inputs", help="run-tensors input file (left_rgb, right_rgb, left_sd, right_sd)")
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="PyTorch device")
    ap.add_argument("--threads", type=int, default=2, help="CPU threads (torch.set_num_threads, LP_NUM_THREADS)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ccvnorm", default=os.path.join(ROOT, "target", "release", "ccvnorm"))
    ap.add_argument("--stream", default=None,
                    help="stream example binary (default: examples/stream next to --ccvnorm)")
    ap.add_argument("--ccvnorm-device", choices=("cpu", "gpu", "auto"), default=None,
                    help="default: cpu with --device cpu, gpu with --device cuda")
    ap.add_argument("--storage", choices=("f32", "f16"), default="f32",
                    help="ccvnorm's activation storage in the cost-volume network (CCVNORM_STORAGE)")
    ap.add_argument("--steady", choices=("auto", "stream", "eval", "none"), default="auto")
    ap.add_argument("--stream-metric", choices=("period", "latency"), default="period",
                    help="steady number from stream: completion interval (default) or its printed latency")
    ap.add_argument("--memory-format", choices=("auto", "contiguous", "channels_last_3d"), default="auto")
    ap.add_argument("--allow-tf32", action="store_true", help="CUDA: let cuDNN / matmul use TF32")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--shift", type=int, default=None, help="synthetic disparity in px (default max(4, W/32))")
    ap.add_argument("--keep-inputs", metavar="PATH", help="also write the synthetic input here")
    ap.add_argument("--timeout", type=int, default=900, help="seconds per ccvnorm command")
    ap.add_argument("--json", metavar="PATH", help="write the numbers here")
    a = ap.parse_args(argv)
    if a.repeats < 1:
        ap.error("--repeats must be >= 1")

    torch.set_num_threads(a.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    cuda = a.device == "cuda"
    if cuda and not torch.cuda.is_available():
        log("warning: --device cuda asked but CUDA is not available; using the CPU")
        cuda = False
    tdev = torch.device("cuda" if cuda else "cpu")
    if cuda:
        torch.backends.cudnn.benchmark = True
        torch.backends.cudnn.allow_tf32 = a.allow_tf32
        torch.backends.cuda.matmul.allow_tf32 = a.allow_tf32
    ccv_dev = a.ccvnorm_device or ("gpu" if cuda else "cpu")
    if not os.path.isfile(a.ccvnorm):
        raise BenchError("%s not found: build it with cargo build --release" % a.ccvnorm)
    stream_exe = a.stream or os.path.join(os.path.dirname(os.path.abspath(a.ccvnorm)), "examples", "stream")

    load_before = os.getloadavg()
    model, info = load_model(a.weights)
    tmp = tempfile.mkdtemp(prefix="bench_peer_")
    notes = []
    try:
        if a.inputs:
            inp = read_inputs(a.inputs)
            in_path = a.inputs
            input_desc = a.inputs
        else:
            h, w = a.size or (128, 256)
            shift = a.shift if a.shift is not None else max(4, round(w / 32))
            inp = synth_inputs(h, w, a.seed, shift)
            in_path = os.path.join(tmp, "inputs.safetensors")
            save_file({k: v.contiguous() for k, v in inp.items()}, in_path)
            if a.keep_inputs:
                shutil.copyfile(in_path, a.keep_inputs)
            input_desc = "synthetic (seed %d, shift %d px, ~5%% LiDAR)" % (a.seed, shift)
        h, w = inp["left_rgb"].shape[2:]
        log("model: %s F=%d c1=%d c2=%d c3=%d maxdisp=%d (%s); input %dx%d %s" % (
            info["variant"], info["F"], info["c1"], info["c2"], info["c3"], info["maxdisp"], a.weights, h, w,
            input_desc))

        # ---- PyTorch
        model = model.to(tdev)
        tin = {k: v.to(tdev) for k, v in inp.items()}
        modes = ["contiguous", "channels_last_3d"] if a.memory_format == "auto" else [a.memory_format]
        log("pytorch: %s, %d thread(s), float32, inference_mode, %d repeat(s)" % (
            torch.cuda.get_device_name(0) if cuda else "cpu", torch.get_num_threads(), a.repeats))
        tres, macs = time_torch(model, tin, modes, a.repeats, cuda)
        best = min(modes, key=lambda m: tres[m]["median"])
        torch_s = tres[best]["median"]
        torch_out = tres[best]["out"]
        layout_diff = None
        if len(modes) == 2:
            layout_diff = float((tres[modes[0]]["out"] - tres[modes[1]]["out"]).abs().max())
            c, l = tres["contiguous"]["median"], tres["channels_last_3d"]["median"]
            notes.append("pytorch memory format: contiguous %.1f ms, channels_last_3d %.1f ms -> using %s "
                         "(channels_last_3d is %.2fx the contiguous time); the two outputs differ by %.2g px"
                         % (c * 1e3, l * 1e3, best, l / c, layout_diff))
        else:
            notes.append("pytorch memory format: %s (not compared; --memory-format auto compares)" % best)

        # ---- ccvnorm
        env = ccvnorm_env(ccv_dev, a.threads)
        env["CCVNORM_STORAGE"] = a.storage
        log("ccvnorm: device %s%s" % (ccv_dev, (", LP_NUM_THREADS=%s" % env["LP_NUM_THREADS"])
                                      if "LP_NUM_THREADS" in env else ""))
        out_path = os.path.join(tmp, "out.safetensors")
        rt = run_tensors(a.ccvnorm, a.weights, in_path, out_path, ccv_dev, env, a.timeout)
        log("  run-tensors first frame %.1f ms (process wall %.1f ms) on %s" % (
            rt["first_s"] * 1e3, rt["wall_s"] * 1e3, rt["device"]))
        disp = rt["disparity"].float()
        diff = (disp - torch_out).abs()
        max_diff, mean_diff = float(diff.max()), float(diff.mean())

        steady, why = None, []
        if a.steady in ("auto", "stream"):
            frames = a.repeats + 2
            steady, err = steady_stream(stream_exe, a.weights, frames, h, w, env, a.timeout, a.stream_metric)
            if err:
                why.append(err)
                log("  " + err)
        if steady is None and a.steady in ("auto", "eval"):
            frames = a.repeats + 1
            steady, err = steady_eval(a.ccvnorm, a.weights, inp, frames, ccv_dev, env, tmp, a.timeout)
            if err:
                why.append(err)
                log("  " + err)
        if steady is None:
            notes.append("ccvnorm steady state: none (%s); the ratio uses the first frame (*)"
                         % ("; ".join(why) or "--steady none"))
        else:
            if steady["source"] == "stream":
                notes.append("ccvnorm steady state: examples/stream, %d frames; steady = %s. Completion interval "
                             "(frames 0..%d, median) %s ms [%s]; stream's printed latency (frames 1..%d, median) "
                             "%s ms [%s] (collect waits for the next frame too)"
                             % (frames, "completion interval" if a.stream_metric == "period" else "latency",
                                frames - 2, fmt_ms(steady["period_s"]),
                                ", ".join(fmt_ms(x) for x in steady["periods_s"]), frames - 1,
                                fmt_ms(steady["latency_s"]), ", ".join(fmt_ms(x) for x in steady["latencies_s"])))
            else:
                notes.append("ccvnorm steady state: `ccvnorm eval --layout middlebury` on %d copies of the input "
                             "(8-bit PNG), median of frames 1..%d (per-frame time includes PNG I/O and metrics)"
                             % (frames, frames - 1))
            if why:
                notes.append("  (fallback because: %s)" % "; ".join(why))
        notes.append("ccvnorm first frame: run-tensors on the same input (includes pipeline compilation); "
                     "device %s" % rt["device"])
        notes.append("max |diff| = ccvnorm run-tensors disparity vs PyTorch (%s) on the same input; mean |diff| "
                     "%.3g px" % (best, mean_diff))

        load_after = os.getloadavg()
        ncpu = os.cpu_count() or 1
        busy = load_before[0] > max(ncpu - a.threads, 0) + 0.5   # fewer than --threads CPUs were idle at start
        notes.append("load average (1 min) %.2f before, %.2f after, on %d CPUs%s" % (
            load_before[0], load_after[0], ncpu,
            ": the machine was busy with other work, so both timings are inflated by an unknown and varying "
            "amount; compare ratios across runs with care" if busy and not cuda else ""))
        ccv_s = steady["steady_s"] if steady else rt["first_s"]
        ratio = ccv_s / torch_s
        size = "%dx%d" % (h, w)
        hdr = ["size", "variant", "GMAC", "PyTorch ms", "ccvnorm first ms", "ccvnorm steady ms",
               "ccvnorm/PyTorch", "max |diff| px"]
        row = [size, info["variant"], "%.1f" % (macs / 1e9), fmt_ms(torch_s), fmt_ms(rt["first_s"]),
               fmt_ms(steady["steady_s"] if steady else None), ("%.2f" % ratio) + ("" if steady else "*"),
               "%.3g" % max_diff]
        widths = [max(len(x), len(y)) for x, y in zip(hdr, row)]
        print("PyTorch %s on %s (%d thread%s) vs ccvnorm --device %s --storage %s" % (
            torch.__version__, torch.cuda.get_device_name(0) if cuda else "cpu", a.threads,
            "" if a.threads == 1 else "s", ccv_dev, a.storage))
        print("  ".join(x.rjust(n) for x, n in zip(hdr, widths)))
        print("  ".join(x.rjust(n) for x, n in zip(row, widths)))
        for n in notes:
            print("note: " + n)

        if a.json:
            res = dict(
                size=[h, w], input=input_desc, weights=a.weights, model=info, gmac=macs / 1e9,
                pytorch=dict(version=torch.__version__, device=str(tdev), threads=a.threads,
                             memory_format=best, ms=torch_s * 1e3,
                             modes={m: dict(median_ms=tres[m]["median"] * 1e3, min_ms=min(tres[m]["times"]) * 1e3,
                                            runs_ms=[t * 1e3 for t in tres[m]["times"]],
                                            warmup_ms=tres[m]["warmup"] * 1e3) for m in modes},
                             layout_max_diff_px=layout_diff, tf32=bool(cuda and a.allow_tf32)),
                ccvnorm=dict(device_arg=ccv_dev, storage=a.storage, device=rt["device"],
                             first_frame_ms=rt["first_s"] * 1e3,
                             run_tensors_wall_ms=rt["wall_s"] * 1e3,
                             steady_ms=steady["steady_s"] * 1e3 if steady else None,
                             steady_source=steady["source"] if steady else None,
                             steady_frames_ms=[t * 1e3 for t in steady["per_frame_s"]] if steady else None,
                             stream_metric=steady.get("metric") if steady else None,
                             stream_period_ms=(steady["period_s"] * 1e3 if steady and steady.get("period_s")
                                               else None),
                             stream_latency_ms=(steady["latency_s"] * 1e3 if steady and steady.get("latency_s")
                                                else None),
                             stream_latencies_ms=([t * 1e3 for t in steady["latencies_s"]]
                                                  if steady and steady.get("latencies_s") else None),
                             stream_completions_s=steady.get("completions_s") if steady else None,
                             steady_fallback_reasons=why,
                             lp_num_threads=env.get("LP_NUM_THREADS")),
                load_average_1min=dict(before=load_before[0], after=load_after[0], cpus=ncpu),
                ratio_ccvnorm_over_pytorch=ratio, ratio_uses="steady" if steady else "first_frame",
                max_abs_diff_px=max_diff, mean_abs_diff_px=mean_diff, notes=notes)
            os.makedirs(os.path.dirname(os.path.abspath(a.json)), exist_ok=True)
            with open(a.json, "w") as f:
                json.dump(res, f, indent=2)
            print("wrote %s" % a.json)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BenchError as e:
        print("error: %s" % e, file=sys.stderr)
        sys.exit(1)
