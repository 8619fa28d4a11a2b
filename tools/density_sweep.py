#!/usr/bin/env python3
"""Error against LiDAR density on the shipped KITTI frame (the paper's Fig. 5), measured with ccvnorm itself.

For each kept fraction of the input LiDAR (0.1 ... 1.0 of the even Velodyne points; the odd points, projected
into the left view, are the held-out ground truth at every density) it builds the frame with
`examples/kitti_split`, runs `ccvnorm eval --layout kitti2015 --lidar-format disparity` for every weights file,
and writes a CSV and a PNG plot (bad-3 % and MAE px against the fraction). The `--baseline` (plain GC-Net) reads no
LiDAR, so it is evaluated once and drawn as a horizontal line.

    tools/.venv/bin/python tools/density_sweep.py --out DIR [--weights W1 ...] [--baseline W] [--sgbm BAD3]

Needs `cargo build --release --examples` and VK_DRIVER_FILES (lavapipe) or a GPU; matplotlib for the plot.
"""
import argparse
import csv
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(cmd):
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit("failed: %s\n%s" % (" ".join(cmd), p.stderr[-2000:]))
    return p


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--weights", nargs="+", default=["weights/ccvnorm_full.safetensors"])
    ap.add_argument("--baseline", default="weights/gcnet.safetensors")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.1 * i for i in range(1, 11)])
    ap.add_argument("--sgbm", type=float, default=23.27,
                    help="SGBM bad-3 %% on this frame (../shared/data/README.md, against all sweep points)")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    exe = os.path.join(ROOT, "target/release/ccvnorm")
    split = os.path.join(ROOT, "target/release/examples/kitti_split")
    rows = []

    def evaluate(d, w, frac, npts):
        o = os.path.join(d, "eval_" + os.path.basename(w).split(".")[0])
        run([exe, "eval", "--dataset", d, "--layout", "kitti2015", "--lidar-format", "disparity",
             "--weights", w, "--out", o])
        mean = json.load(open(os.path.join(o, "metrics.json")))["mean"]
        r = dict(fraction=round(frac, 2), weights=os.path.basename(w),
                 bad3=100 * mean["err_3px"], mae=mean["mae_px"], rmse=mean["rmse_px"], points=npts)
        print(r, flush=True)
        return r

    base = None
    for frac in a.fractions:
        d = os.path.join(a.out, "frame_%.1f" % frac)
        p = run([split, d, "%.3f" % frac])
        npts = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""
        for w in a.weights:
            rows.append(evaluate(d, w, frac, npts))
        if base is None and a.baseline:
            base = evaluate(d, a.baseline, frac, npts)
            base["fraction"] = "any (no LiDAR input)"
            rows.append(base)
    with open(os.path.join(a.out, "density.csv"), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        wr.writeheader()
        wr.writerows(rows)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for w in a.weights:
        rs = [r for r in rows if r["weights"] == os.path.basename(w)]
        lab = os.path.basename(w).split(".")[0]
        ax[0].plot([r["fraction"] for r in rs], [r["bad3"] for r in rs], "o-", label=lab)
        ax[1].plot([r["fraction"] for r in rs], [r["mae"] for r in rs], "o-", label=lab)
    if base:
        lab = base["weights"].split(".")[0] + " (RGB only)"
        ax[0].axhline(base["bad3"], color="C1", ls="-.", label=lab)
        ax[1].axhline(base["mae"], color="C1", ls="-.", label=lab)
    ax[0].axhline(a.sgbm, color="gray", ls="--", label="OpenCV StereoSGBM (all points)")
    ax[0].set_ylabel("bad-3 % (held-out LiDAR points)")
    ax[1].set_ylabel("MAE px (held-out LiDAR points)")
    for x in ax:
        x.set_xlabel("fraction of the input LiDAR points kept")
        x.grid(alpha=0.3)
        x.legend()
    fig.suptitle("KITTI frame, 352x1216: error against LiDAR density (ccvnorm on lavapipe)")
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "density.png"), dpi=110)
    print("wrote", os.path.join(a.out, "density.csv"), os.path.join(a.out, "density.png"))


if __name__ == "__main__":
    main()
