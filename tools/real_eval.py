#!/usr/bin/env python3
"""Scores every shipped model and both trivial baselines on the project's real frames, on the same pixels.

For each real frame and hold-out it runs the project's own `ccvnorm eval` three ways:
  * `--method lidar-nearest`: LiDAR only, each pixel takes its nearest input point (no images);
  * `--method files` on OpenCV StereoSGBM disparities (stereo only; parameters below, made here);
  * `--method model` for each weights file;
and prints one markdown table per metric (rows = methods, columns = frame / hold-out). `ccvnorm eval` decides
the scored pixels (ground truth inside the held-out area, never at an input LiDAR pixel), so every row is scored
on exactly the same pixels with the same code.

    python3 tools/real_eval.py [--weights weights/ccvnorm_full.safetensors weights/gcnet.safetensors]
                               [--out out/real_eval] [--bin target/release/ccvnorm] [--md FILE] [--json FILE]

SGBM (opencv-python-headless): minDisparity 0, numDisparities D (192 for KITTI, 64 for the quarter-size
Middlebury frame, whose ground truth spans 7-60 px), blockSize 5, P1 8*3*25, P2 32*3*25, disp12MaxDiff 1,
uniquenessRatio 10, speckleWindowSize 100, speckleRange 2, preFilterCap 63, MODE_SGBM_3WAY, BGR input; holes
(negative output) filled per row with the smaller of the two bordering values as the KITTI devkit does (row ends
extrapolated), so SGBM gives a disparity at every pixel like the other rows.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# (label, dataset folder, layout, frame name as ccvnorm names it, SGBM numDisparities, hold-outs)
FRAMES = [
    ("KITTI frame", "data/kitti", "kitti-velodyne", "kitti", 192, ["tiles:64:0", "tiles:64:1", "bands:32:0"]),
    ("Motorcycle", "data/middlebury-motorcycle", "middlebury", "middlebury-motorcycle", 64,
     ["none", "tiles:64:0"]),
]

METRICS = [("bad_3px", "bad-3 % (|e| > 3 px)", 100.0), ("mae_px", "MAE px", 1.0),
           ("err_3px", "err_3px % (|e| >= 3 px and >= 5%, the authors')", 100.0),
           ("bad_1px", "bad-1 % (|e| > 1 px)", 100.0), ("rmse_px", "RMSE px", 1.0),
           ("input_bad_3px", "disagreement with its own input LiDAR: bad-3 % at the input points", 100.0)]


def read_png_rgb(path):
    import cv2
    im = cv2.imread(path, cv2.IMREAD_COLOR)
    if im is None:
        raise SystemExit("%s: cannot read" % path)
    return im


def fill_holes(d):
    """KITTI devkit background interpolation: each hole takes the smaller of its bordering values per row."""
    out = d.copy()
    h, w = d.shape
    for y in range(h):
        row = out[y]
        valid = row > 0
        if not valid.any():
            row[:] = 0
            continue
        x = 0
        while x < w:
            if valid[x]:
                x += 1
                continue
            x0 = x
            while x < w and not valid[x]:
                x += 1
            left = row[x0 - 1] if x0 > 0 else None
            right = row[x] if x < w else None
            v = min(v for v in (left, right) if v is not None)
            row[x0:x] = v
    return out


def sgbm(left_path, right_path, ndisp):
    import cv2
    cv2.setNumThreads(2)
    l, r = read_png_rgb(left_path), read_png_rgb(right_path)
    s = cv2.StereoSGBM_create(minDisparity=0, numDisparities=ndisp, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25,
                              disp12MaxDiff=1, uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
                              preFilterCap=63, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    d = s.compute(l, r).astype(np.float32) / 16.0
    d[d <= 0] = 0
    return fill_holes(d)


def write_kitti_png(path, d):
    import cv2
    v = np.clip(np.round(d * 256.0), 0, 65535).astype(np.uint16)
    v[d <= 0] = 0
    if not cv2.imwrite(path, v):
        raise SystemExit("%s: cannot write" % path)


def left_right(ds):
    for l, r in (("left.png", "right.png"), ("im0.png", "im1.png")):
        if os.path.exists(os.path.join(ds, l)):
            return os.path.join(ds, l), os.path.join(ds, r)
    raise SystemExit("%s: no left/right images" % ds)


def run_eval(binary, ds, layout, holdout, out, extra):
    cmd = [binary, "eval", "--dataset", ds, "--layout", layout, "--holdout", holdout, "--out", out] + extra
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit("failed: %s\n%s%s" % (" ".join(cmd), p.stdout, p.stderr))
    with open(os.path.join(ROOT, out, "metrics.json")) as f:
        return json.load(f)["mean"]


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", nargs="+", default=["weights/ccvnorm_full.safetensors", "weights/gcnet.safetensors"])
    ap.add_argument("--out", default="out/real_eval")
    ap.add_argument("--bin", default="target/release/ccvnorm")
    ap.add_argument("--md", default=None, help="also write the tables to this markdown file")
    ap.add_argument("--json", default=None, help="also write every mean row to this JSON file")
    ap.add_argument("--frames", nargs="*", default=None, help="only these frame labels")
    a = ap.parse_args(argv)
    os.makedirs(os.path.join(ROOT, a.out), exist_ok=True)
    methods = [("LiDAR only: nearest input point", ["--method", "lidar-nearest"])]
    methods.append(("stereo only: OpenCV SGBM", None))
    for w in a.weights:
        methods.append((os.path.basename(w), ["--weights", w]))
    results = {}   # (method, column) -> mean row
    columns = []
    for label, ds, layout, fname, ndisp, holdouts in FRAMES:
        if a.frames and label not in a.frames:
            continue
        sg_dir = os.path.join(a.out, "sgbm", fname)
        os.makedirs(os.path.join(ROOT, sg_dir), exist_ok=True)
        lp, rp = left_right(os.path.join(ROOT, ds))
        write_kitti_png(os.path.join(ROOT, sg_dir, fname + ".png"), sgbm(lp, rp, ndisp))
        for ho in holdouts:
            col = "%s, hold-out %s" % (label, ho)
            columns.append(col)
            for mname, extra in methods:
                if extra is None:
                    extra = ["--method", "files", "--disparity-dir", sg_dir]
                tag = "%s_%s_%s" % (fname, ho.replace(":", "-"), mname.split(":")[0].replace(" ", "_"))
                row = run_eval(a.bin, ds, layout, ho, os.path.join(a.out, tag), extra)
                results[(mname, col)] = row
                print("%-40s %-34s bad-3 %6.2f%%  MAE %6.3f px  (%d px scored)" % (
                    mname, col, 100 * row["bad_3px"], row["mae_px"], row["disp_valid_px"]), flush=True)
    for c in columns:
        counts = {m: results[(m, c)]["disp_valid_px"] for m, _ in methods}
        if len(set(counts.values())) != 1:
            raise SystemExit("%s: the methods were scored on different pixels: %s" % (c, counts))
    lines = []
    for key, title, scale in METRICS:
        lines.append("**%s**\n" % title)
        lines.append("| method | " + " | ".join(columns) + " |")
        lines.append("| --- |" + " --- |" * len(columns))
        for mname, _ in methods:
            cells = []
            for c in columns:
                v = results[(mname, c)].get(key)
                cells.append("—" if v is None else ("%.2f" % (v * scale) if scale != 1 else "%.3f" % v))
            lines.append("| %s | %s |" % (mname, " | ".join(cells)))
        lines.append("")
    px = ["%s: %d" % (c, results[(methods[0][0], c)]["disp_valid_px"]) for c in columns]
    lines.append("Scored pixels (the same for every row): " + "; ".join(px) + ".")
    text = "\n".join(lines)
    print()
    print(text)
    if a.md:
        with open(a.md, "w") as f:
            f.write(text + "\n")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"%s | %s" % k: v for k, v in results.items()}, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
