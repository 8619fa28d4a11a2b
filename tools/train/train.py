#!/usr/bin/env python3
"""Train the spec's model (tools/reference/ccvnorm_ref.py) on synthetic stereo + LiDAR (tools/train/synth.py).

Authors' settings (ARCHITECTURE.md §12) kept: batch 1, model.train() (batch statistics in BN and CCVNorm,
running buffers updated with momentum 0.1), L1 loss averaged over valid GT pixels (gt > 0), RMSprop(lr=1e-3,
alpha=0.9, other settings default), constant lr (the authors'; --lr-drop adds later steps), authors' net_init.
Reduced for CPU by default: narrow widths (F, c1, c2, c3) and small crops; maxdisp stays 192. `--device cuda`
with the authors' widths is the GPU run (tools/train/gpu_train.sh).

Data stream, deterministic: frame k = synth.make_frame(seed * 1000003 + data_offset + k, 256, 512), iteration i
uses frame i // crops_per_frame and a random crop drawn from a generator seeded with (seed, i). Frames can be made
by worker processes (--workers); the order, and so the stream, does not depend on their number.

One checkpoint file (default tools/train/checkpoints/<run>.ckpt), replaced atomically every --ckpt-min minutes
and at the end: model, optimizer state, global step, accumulated training time. A restarted run resumes from it
(or starts from --init weights). The log (<ckpt>.log.csv) holds the training loss; every --val-every iterations
the model is scored in eval mode on the synthetic held-out set (tools/train/heldout/, never trained on) into
<ckpt>.val.csv and exported to <ckpt>.history/step-N.safetensors. An exponential moving average of the weights and
buffers (--ema, default decay 0.999, kept in the checkpoint) is scored and exported beside them (<ckpt>.val_ema.csv,
step-N-ema.safetensors). A model that takes LiDAR is also scored on the same held-out scenes with LiDAR-free areas
(tools/train/heldout_area/, <ckpt>.val_area.csv / <ckpt>.val_ema_area.csv), and every model, when the folder
exists, on eight other scenes with perforated and thin structures (tools/train/heldout_thin/, <ckpt>.val_thin.csv /
<ckpt>.val_ema_thin.csv), and from step 34,000 on (both runs) eight more with gloss, glass and
glare (tools/train/heldout_glass/, <ckpt>.val_glass.csv / <ckpt>.val_ema_glass.csv; the snapshots from step
32,000 on were scored on it by revalidate.py), and a run that trains on close-range scenes (--close-from) also
on eight close-range scenes (tools/train/heldout_close/, <ckpt>.val_close.csv / <ckpt>.val_ema_close.csv;
make_heldout.py --close).
The score is the mean EPE over the sets scored. <ckpt>.history/best.safetensors is the
snapshot, raw or averaged, with the lowest score so far (the stopping rule: train until the budget is spent, ship
the best on held-out; tools/train/ship.py applies it).

Crops are --crop (H W) until the first --crop-from STEP:HxW, then that size (a curriculum on crop size: the
deepest level of the 3D network is 1/32 of the crop, 2 rows at 64; the held-out frames are whole 256x512 frames).

Training frames get LiDAR-free areas with probability --holes-p (synth.area_holes; from full step 12,309 on,
before that none), and with --thin-from STEP:P perforated and thin structures (synth.thin_layers: fences, rails,
lattices, foliage) with probability P in every frame from global step STEP on (both runs: 26200:0.5), with
--spec-from STEP:P gloss and glass (synth.specular_layers: glossy surfaces mirroring their surroundings,
see-through window panes) likewise, with --expose-from STEP:P blown-out highlights (synth.overexpose), with
--camo-from STEP:P surfaces that look alike across depth edges (synth.camouflage), and with --blur-from STEP:P
the optics' blur (synth.soften). The plain, LiDAR-free-areas and thin held-out sets have no gloss, glass or
glare; the glass set (make_heldout.py --glass) has gloss and glass in every frame and glare in half of them. No
held-out set has look-alike surfaces or blur.

    nice -n 10 python tools/train/train.py --variant categorical_hier --run full --minutes 600 \\
        --init weights/ccvnorm_full.safetensors
"""

from __future__ import annotations

