"""What the evaluation tools share: the stereo-only baseline (OpenCV StereoSGBM with the KITTI devkit's hole
fill) and `ccvnorm eval` called as a function.

Used by tools/real_eval.py, tools/density_sweep.py, tools/train/curve.py and tools/train/eval.py, so that every
table of the project scores SGBM the same way.

SGBM (opencv-python-headless): minDisparity 0, numDisparities D, blockSize 5, P1 8*3*25, P2 32*3*25,
disp12MaxDiff 1, uniquenessRatio 10, speckleWindowSize 100, speckleRange 2, preFilterCap 63, MODE_SGBM_3WAY (the
peer settings of shared/data/README.md), BGR input. Pixels without a disparity (SGBM's invalid output, and 0,
which a KITTI disparity PNG cannot hold) are filled per row with the smaller of the two bordering values, row
ends extrapolated, as the KITTI devkit does, so SGBM gives a disparity at every pixel like the other methods.
"""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np

ROOT = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(ROOT)

SGBM_PARAMS = dict(minDisparity=0, blockSize=5, P1=8 * 3 * 25, P2=32 * 3 * 25, disp12MaxDiff=1, uniquenessRatio=10,
                   speckleWindowSize=100, speckleRange=2, preFilterCap=63)


def read_bgr(path):
    import cv2
    im = cv2.imread(path, cv2.IMREAD_COLOR)
    if im is None:
        raise SystemExit("%s: cannot read" % path)
    return im


def fill_holes(d):
    """KITTI devkit background interpolation: each hole (<= 0) takes the smaller of its bordering values per row;
    a row without any value becomes 0."""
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
            row[x0:x] = min(v for v in (left, right) if v is not None)
    return out


def sgbm(left_bgr, right_bgr, ndisp, threads=2):
    """SGBM disparity of a BGR uint8 pair, holes filled; returns (disparity, % of pixels SGBM itself gave)."""
    import cv2
    cv2.setNumThreads(threads)
    s = cv2.StereoSGBM_create(numDisparities=ndisp, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY, **SGBM_PARAMS)
    d = s.compute(left_bgr, right_bgr).astype(np.float32) / 16.0
    d[d <= 0] = 0
    return fill_holes(d), float((d > 0).mean() * 100)


def write_kitti_png(path, d):
    """A KITTI 16-bit disparity PNG (value = disparity * 256, 0 = no value)."""
    import cv2
    v = np.clip(np.round(d * 256.0), 0, 65535).astype(np.uint16)
    v[d <= 0] = 0
    if not cv2.imwrite(path, v):
        raise SystemExit("%s: cannot write" % path)


def ccvnorm_eval(binary, args, out):
    """Runs `BINARY eval ARGS --out OUT` from the repository root and returns metrics.json's mean row; a failed
    run ends the tool with the command and its output."""
    cmd = [binary, "eval"] + list(args) + ["--out", out]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit("failed: %s\n%s%s" % (" ".join(cmd), p.stdout[-2000:], p.stderr[-2000:]))
    with open(os.path.join(ROOT, out, "metrics.json")) as f:
        return json.load(f)["mean"]
