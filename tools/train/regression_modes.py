#!/usr/bin/env python3
"""Scores alternatives to the soft-argmin on the synthetic held-out sets, from one forward pass per frame.

The network's last step (§6) turns the cost volume into a disparity by the expectation of softmax(-cost) over all
levels. At a depth edge the distribution can have two peaks, one per surface, and the expectation lands between
them: a disparity that belongs to neither, counted by bad-3. A common remedy replaces the expectation by one over
a window of +-K levels around the most probable level (the argmax), renormalised. This tool measures what that
would buy on the held-out sets the stopping rule uses (tools/train/train.py's validation: plain, LiDAR-free areas,
thin structures, glass), on exactly their pixels and with the same metrics, for K in --windows, beside the plain
soft-argmin and the argmax itself. It never reads a real frame, so it can choose the regression as honestly as
ship.py chooses a checkpoint.

    python3 tools/train/regression_modes.py weights/ccvnorm_full.safetensors [--windows 2 4 6 8 12 16]
                                             [--json FILE]

Prints one markdown table, a row per mode and a column per set (EPE px / bad-3 % / bad-3 % at the input LiDAR
points), with the mean EPE over the sets (the stopping rule's score).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "reference"))
import ccvnorm_ref as R  # noqa: E402
from eval import load_model, metrics  # noqa: E402
from train import heldout_frames  # noqa: E402


class _OnlyCost(dict):
    """A `capture` for R.forward that keeps only l37, the cost volume before the soft-argmin (the whole
    capture would hold every 3D layer's output)."""

    def __setitem__(self, name, value):
        if name == "l37":
            super().__setitem__(name, value)


def regressions(cost37: torch.Tensor, windows) -> dict:
    """[1,1,D,H,W] cost -> {mode: [H,W] disparity}: the soft-argmin (the reference's, in float64), the argmax,
    and windowed soft-argmins."""
    c = cost37[0, 0].double()
    p = torch.softmax(-c, dim=0)
    d = torch.arange(c.shape[0], dtype=p.dtype).view(-1, 1, 1)
    k = p.argmax(0, keepdim=True).to(p.dtype)
    out = {"soft-argmin": R.soft_argmin(cost37.double())[0, 0], "argmax": k[0]}
    for K in windows:
        pw = p * ((d - k).abs() <= K).to(p.dtype)
        out["window +-%d" % K] = (pw * d).sum(0) / pw.sum(0)
    return {n: v.float().numpy() for n, v in out.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("weights")
    ap.add_argument("--windows", type=int, nargs="+", default=[2, 4, 6, 8, 12, 16])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", default=None, help="also write the numbers here")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    model, md = load_model(a.weights)
    sets = [("plain", os.path.join(HERE, "heldout"), None)]
    if md["variant"] != "gcnet":
        sets.append(("LiDAR-free areas", os.path.join(HERE, "heldout"), os.path.join(HERE, "heldout_area")))
    sets += [("thin", os.path.join(HERE, "heldout_thin"), None), ("glass", os.path.join(HERE, "heldout_glass"), None)]

    res = {}
    for name, root, lidar_root in sets:
        rows = {}
        for f in heldout_frames(root, lidar_root):
            t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).float()  # noqa: E731
            cap = _OnlyCost()
            R.forward(model, t(f["left"].transpose(2, 0, 1) / 255.0)[None],
                      t(f["right"].transpose(2, 0, 1) / 255.0)[None], t(f["ll"])[None, None],
                      t(f["lr"])[None, None], capture=cap)
            h, w = f["disp"].shape
            for mode, pred in regressions(cap["l37"][..., :h, :w], a.windows).items():
                m, ml = metrics(pred, f["disp"]), metrics(pred, f["ll"])
                rows.setdefault(mode, []).append((m["epe"], m["bad3"], ml["bad3"]))
        res[name] = {m: [float(x) for x in np.mean(r, axis=0)] for m, r in rows.items()}

    modes = list(next(iter(res.values())))
    print("%s (%s), EPE px / bad-3 %% / bad-3 %% at the input LiDAR points, per-frame means\n"
          % (os.path.basename(a.weights), md["variant"]))
    print("| regression | " + " | ".join(res) + " | score (mean EPE) |")
    print("|---" * (len(res) + 2) + "|")
    for m in modes:
        cells = ["%.3f / %.2f / %.2f" % tuple(res[s][m]) for s in res]
        print("| %s | %s | %.3f |" % (m, " | ".join(cells), np.mean([res[s][m][0] for s in res])))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(dict(weights=a.weights, sets=res), fh, indent=1)


if __name__ == "__main__":
    main()