import argparse
import csv
import glob
import os
import shutil
import sys
import time
from collections import deque

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import trainable as T  # noqa: E402
from synth import make_frame  # noqa: E402
import export as E  # noqa: E402
from curve import HELDOUT_SETS, recorded_sets  # noqa: E402

FRAME_H, FRAME_W = 256, 512


def get_args(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--variant", default="categorical_hier", choices=["categorical_hier", "gcnet", "categorical",
                                                                    "continuous"])
    p.add_argument("--run", required=True, help="run name: checkpoint tools/train/checkpoints/<run>.ckpt")
    p.add_argument("--F", type=int, default=16)
    p.add_argument("--c1", type=int, default=16)
    p.add_argument("--c2", type=int, default=32)
    p.add_argument("--c3", type=int, default=32)
    p.add_argument("--maxdisp", type=int, default=192)
    p.add_argument("--crop", type=int, nargs=2, default=[64, 256], metavar=("H", "W"))
    p.add_argument("--crop-from", action="append", default=[], metavar="STEP:HxW",
                   help="from global step STEP on, crops of H x W (repeatable: a curriculum on crop size)")
    p.add_argument("--crops-per-frame", type=int, default=4)
    p.add_argument("--data-offset", type=int, default=500_000,
                   help="frame seeds start at seed*1000003 + this (500000: the photo-texture data of Dec 2026)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-drop", action="append", default=[], metavar="STEP:LR",
                   help="piecewise-constant schedule: from global step STEP on, learning rate LR (repeatable; "
                        "applied from the step count, so a resumed run follows the same schedule)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--minutes", type=float, default=55.0, help="training-time budget (accumulated over resumes)")
    p.add_argument("--max-iters", type=int, default=10 ** 9)
    p.add_argument("--ckpt-min", type=float, default=5.0)
    p.add_argument("--val-every", type=int, default=500, help="held-out evaluation every N iterations (0 = off)")
    p.add_argument("--heldout", default=os.path.join(HERE, "heldout"))
    p.add_argument("--heldout-area", default=os.path.join(HERE, "heldout_area"),
                   help="the held-out frames again with LiDAR-free areas (LiDAR files only; make_heldout.py "
                        "--holes); scored too for every variant that takes LiDAR")
    p.add_argument("--heldout-thin", default=os.path.join(HERE, "heldout_thin"),
                   help="a second held-out set of whole frames with perforated and thin structures (make_heldout.py "
                        "--thin), scored for every variant when the folder exists")
    p.add_argument("--heldout-glass", default=os.path.join(HERE, "heldout_glass"),
                   help="a third held-out set of whole frames with gloss, glass and glare (make_heldout.py "
                        "--glass), scored for every variant when the folder exists")
    p.add_argument("--heldout-close", default=os.path.join(HERE, "heldout_close"),
                   help="a fourth set of whole frames, close-range scenes with LiDAR over the whole frame and "
                        "LiDAR-free areas in each (make_heldout.py --close), scored for a run with --close-from "
                        "when the folder exists")
    p.add_argument("--thin-from", default=None, metavar="STEP:P",
                   help="from global step STEP on, training frames get perforated and thin structures with "
                        "probability P (synth.thin_layers); before it, none")
    p.add_argument("--spec-from", default=None, metavar="STEP:P",
                   help="from global step STEP on, training frames get gloss and glass (glossy surfaces that "
                        "mirror their surroundings, see-through window panes) with probability P "
                        "(synth.specular_layers); before it, none")
    p.add_argument("--expose-from", default=None, metavar="STEP:P",
                   help="from global step STEP on, training frames get blown-out highlights (sky and some "
                        "surfaces clipped at white) with probability P (synth.overexpose); before it, none")
    p.add_argument("--camo-from", default=None, metavar="STEP:P",
                   help="from global step STEP on, training frames get surfaces that look alike across depth "
                        "edges (about 60%% of the layers cut from one shared texture, in half of those frames at "
                        "their own place, so the texture runs on across the edge in the left view) with "
                        "probability P (synth.camouflage); before it, none")
    p.add_argument("--blur-from", default=None, metavar="STEP:P",
                   help="from global step STEP on, training frames get the optics' blur (both views Gaussian-"
                        "blurred, sigma 0.4-1.2 px) with probability P (synth.soften); before it, none")
    p.add_argument("--close-from", default=None, metavar="STEP:P",
                   help="from global step STEP on, training frames are close-range scenes (a back wall at 6-50 "
                        "px, a floor, objects anywhere up to 185 px, nothing far, LiDAR over the whole frame as "
                        "a Middlebury-like frame's) instead of street scenes with probability P "
                        "(synth._make_close_scene); before it, none")
    p.add_argument("--heldout-max", type=int, default=None, metavar="N",
                   help="score only the first N frames of every held-out set (a smoke test's speed; the stopping "
                        "rule's runs use them all)")
    p.add_argument("--holes-p", type=float, default=0.5,
                   help="probability that a training frame has LiDAR-free areas (synth.area_holes)")
    p.add_argument("--export", default=None, help="also export the final weights to this safetensors path")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--workers", type=int, default=0, help="processes that synthesize frames (0 = inline)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--amp", default="none", choices=["none", "bf16", "auto"],
                   help="bf16 autocast for the training forward (convolutions in bf16, soft-argmin and loss in "
                        "float32; held-out validation always float32). auto: bf16 on CUDA and on a CPU with "
                        "native bf16 (AVX512-BF16 or AMX-BF16), float32 elsewhere: on a CPU without them bf16 "
                        "is emulated, and a full-model iteration took 2.5x as long as in float32")
    p.add_argument("--init", default=None, help="safetensors weights to start from when no checkpoint exists "
                                                "(optimizer state starts fresh)")
    p.add_argument("--ema", type=float, default=0.999,
                   help="decay of the exponential moving average of the weights (and BN/CCVNorm buffers) that is "
                        "validated and snapshotted beside the raw weights (0 = off)")
    p.add_argument("--new-schedule", action="store_true",
                   help="resume a checkpoint with other schedule flags (--lr, --lr-drop, --crop, --crop-from, "
                        "--thin-from, --spec-from, --expose-from, --camo-from, --blur-from, --close-from, "
                        "--holes-p) than it "
                        "was trained with; without it such a resume stops")
    p.add_argument("--ckpt", default=None, help="the one checkpoint file (overwritten; weights + optimizer "
                                                "state); default tools/train/checkpoints/<run>.ckpt")
    args = p.parse_args(argv)
    if args.amp == "auto":
        args.amp = "bf16" if native_bf16(args.device) else "none"
    try:
        args.lr_drop = sorted((int(a), float(b)) for a, b in (d.split(":") for d in args.lr_drop))
    except ValueError:
        p.error("--lr-drop takes STEP:LR, e.g. 22000:1e-4")
    try:
        args.crop_from = sorted((int(a), tuple(int(v) for v in b.lower().split("x")))
                                for a, b in (d.split(":") for d in args.crop_from))
        if any(len(hw) != 2 for _, hw in args.crop_from):
            raise ValueError
    except ValueError:
        p.error("--crop-from takes STEP:HxW, e.g. 24000:128x256")
    for name, _ in P_SWITCHES:
        if getattr(args, name) is not None:
            try:
                s, v = getattr(args, name).split(":")
                setattr(args, name, (int(s), float(v)))
                if not 0 <= getattr(args, name)[1] <= 1:
                    raise ValueError
            except ValueError:
                p.error("--%s takes STEP:P with 0 <= P <= 1, e.g. 26400:0.5" % name.replace("_", "-"))
    for s, (h, w) in [(0, tuple(args.crop))] + args.crop_from:
        if not (0 < h <= FRAME_H and 0 < w <= FRAME_W) or h % 32 or w % 32:
            p.error("crop %dx%d (from step %d): H and W must be multiples of 32, at most the %dx%d frame"
                    % (h, w, s, FRAME_H, FRAME_W))
    return args


