#!/usr/bin/env python3
"""Train the spec's model (tools/reference/ccvnorm_ref.py) on synthetic stereo + LiDAR (tools/train/synth.py).

Authors' settings (ARCHITECTURE.md §12) kept: batch 1, model.train() (batch statistics in BN and CCVNorm,
running buffers updated with momentum 0.1), L1 loss averaged over valid GT pixels (gt > 0), RMSprop(lr=1e-3,
alpha=0.9, other settings default), constant lr, no augmentation beyond the random crop, authors' net_init.
Reduced for 1 CPU core: narrow widths (F, c1, c2, c3) and small crops; maxdisp stays 192.

Data stream is deterministic: frame k = synth.make_frame(seed + k, 256, 512); iteration i uses frame i // 2 and a
random crop drawn from a generator seeded with (seed, i). Checkpoints (every --ckpt-min minutes) hold model,
optimiser, global_step and accumulated training time; a restarted run resumes from the latest one.

    nice -n 10 python tools/train/train.py --variant categorical_hier --run full --minutes 55 \\
        --export weights/ccvnorm_full.safetensors
"""

from __future__ import annotations

import argparse
import csv
import glob
import os
import sys
import time

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import trainable as T  # noqa: E402
from synth import make_frame  # noqa: E402
import export as E  # noqa: E402

FRAME_H, FRAME_W = 256, 512
CROPS_PER_FRAME = 2


def get_args(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--variant", default="categorical_hier", choices=["categorical_hier", "gcnet", "categorical",
                                                                    "continuous"])
    p.add_argument("--run", required=True, help="run name: checkpoints in tools/train/ckpt/<run>/")
    p.add_argument("--F", type=int, default=16)
    p.add_argument("--c1", type=int, default=16)
    p.add_argument("--c2", type=int, default=32)
    p.add_argument("--c3", type=int, default=32)
    p.add_argument("--maxdisp", type=int, default=192)
    p.add_argument("--crop", type=int, nargs=2, default=[64, 256], metavar=("H", "W"))
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--minutes", type=float, default=55.0, help="training-time budget (accumulated over resumes)")
    p.add_argument("--max-iters", type=int, default=10 ** 9)
    p.add_argument("--ckpt-min", type=float, default=5.0)
    p.add_argument("--export", default=None, help="safetensors path written at --export-early-min and at the end")
    p.add_argument("--export-early-min", type=float, default=10.0)
    p.add_argument("--threads", type=int, default=1)
    return p.parse_args(argv)


def latest_ckpt(d):
    files = glob.glob(os.path.join(d, "giter-*.ckpt"))
    if not files:
        return None
    return max(files, key=lambda f: int(os.path.basename(f)[6:-5]))


def sample(args, step, cache):
    k = step // CROPS_PER_FRAME
    if cache.get("k") != k:
        cache["k"] = k
        cache["f"] = make_frame(args.seed * 1_000_003 + k, FRAME_H, FRAME_W)
    f = cache["f"]
    rng = np.random.default_rng([args.seed, step])
    ch, cw = args.crop
    y0 = int(rng.integers(0, FRAME_H - ch + 1))
    x0 = int(rng.integers(0, FRAME_W - cw + 1))
    sl = (slice(y0, y0 + ch), slice(x0, x0 + cw))

    def img(a):
        return torch.from_numpy(np.ascontiguousarray(a[sl].transpose(2, 0, 1)) / 255.0).float()[None]

    def one(a):
        return torch.from_numpy(np.ascontiguousarray(a[sl])).float()[None, None]

    return img(f["left"]), img(f["right"]), one(f["lidar_left"]), one(f["lidar_right"]), one(f["disp"])


