#!/usr/bin/env python3
"""Does a model keep exact LiDAR points, and where does it not? On the Middlebury frames (dense ground truth,
LiDAR simulated by the engine's own sensor) and, optionally, on the synthetic held-out scenes.

For each Middlebury frame it writes the simulated input (`cargo run --release --example simulated_lidar`, the
sensor `ccvnorm eval --layout middlebury` uses), runs `ccvnorm eval --score-input-pixels --save-disparity` with
the weights, and prints, at the input points that have ground truth:
  * how exact the input itself is: the share more than 3 px off the ground truth, its MAE, and that share within
    3 px of a depth edge and further away (a sensor beside the camera sees past foreground edges);
  * at the *exact* input points (within 1 px of the ground truth), the share where the model is more than 3 px
    off the ground truth, overall and by distance to the nearest depth edge (tools/real_eval.py's edges:
    neighbouring ground-truth pixels more than 2 px apart).
With --synthetic DIR (a tools/train/make_heldout.py folder; needs PyTorch) the same for those scenes, run with the
PyTorch reference (tools/reference/ccvnorm_ref.py), at input points under 100 px of disparity.

    python3 tools/edge_agreement.py [--weights weights/ccvnorm_full.safetensors] [--synthetic tools/train/heldout]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "train"))
import pngio  # noqa: E402
from baselines import ccvnorm_eval  # noqa: E402
from real_eval import edge_distance, read_disp16  # noqa: E402

FRAMES = [("Motorcycle", "data/middlebury-motorcycle"), ("Aloe", "data/middlebury-aloe")]
EDGE_BANDS = [(0, 2), (2, 5), (5, 10), (10, 20), (20, None)]
EXACT = 1.0   # an input point within this many px of the ground truth is exact
OFF = 3.0     # bad-3


def read_pfm(path):
    """A disparity PFM with 0 for "no value" (Middlebury's inf, and anything not positive)."""
    try:
        im = pngio.read_pfm(path)
    except pngio.ImageError as e:
        raise SystemExit(str(e)) from None
    return np.where(np.isfinite(im) & (im > 0), im, 0).astype(np.float32)


def ground_truth(ds):
    for name in ("disp_gt.pfm", "disp_gt.png"):
        p = os.path.join(ROOT, ds, name)
        if os.path.exists(p):
            return p, (read_pfm(p) if name.endswith(".pfm") else read_disp16(p))
    raise SystemExit("%s: no disp_gt.pfm or disp_gt.png" % ds)


def stats(pred, lidar, gt, dist):
    """The row of one frame (see the module docstring); dist: distance to the nearest depth edge."""
    k = (lidar > 0) & (gt > 0)
    if not k.any():
        raise SystemExit("no input point has ground truth")
    e_in = np.abs(lidar - gt)
    near = k & (dist <= 3)
    far = k & (dist > 3)
    ex = k & (e_in <= EXACT)
    off = np.abs(pred - gt) > OFF
    row = dict(points=int(k.sum()), input_off=100 * float((e_in[k] > OFF).mean()), input_mae=float(e_in[k].mean()),
               input_off_near=100 * float((e_in[near] > OFF).mean()) if near.any() else float("nan"),
               input_off_far=100 * float((e_in[far] > OFF).mean()) if far.any() else float("nan"),
               exact=100 * float(ex.sum() / k.sum()), model_off=100 * float(off[ex].mean()), bands=[])
    for lo, hi in EDGE_BANDS:
        s = ex & (dist >= lo) & ((dist < hi) if hi is not None else True)
        row["bands"].append((int(s.sum()), 100 * float(off[s].mean()) if s.any() else float("nan"),
                             100 * float((off & s).sum() / max(int((off & ex).sum()), 1))))
    return row


def middlebury(a, ds):
    gt_path, gt = ground_truth(ds)
    name = os.path.basename(ds)
    work = os.path.join(a.out, name)
    os.makedirs(work, exist_ok=True)
    lidar_path = os.path.join(work, "lidar_left.pfm")
    p = subprocess.run([a.sim, gt_path, lidar_path], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit("failed: %s %s %s\n%s" % (a.sim, gt_path, lidar_path, p.stderr[-2000:]))
    ccvnorm_eval(a.bin, ["--dataset", ds, "--layout", "middlebury", "--weights", a.weights, "--scale", "1",
                         "--score-input-pixels", "--save-disparity"], os.path.relpath(os.path.join(work, "eval"), ROOT))
    pred = read_disp16(os.path.join(work, "eval", "disparity", name + ".png"))
    lidar = read_pfm(lidar_path)
    if pred.shape != gt.shape or lidar.shape != gt.shape:
        raise SystemExit("%s: sizes differ (prediction %s, LiDAR %s, ground truth %s)"
                         % (ds, pred.shape, lidar.shape, gt.shape))
    dist = edge_distance(gt)
    if dist is None:
        raise SystemExit("%s: ground truth too sparse for depth edges" % gt_path)
    return stats(pred, lidar, gt, dist)


def synthetic(a):
    sys.path.insert(0, os.path.join(HERE, "train"))
    sys.path.insert(0, os.path.join(HERE, "reference"))
    import torch
    import ccvnorm_ref as R
    import eval as E
    torch.set_num_threads(a.threads)
    m, _ = E.load_model(a.weights)
    preds, lids, gts, dists = [], [], [], []
    for _, f in E.frames(a.synthetic):
        t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).float()  # noqa: E731
        with torch.no_grad():
            pred = R.forward(m, t(f["left"].transpose(2, 0, 1) / 255.0)[None],
                             t(f["right"].transpose(2, 0, 1) / 255.0)[None], t(f["ll"])[None, None],
                             t(f["lr"])[None, None])[0, 0].numpy()
        g = f["disp"].astype(np.float32)
        d = edge_distance(g)
        lid = np.where(g < 100, f["ll"], 0).astype(np.float32)  # the disparities of the Middlebury frames
        preds.append(pred)
        lids.append(lid)
        gts.append(g)
        dists.append(d)
    cat = lambda xs: np.concatenate([x.ravel() for x in xs])  # noqa: E731
    return stats(cat(preds), cat(lids), cat(gts), cat(dists))


def table(rows):
    out = ["| frame | input points with GT | input > 3 px off (within 3 px of an edge / further) | input MAE px | "
           "exact (<= 1 px) | model > 3 px off at exact points | by distance to an edge: "
           + " / ".join("%d–%s px" % (lo, hi if hi is not None else "") for lo, hi in EDGE_BANDS) + " |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for label, r in rows:
        out.append("| %s | %d | %.2f%% (%.1f / %.2f) | %.3f | %.1f%% | %.2f%% | %s |" % (
            label, r["points"], r["input_off"], r["input_off_near"], r["input_off_far"], r["input_mae"], r["exact"],
            r["model_off"], " / ".join("%.1f" % b[1] for b in r["bands"])))
    out.append("")
    out.append("Share of the model's misses at exact points, by the same bands: " + "; ".join(
        "%s %s" % (label, " / ".join("%.0f%%" % b[2] for b in r["bands"])) for label, r in rows))
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--weights", default="weights/ccvnorm_full.safetensors")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "ccvnorm"))
    ap.add_argument("--sim", default=os.path.join(ROOT, "target", "release", "examples", "simulated_lidar"))
    ap.add_argument("--synthetic", default=None, help="also a make_heldout.py folder (PyTorch reference)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=os.path.join(ROOT, "out", "edge_agreement"))
    a = ap.parse_args(argv)
    for p, how in ((a.bin, "cargo build --release"), (a.sim, "cargo build --release --example simulated_lidar")):
        if not os.path.exists(p):
            raise SystemExit("%s: not built (%s)" % (p, how))
    rows = [(label, middlebury(a, ds)) for label, ds in FRAMES]
    if a.synthetic:
        rows.append(("synthetic (%s), disparity < 100 px" % os.path.relpath(a.synthetic, ROOT), synthetic(a)))
    print(table(rows))


if __name__ == "__main__":
    main()