def native_bf16(device):
    """Whether bf16 autocast runs natively on `device`: CUDA, or a CPU whose flags (Linux /proc/cpuinfo)
    list AVX512-BF16 or AMX-BF16. Elsewhere oneDNN emulates bf16 with conversions, which is slower than
    float32 (measured on a Xeon with AVX-512 but neither: 4.5 s against 1.8 s per full-model iteration)."""
    if str(device).startswith("cuda"):
        return True
    try:
        with open("/proc/cpuinfo") as f:
            flags = set(f.read().split())
    except OSError:
        return False
    return bool(flags & {"avx512_bf16", "amx_bf16"})


def scheduled(start, changes, step):
    """A piecewise-constant schedule at global step `step`: `start`, then the value of the last
    (from_step, value) of the sorted `changes` with from_step <= step."""
    v = start
    for s, x in changes:
        if step >= s:
            v = x
    return v


def crop_at(args, step):
    """The crop (H, W) of the iteration that starts at global step `step`."""
    return scheduled(tuple(args.crop), args.crop_from, step)


def lr_at(args, step):
    """The learning rate of the iteration that starts at global step `step`."""
    return scheduled(args.lr, args.lr_drop, step)


P_SWITCHES = (("thin_from", "thin structures"), ("spec_from", "gloss and glass"),
              ("expose_from", "blown-out highlights"),
              ("camo_from", "look-alike surfaces"), ("blur_from", "optics' blur"),
              ("close_from", "close-range scenes"))
