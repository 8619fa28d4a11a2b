#!/usr/bin/env python3
"""Evaluate shipped weights in PyTorch (tools/reference/ccvnorm_ref.py, eval mode) on the held-out set.

Loads each safetensors file into the reference model (strict), runs ccvnorm_ref.forward on every
heldout/<frame>/, and reports per-image means (as the authors' metric.py) over valid GT pixels:
  EPE (= MAE, px), bad3 (% with |e| > 3 px), D1/err_3px (% with |e| >= 3 px and >= 5% of gt, the authors'
  err_3px); for all pixels (disp_gt) and non-occluded pixels (disp_noc).
Also: the raw left LiDAR at its own points, and OpenCV StereoSGBM (the peer settings of shared/data/README.md,
background-filled) if cv2 is installed.

    python tools/train/eval.py [--heldout tools/train/heldout] weights/ccvnorm_full.safetensors weights/gcnet.safetensors
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time

import numpy as np
import torch
from safetensors import safe_open
from safetensors.torch import load_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "reference"))
sys.path.insert(0, os.path.join(HERE, ".."))
import ccvnorm_ref as R  # noqa: E402
from pngio import read_png  # noqa: E402


def load_model(path):
    with safe_open(path, "pt") as f:
        md = f.metadata()
    widths = {k: int(md[k]) for k in ("F", "c1", "c2", "c3", "maxdisp")}
    m = R.build_model(md["variant"], **widths)
    m.load_state_dict(load_file(path), strict=True)
    return m.eval(), md


def metrics(pred, gt):
    v = gt > 0
    e = np.abs(pred[v] - gt[v])
    return dict(epe=float(e.mean()), bad3=float((e > 3).mean() * 100),
                d1=float(((e >= 3) & (e >= 0.05 * gt[v])).mean() * 100))


def frames(root):
    for d in sorted(glob.glob(os.path.join(root, "*", ""))):
        rd = lambda n: read_png(os.path.join(d, n))
        yield os.path.basename(os.path.dirname(d)), dict(
            left=rd("left.png"), right=rd("right.png"), disp=rd("disp_gt.png") / 256.0,
            noc=rd("disp_noc.png") / 256.0, ll=rd("lidar_left.png") / 256.0, lr=rd("lidar_right.png") / 256.0)


def sgbm(left, right, D=192):
    """tools/baselines.py's SGBM on an RGB pair (holes filled); (disparity, % SGBM itself gave)."""
    from baselines import sgbm as sgbm_bgr
    return sgbm_bgr(left[..., ::-1].copy(), right[..., ::-1].copy(), D, threads=1)


def summarize(rows):
    keys = rows[0].keys()
    return {k: float(np.mean([r[k] for r in rows])) for k in keys}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("weights", nargs="*")
    p.add_argument("--heldout", default=os.path.join(HERE, "heldout"))
    p.add_argument("--no-sgbm", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    data = list(frames(a.heldout))
    results = {}
    lid = [dict(metrics(np.where(f["ll"] > 0, f["ll"], 0), np.where(f["ll"] > 0, f["disp"], 0)),
                density=float((f["ll"] > 0).mean() * 100)) for _, f in data]
    results["lidar_left_at_points"] = summarize(lid)
    if not a.no_sgbm:
        try:
            rows_all, rows_noc = [], []
            for _, f in data:
                d, dens = sgbm(f["left"], f["right"])
                rows_all.append(dict(metrics(d, f["disp"]), density=dens))
                rows_noc.append(metrics(d, f["noc"]))
            results["sgbm_3way_filled"] = dict(all=summarize(rows_all), noc=summarize(rows_noc))
        except ImportError:
            pass
    for w in a.weights:
        m, md = load_model(w)
        rows_all, rows_noc, ts = [], [], []
        for _, f in data:
            t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).float()
            l = t(f["left"].transpose(2, 0, 1) / 255.0)[None]
            r = t(f["right"].transpose(2, 0, 1) / 255.0)[None]
            sl, sr = t(f["ll"])[None, None], t(f["lr"])[None, None]
            t0 = time.time()
            pred = R.forward(m, l, r, sl, sr)[0, 0].numpy()
            ts.append(time.time() - t0)
            rows_all.append(metrics(pred, f["disp"]))
            rows_noc.append(metrics(pred, f["noc"]))
        results[os.path.basename(w)] = dict(variant=md["variant"], iterations=md.get("iterations"),
                                             all=summarize(rows_all), noc=summarize(rows_noc),
                                             torch_cpu_s_per_frame=float(np.median(ts)))
    results["frames"] = len(data)
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