def save_ckpt(d, model, opt, step, train_s):
    path = os.path.join(d, "giter-%d.ckpt" % step)
    torch.save({"model": model.state_dict(), "optim": opt.state_dict(), "epoch": 0, "global_step": step,
                "train_seconds": train_s}, path + ".tmp")
    os.replace(path + ".tmp", path)
    for old in glob.glob(os.path.join(d, "giter-*.ckpt")):
        if old != path and os.path.basename(old) != os.path.basename(path):
            if int(os.path.basename(old)[6:-5]) < step - 1:
                keep_every = 1000
                if int(os.path.basename(old)[6:-5]) % keep_every != 0:
                    os.remove(old)
    return path


def main(argv=None):
    args = get_args(argv)
    torch.set_num_threads(args.threads)
    widths = dict(F=args.F, c1=args.c1, c2=args.c2, c3=args.c3, maxdisp=args.maxdisp)
    ckdir = os.path.join(HERE, "ckpt", args.run)
    os.makedirs(ckdir, exist_ok=True)
    model = T.build(args.variant, widths, seed=args.seed).train()
    T.CL = True
    for m in model.modules():
        if isinstance(m, (torch.nn.Conv3d, torch.nn.ConvTranspose3d)):
            m.to(memory_format=torch.channels_last_3d)
    opt = torch.optim.RMSprop(model.parameters(), lr=args.lr, alpha=0.9)
    step, train_s = 0, 0.0
    ck = latest_ckpt(ckdir)
    if ck:
        st = torch.load(ck, map_location="cpu", weights_only=True)
        model.load_state_dict(st["model"])
        opt.load_state_dict(st["optim"])
        step, train_s = int(st["global_step"]), float(st["train_seconds"])
        print("resumed from %s (step %d, %.1f min)" % (ck, step, train_s / 60), flush=True)
    log_path = os.path.join(ckdir, "log.csv")
    new_log = not os.path.exists(log_path)
    logf = open(log_path, "a", newline="")
    log = csv.writer(logf)
    if new_log:
        log.writerow(["step", "train_min", "s_per_iter", "loss_l1", "bad3_pct", "lidar_density_pct"])
    meta = dict(variant=args.variant, widths=widths, crop=args.crop, seed=args.seed, lr=args.lr)
    exported_early = train_s >= args.export_early_min * 60
    last_ck = time.time()
    cache = {}
    avg = []
    while train_s < args.minutes * 60 and step < args.max_iters:
        t0 = time.time()
        l, r, sl, sr, gt = sample(args, step, cache)
        out = T.forward_train(model, l, r, sl, sr)
        valid = gt > 0
        err = (out - gt).abs()[valid]
        loss = err.mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        dt = time.time() - t0
        train_s += dt
        with torch.no_grad():
            g = gt[valid]
            bad3 = ((err >= 3) & (err >= 0.05 * g)).float().mean().item() * 100
        avg.append((loss.item(), bad3, dt))
        if step % 25 == 0:
            a = np.mean(avg, 0)
            log.writerow([step, "%.2f" % (train_s / 60), "%.3f" % a[2], "%.4f" % a[0], "%.2f" % a[1],
                          "%.2f" % (100 * (sl > 0).float().mean().item())])
            logf.flush()
            print("step %d  %.1f min  %.2f s/it  L1 %.3f  bad3 %.1f%%" % (step, train_s / 60, a[2], a[0], a[1]),
                  flush=True)
            avg = []
        if time.time() - last_ck > args.ckpt_min * 60:
            save_ckpt(ckdir, model, opt, step, train_s)
            last_ck = time.time()
        if args.export and not exported_early and train_s >= args.export_early_min * 60:
            E.export_model(model, args.export, dict(meta, iterations=step, train_minutes=round(train_s / 60, 1),
                                                    stage="intermediate"))
            exported_early = True
            print("exported intermediate weights to %s" % args.export, flush=True)
    path = save_ckpt(ckdir, model, opt, step, train_s)
    print("final checkpoint %s" % path, flush=True)
    if args.export:
        E.export_model(model, args.export, dict(meta, iterations=step, train_minutes=round(train_s / 60, 1),
                                                stage="final"))
        print("exported %s" % args.export, flush=True)
    logf.close()


if __name__ == "__main__":
    main()