# the (STEP, P) flags, in make_frame's order: --thin-from, --spec-from, --expose-from, --camo-from, --blur-from,
# --close-from


def p_from_at(p_from, args, k):
    """The probability that a (STEP, P) switch (P_SWITCHES) gives training frame k (its first iteration is
    k * crops_per_frame): P from STEP on, 0 before it and without the switch."""
    if p_from is None:
        return 0.0
    return p_from[1] if k * args.crops_per_frame >= p_from[0] else 0.0


class FrameStream:
    """Frames k, k+1, ... in order; made inline or by a pool with a bounded number of frames in flight."""

    def __init__(self, args, k0):
        self.args, self.k = args, k0
        self.pool, self.q = None, deque()
        if args.workers > 0:
            import multiprocessing as mp
            self.pool = mp.get_context("spawn").Pool(args.workers)
            for _ in range(2 * args.workers):
                self._submit()

    def _seed(self, k):
        return self.args.seed * 1_000_003 + self.args.data_offset + k

    def _frame_args(self, k):
        return (self._seed(k), FRAME_H, FRAME_W, self.args.holes_p,
                *(p_from_at(getattr(self.args, name), self.args, k) for name, _ in P_SWITCHES))

    def _submit(self):
        k = self.k + len(self.q)
        self.q.append(self.pool.apply_async(make_frame, self._frame_args(k)))

    def next(self):
        if self.pool is None:
            f = make_frame(*self._frame_args(self.k))
        else:
            f = self.q.popleft().get()
            self._submit()
        self.k += 1
        return f

    def close(self):
        if self.pool is not None:
            self.pool.terminate()


def crop(args, step, f, device):
    rng = np.random.default_rng([args.seed, step])
    ch, cw = crop_at(args, step)
    y0 = int(rng.integers(0, FRAME_H - ch + 1))
    x0 = int(rng.integers(0, FRAME_W - cw + 1))
    sl = (slice(y0, y0 + ch), slice(x0, x0 + cw))

    def img(a):
        return torch.from_numpy(np.ascontiguousarray(a[sl].transpose(2, 0, 1)) / 255.0).float()[None].to(device)

    def one(a):
        return torch.from_numpy(np.ascontiguousarray(a[sl])).float()[None, None].to(device)

    return img(f["left"]), img(f["right"]), one(f["lidar_left"]), one(f["lidar_right"]), one(f["disp"])


class Ema:
    """Exponential moving average of every floating tensor of the state dict (weights and the running BN/CCVNorm
    statistics); integer buffers are copied. `into(model)` loads the average into a model of the same shape."""

    def __init__(self, model, decay, state=None):
        self.decay = decay
        own = model.state_dict()
        src = state if state is not None else own
        # on the model's device: a checkpoint's average is loaded to the CPU, and a run resumed on CUDA would
        # otherwise add CUDA weights into CPU tensors at its first update
        self.state = {k: v.detach().clone().to(own[k].device) for k, v in src.items()}

    @torch.no_grad()
    def update(self, model):
        for k, v in model.state_dict().items():
            e = self.state[k]
            if e.is_floating_point():
                e.mul_(self.decay).add_(v.detach().to(e.dtype), alpha=1.0 - self.decay)
            else:
                e.copy_(v)

    def into(self, model):
        model.load_state_dict(self.state)
        return model


