#!/usr/bin/env python3
"""Error against LiDAR density on the shipped KITTI frame (the paper's Fig. 5), measured with ccvnorm itself.

The sweep is split by area (`--holdout`, default tiles:64:0: the held-out tiles are the ground truth and are
scored, the rest is the input); for each kept fraction of the input points (`ccvnorm eval --input-fraction F`, a
fixed per-pixel hash, smaller fractions are subsets of larger ones) every weights file and the LiDAR-only nearest
fill are scored on the same held-out points. GC-Net reads no LiDAR and OpenCV SGBM none either: each is one
number (SGBM from tools/real_eval.py's output, weights/real_eval.json). Writes density.csv and density.png.

    python3 tools/density_sweep.py --out DIR [--weights W1 ...] [--baseline W] [--fractions 0.25 0.5 1]

Needs `cargo build --release` and VK_DRIVER_FILES (lavapipe) or a GPU; matplotlib for the plot.
"""
import argparse
import csv
import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
from baselines import ccvnorm_eval  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--weights", nargs="+", default=["weights/ccvnorm_full.safetensors"])
    ap.add_argument("--baseline", default="weights/gcnet.safetensors")
    ap.add_argument("--holdout", default="tiles:64:0")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.1, 0.25, 0.5, 0.75, 1.0])
    ap.add_argument("--real-eval", default=os.path.join(ROOT, "weights", "real_eval.json"))
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    exe = os.path.join(ROOT, "target/release/ccvnorm")
    rows = []

    def evaluate(label, extra, frac):
        o = os.path.join(a.out, "eval_%s_%.2f" % (label, frac))
        mean = ccvnorm_eval(exe, ["--dataset", "data/kitti", "--layout", "kitti-velodyne", "--holdout", a.holdout,
                                  "--input-fraction", "%g" % frac, "--scale", "1"] + extra, o)
        r = dict(fraction=frac, method=label, bad3=100 * mean["bad_3px"], err3=100 * mean["err_3px"],
                 mae=mean["mae_px"], rmse=mean["rmse_px"], scored_px=mean["disp_valid_px"],
                 input_px=mean["input_px"])
        print(r, flush=True)
        return r

    base = None
    for frac in a.fractions:
        rows.append(evaluate("lidar-nearest", ["--method", "lidar-nearest"], frac))
        for w in a.weights:
            rows.append(evaluate(os.path.basename(w).split(".")[0], ["--weights", w], frac))
        if base is None and a.baseline:
            base = evaluate(os.path.basename(a.baseline).split(".")[0], ["--weights", a.baseline], frac)
            base["fraction"] = "any (no LiDAR input)"
            rows.append(base)
    if len({r["scored_px"] for r in rows}) != 1:
        sys.exit("the runs were scored on different pixels: %s" % sorted({r["scored_px"] for r in rows}))
    sgbm = None
    if os.path.exists(a.real_eval):
        rj = json.load(open(a.real_eval))
        sgbm = rj.get("stereo only: OpenCV SGBM | KITTI frame, hold-out %s" % a.holdout)
    with open(os.path.join(a.out, "density.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        wr.writeheader()
        wr.writerows(rows)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for lab in ["lidar-nearest"] + [os.path.basename(w).split(".")[0] for w in a.weights]:
        rs = [r for r in rows if r["method"] == lab]
        style = "k.--" if lab == "lidar-nearest" else "o-"
        name = "LiDAR only: nearest input point" if lab == "lidar-nearest" else lab
        ax[0].plot([r["fraction"] for r in rs], [r["bad3"] for r in rs], style, label=name)
        ax[1].plot([r["fraction"] for r in rs], [r["mae"] for r in rs], style, label=name)
    if base:
        lab = base["method"] + " (RGB only)"
        ax[0].axhline(base["bad3"], color="C1", ls="-.", label=lab)
        ax[1].axhline(base["mae"], color="C1", ls="-.", label=lab)
    if sgbm:
        ax[0].axhline(100 * sgbm["bad_3px"], color="gray", ls=":", label="OpenCV StereoSGBM")
        ax[1].axhline(sgbm["mae_px"], color="gray", ls=":", label="OpenCV StereoSGBM")
    ax[0].set_ylabel("bad-3 % (|e| > 3 px), held-out points")
    ax[1].set_ylabel("MAE px, held-out points")
    for x in ax:
        x.set_xlabel("fraction of the input LiDAR points kept")
        x.grid(alpha=0.3)
        x.legend(fontsize=8)
    fig.suptitle("KITTI frame, LiDAR held out by %s: error against input density (ccvnorm eval)" % a.holdout)
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "density.png"), dpi=100)
    print("wrote", os.path.join(a.out, "density.csv"), os.path.join(a.out, "density.png"))


if __name__ == "__main__":
    main()