def schedule_of(args):
    """What a run applies by its global step (learning rate, crops, thin structures, LiDAR-free areas), as
    text: kept in the checkpoint, so that a resumed run that was started without one of its flags stops
    instead of quietly training on another schedule. spec_from, expose_from, camo_from, blur_from and close_from
    are there only when given (checkpoints from before they existed have no such keys)."""
    out = dict(lr="%g" % args.lr, lr_drop=" ".join("%d:%g" % d for d in args.lr_drop),
                crop="%dx%d" % tuple(args.crop),
                crop_from=" ".join("%d:%dx%d" % (s, h, w) for s, (h, w) in args.crop_from),
                thin_from="" if args.thin_from is None else "%d:%g" % args.thin_from,
                holes_p="%g" % args.holes_p)
    for name in ("spec_from", "expose_from", "camo_from", "blur_from", "close_from"):
        if getattr(args, name) is not None:
            out[name] = "%d:%g" % getattr(args, name)
    return out


def check_schedule(ck, st, args):
    """Refuse to resume `ck` with another schedule than the one it was trained with, unless asked."""
    old, new = st.get("schedule"), schedule_of(args)
    if old is None or old == new or args.new_schedule:
        return
    diff = ["%s: checkpoint %r, command %r" % (k, old.get(k), new.get(k))
            for k in sorted(set(new) | set(old)) if old.get(k) != new.get(k)]
    raise SystemExit("%s was trained with another schedule (%s); give the same flags, or --new-schedule to "
                     "apply this one from step %d on" % (ck, "; ".join(diff), int(st["global_step"])))


def save_ckpt(path, model, opt, step, train_s, ema=None, schedule=None):
    """One checkpoint file, replaced atomically (write to .tmp, then rename)."""
    st = {"model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
          "optim": opt.state_dict(), "epoch": 0, "global_step": step, "train_seconds": train_s}
    if schedule is not None:
        st["schedule"] = schedule
    if ema is not None:
        st["ema"] = {k: v.detach().cpu() for k, v in ema.state.items()}
        st["ema_decay"] = ema.decay
    torch.save(st, path + ".tmp")
    os.replace(path + ".tmp", path)
    return path


def heldout_frames(root, lidar_root=None):
    """The held-out frames of `root`; with `lidar_root`, the LiDAR of each frame is read from the frame folder of
    the same name there instead (heldout_area: the same scenes with LiDAR-free areas)."""
    from pngio import read_png
    out = []
    for d in sorted(glob.glob(os.path.join(root, "*", ""))):
        rd = lambda n: read_png(os.path.join(d, n))  # noqa: E731
        ld = os.path.join(lidar_root, os.path.basename(os.path.dirname(d))) if lidar_root else d
        if not os.path.isdir(ld):
            raise SystemExit("%s: no frame %s for %s" % (lidar_root, os.path.basename(ld), d))
        out.append(dict(left=rd("left.png"), right=rd("right.png"), disp=rd("disp_gt.png") / 256.0,
                        noc=rd("disp_noc.png") / 256.0, ll=read_png(os.path.join(ld, "lidar_left.png")) / 256.0,
                        lr=read_png(os.path.join(ld, "lidar_right.png")) / 256.0))
    return out


def scores_close(args):
    """Whether the run is scored on the close-range set: a run that trains on close-range scenes (--close-from),
    when the folder exists. A run without them keeps the score it always had (the stopping rule compares a run's
    snapshots over the same sets)."""
    return args.close_from is not None and args.val_every > 0 and os.path.isdir(args.heldout_close)


def uses_lidar(variant):
    return variant != "gcnet"


def validate(model, frames, device):
    """Per-image means over the held-out frames (eval mode): EPE / bad-3 / err_3px on all and non-occluded GT,
    and the disagreement with the input LiDAR (bad-3 at the input points)."""
    model.eval()
    rows = []
    with torch.no_grad():
        for f in frames:
            t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).float().to(device)  # noqa: E731
            pred = T.forward_train(model, t(f["left"].transpose(2, 0, 1) / 255.0)[None],
                                   t(f["right"].transpose(2, 0, 1) / 255.0)[None], t(f["ll"])[None, None],
                                   t(f["lr"])[None, None])[0, 0].float().cpu().numpy()
            r = {}
            for key in ("disp", "noc", "ll"):
                g = f[key]
                v = g > 0
                e = np.abs(pred[v] - g[v])
                r[key + "_epe"] = float(e.mean())
                r[key + "_bad3"] = float((e > 3).mean() * 100)
                r[key + "_err3"] = float(((e >= 3) & (e >= 0.05 * g[v])).mean() * 100)
            rows.append(r)
    model.train()
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


VAL_KEYS = ["disp_epe", "disp_bad3", "disp_err3", "noc_epe", "noc_bad3", "noc_err3", "ll_epe", "ll_bad3", "ll_err3"]
STOP = []


def _sigterm(signum, frame):
    # finish the iteration in progress, then save and stop (raising here could interrupt the frame pool)
    STOP.append(signum)


def main(argv=None):
    args = get_args(argv)
    import signal
    signal.signal(signal.SIGTERM, _sigterm)
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
        torch.backends.cudnn.benchmark = True
    widths = dict(F=args.F, c1=args.c1, c2=args.c2, c3=args.c3, maxdisp=args.maxdisp)
    model = T.build(args.variant, widths, seed=args.seed).train()
    T.CL = device.type == "cpu"
    for m in model.modules():
        if isinstance(m, (torch.nn.Conv3d, torch.nn.ConvTranspose3d)) and T.CL:
            m.to(memory_format=torch.channels_last_3d)
    step, train_s = 0, 0.0
    ck = args.ckpt or os.path.join(HERE, "checkpoints", args.run + ".ckpt")
    os.makedirs(os.path.dirname(os.path.abspath(ck)), exist_ok=True)
    base = os.path.splitext(ck)[0]
    hist = base + ".history"
    os.makedirs(hist, exist_ok=True)
    st = None
    if os.path.exists(ck):
        st = torch.load(ck, map_location="cpu", weights_only=True)
        model.load_state_dict(st["model"])
        step, train_s = int(st["global_step"]), float(st["train_seconds"])
        check_schedule(ck, st, args)
        print("resumed from %s (step %d, %.1f min)" % (ck, step, train_s / 60), flush=True)
    elif args.init:
        from safetensors import safe_open
        from safetensors.torch import load_file
        model.load_state_dict(load_file(args.init), strict=True)
        with safe_open(args.init, "pt") as f:
            md = f.metadata() or {}
        step = int(md.get("iterations", 0))
        train_s = float(md.get("train_minutes", 0)) * 60
        print("initialised from %s (its step %d, %.1f min)" % (args.init, step, train_s / 60), flush=True)
    model.to(device)
    if args.lr_drop:
        print("learning rate %g, then %s; at step %d: %g" % (
            args.lr, ", ".join("%g from step %d" % (v, s) for s, v in args.lr_drop), step, lr_at(args, step)),
            flush=True)
    if args.crop_from:
        print("crops %dx%d, then %s; at step %d: %dx%d" % (
            args.crop[0], args.crop[1], ", ".join("%dx%d from step %d" % (h, w, s) for s, (h, w) in args.crop_from),
            step, *crop_at(args, step)), flush=True)
    for name, what in P_SWITCHES:
        sw = getattr(args, name)
        if sw is not None:
            print("%s with probability %g from step %d; at step %d: %g" % (
                what, sw[1], sw[0], step, p_from_at(sw, args, step // args.crops_per_frame)), flush=True)
    opt = torch.optim.RMSprop(model.parameters(), lr=args.lr, alpha=0.9)
    if st is not None:
        opt.load_state_dict(st["optim"])
    ema, ema_model = None, None
    if args.ema > 0:
        import copy
        ema = Ema(model, args.ema, st.get("ema") if st is not None else None)
        ema_model = copy.deepcopy(model)
    logs = {}
    val_head = ["step", "train_min"] + VAL_KEYS
    for name, head in (("log", ["step", "train_min", "s_per_iter", "loss_l1", "bad3_pct", "lidar_density_pct"]),
                       ("val", val_head), ("val_ema", val_head)) + (
                       (("val_area", val_head), ("val_ema_area", val_head)) if uses_lidar(args.variant) else ()) + (
                       (("val_thin", val_head), ("val_ema_thin", val_head)) if os.path.isdir(args.heldout_thin)
                       and args.val_every > 0 else ()) + (
                       (("val_glass", val_head), ("val_ema_glass", val_head)) if os.path.isdir(args.heldout_glass)
                       and args.val_every > 0 else ()) + (
                       (("val_close", val_head), ("val_ema_close", val_head)) if scores_close(args) else ()):
        path = "%s.%s.csv" % (base, name)
        new = not os.path.exists(path)
        fh = open(path, "a", newline="")
        w = csv.writer(fh)
        if new:
            w.writerow(head)
            fh.flush()  # the header first, even if another process (revalidate.py) appends rows later
        logs[name] = (fh, w)
    meta = dict(variant=args.variant, widths=widths, crop=args.crop, seed=args.seed, lr=args.lr,
                lr_drop=" ".join("%d:%g" % d for d in args.lr_drop),
                crop_from=" ".join("%d:%dx%d" % (s, h, w) for s, (h, w) in args.crop_from),
                crops_per_frame=args.crops_per_frame, data_offset=args.data_offset, amp=args.amp)
    if ema is not None:
        meta["ema_decay"] = args.ema
    if uses_lidar(args.variant):
        meta["holes_p"] = args.holes_p
    for name, _ in P_SWITCHES:
        if getattr(args, name) is not None:
            meta[name] = "%d:%g" % getattr(args, name)
    val_frames = heldout_frames(args.heldout) if args.val_every > 0 else []
    # the same scenes with LiDAR-free areas; a model without LiDAR input would score the same on both
    area_frames = (heldout_frames(args.heldout, args.heldout_area)
                   if val_frames and uses_lidar(args.variant) and os.path.isdir(args.heldout_area) else [])
    thin_frames = heldout_frames(args.heldout_thin) if val_frames and os.path.isdir(args.heldout_thin) else []
    glass_frames = heldout_frames(args.heldout_glass) if val_frames and os.path.isdir(args.heldout_glass) else []
    close_frames = heldout_frames(args.heldout_close) if val_frames and scores_close(args) else []
    if args.heldout_max is not None:
        val_frames, area_frames, thin_frames, glass_frames, close_frames = (
            f[:args.heldout_max] for f in (val_frames, area_frames, thin_frames, glass_frames, close_frames))
    # the held-out sets this run is scored on (the stopping rule's score is the mean EPE over all of them):
    # (log suffix, folder name, frames), in curve.HELDOUT_SETS's order and names, which ship.py reads them by
    scored_frames = {"": val_frames, "area": area_frames, "thin": thin_frames, "glass": glass_frames,
                     "close": close_frames}
    sets = [("_" + w if w else "", name, scored_frames[w]) for w, name in HELDOUT_SETS if scored_frames[w]]
    sets_name = "+".join(n for _, n, _ in sets)
    best_path = os.path.join(hist, "best.safetensors")
    best_epe = float("inf")
    if os.path.exists(best_path):
        from safetensors import safe_open
        with safe_open(best_path, "pt") as f:
            md = f.metadata() or {}
        if recorded_sets(md) == sets_name:  # a best scored on other sets does not compare
            best_epe = float(md.get("heldout_score", md.get("heldout_epe", "inf")))

    def export(path, stage, extra=None, m=None):
        E.export_model(m if m is not None else model, path,
                       dict(meta, iterations=step, train_minutes=round(train_s / 60, 1), stage=stage, **(extra or {})))

    def val_one(m, log, suffix, label):
        nonlocal best_epe
        t0 = time.time()
        extra = dict(weights=label, heldout_sets=sets_name)
        msg = "held-out at step %d (%s):" % (step, label)
        epes = []
        for suf, name, frames in sets:
            v = validate(m, frames, device)
            logs[log + suf][1].writerow([step, "%.2f" % (train_s / 60)] + ["%.4f" % v[k] for k in VAL_KEYS])
            logs[log + suf][0].flush()
            extra[name + "_epe"] = "%.4f" % v["disp_epe"]
            epes.append(v["disp_epe"])
            msg += " %s EPE %.3f bad3 %.2f%% (noc EPE %.3f, input-LiDAR bad3 %.2f%%);" % (
                name, v["disp_epe"], v["disp_bad3"], v["noc_epe"], v["ll_bad3"])
        score = float(np.mean(epes))  # the stopping rule's score (ship.py): the mean EPE over the sets
        extra["heldout_score"] = "%.4f" % score
        msg += " score %.3f" % score
        snap = os.path.join(hist, "step-%d%s.safetensors" % (step, suffix))
        export(snap, "snapshot", extra, m)
        msg += "  [%.0f s]" % (time.time() - t0)
        if score < best_epe:
            best_epe = score
            shutil.copyfile(snap, best_path + ".tmp")
            os.replace(best_path + ".tmp", best_path)
            msg += "  (best so far)"
        print(msg, flush=True)

    def val_and_snapshot():
        # the stopping rule: best.safetensors is the lowest held-out EPE over every snapshot, raw or averaged
        val_one(model, "val", "", "raw")
        if ema is not None and not STOP:  # asked to stop: the averaged weights wait for the next validation
            val_one(ema.into(ema_model), "val_ema", "-ema", "ema %g" % ema.decay)

    stream = FrameStream(args, step // args.crops_per_frame)
    frame, frame_k = None, -1
    last_ck = time.time()
    avg = []
    # a scheduled validation that a stop interrupted is made up for; a resume at any other step trains on
    if val_frames and step > 0 and step % args.val_every == 0 and \
            not glob.glob(os.path.join(hist, "step-%d.safetensors" % step)):
        val_and_snapshot()
    try:
        while train_s < args.minutes * 60 and step < args.max_iters and not STOP:
            t0 = time.time()
            k = step // args.crops_per_frame
            while frame_k < k:
                frame, frame_k = stream.next(), stream.k - 1
            l, r, sl, sr, gt = crop(args, step, frame, device)
            for g in opt.param_groups:
                g["lr"] = lr_at(args, step)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.amp == "bf16"):
                out = T.forward_train(model, l, r, sl, sr)
            out = out.float()
            valid = gt > 0
            err = (out - gt).abs()[valid]
            loss = err.mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if ema is not None:
                ema.update(model)
            step += 1
            if device.type == "cuda":
                torch.cuda.synchronize()
            dt = time.time() - t0
            train_s += dt
            with torch.no_grad():  # the log's bad3_pct: |e| >= 3 px and >= 5% (the authors' err_3px)
                g = gt[valid]
                bad3 = ((err >= 3) & (err >= 0.05 * g)).float().mean().item() * 100
            avg.append((loss.item(), bad3, dt))
            if step % 25 == 0:
                a = np.mean(avg, 0)
                logs["log"][1].writerow([step, "%.2f" % (train_s / 60), "%.3f" % a[2], "%.4f" % a[0],
                                         "%.2f" % a[1], "%.2f" % (100 * (sl > 0).float().mean().item())])
                logs["log"][0].flush()
                print("step %d  %.1f min  %.2f s/it  L1 %.3f  bad3 %.1f%%" % (step, train_s / 60, a[2], a[0],
                                                                            a[1]), flush=True)
                avg = []
            if val_frames and step % args.val_every == 0:
                # the checkpoint first: a run killed during the (slow) validation loses nothing
                save_ckpt(ck, model, opt, step, train_s, ema, schedule_of(args))
                last_ck = time.time()
                val_and_snapshot()
            if time.time() - last_ck > args.ckpt_min * 60:
                save_ckpt(ck, model, opt, step, train_s, ema, schedule_of(args))
                last_ck = time.time()
    finally:
        stream.close()
        path = save_ckpt(ck, model, opt, step, train_s, ema, schedule_of(args))
        print("checkpoint %s (step %d)" % (path, step), flush=True)
    if val_frames and step % args.val_every != 0:
        val_and_snapshot()
    if args.export:
        export(args.export, "final")
        print("exported %s" % args.export, flush=True)
    for fh, _ in logs.values():
        fh.close()


if __name__ == "__main__":
    main()
