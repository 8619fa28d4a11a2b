#!/usr/bin/env python3
"""Scores every shipped model and both trivial baselines on the project's real frames, on the same pixels.

For each real frame and hold-out it runs the project's own `ccvnorm eval` three ways:
  * `--method lidar-nearest`: LiDAR only, each pixel takes its nearest input point (no images);
  * `--method files` on OpenCV StereoSGBM disparities (stereo only; parameters below, made here);
  * `--method model` for each weights file;
and prints one markdown table per metric (rows = methods, columns = frame / hold-out), then one row per frame /
hold-out with every method's bad-3 and MAE, followed by the list of places where a model is not below a baseline.
`--holdouts` scores other hold-outs than each frame's own list (every frame gets the given ones).
`ccvnorm eval` decides the scored pixels (ground truth inside the held-out area, never at an input LiDAR pixel),
so every row is scored on exactly the same pixels with the same code; each run also writes them (`--save-disparity`:
<out>/<run>/ground_truth/), and the tool checks that they are identical, pixel for pixel, across the methods.

Then, from the saved disparity maps, where the error is: for each frame / hold-out, the MAE of every method in
bands of ground-truth disparity, and the share of its summed |error| that comes from pixels off by more than
10 px (a metric dominated by a few gross errors, or by many small ones); and for every method but the LiDAR-only
fill, its MAE minus the fill's and the 64x64 image tiles that add the most to that difference (whether a loss to
the fill is spread over the frame or sits on one object); and, on frames with dense ground truth (Middlebury),
the same differences in bad-3 and MAE split by distance to the nearest depth edge (whether a method loses to the
fill at object boundaries or inside surfaces).

    python3 tools/real_eval.py [--weights weights/ccvnorm_full.safetensors weights/gcnet.safetensors]
                               [--out out/real_eval] [--bin target/release/ccvnorm] [--md FILE] [--json FILE]
                               [--into weights/README.md] [--frames LABEL ...] [--holdouts HOLDOUT ...]

SGBM: tools/baselines.py (its parameters and hole fill), numDisparities 192 for KITTI, 64 for the
quarter-size Motorcycle (ground truth 7-60 px) and 128 for the half-size Aloe (21.5-105.5 px).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np


ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tools"))
from baselines import ccvnorm_eval, read_bgr, sgbm, write_kitti_png  # noqa: E402

# (label, dataset folder, layout, frame name as ccvnorm names it, SGBM numDisparities, hold-outs)
FRAMES = [
    ("KITTI frame", "data/kitti", "kitti-velodyne", "kitti", 192, ["tiles:64:0", "tiles:64:1", "bands:32:0"]),
    ("Motorcycle", "data/middlebury-motorcycle", "middlebury", "middlebury-motorcycle", 64,
     ["none", "tiles:64:0"]),
    ("Aloe", "data/middlebury-aloe", "middlebury", "middlebury-aloe", 128, ["none", "tiles:64:0"]),
]

METRICS = [("bad_3px", "bad-3 % (|e| > 3 px)", 100.0), ("mae_px", "MAE px", 1.0),
           ("err_3px", "err_3px % (|e| >= 3 px and >= 5%, the authors')", 100.0),
           ("bad_1px", "bad-1 % (|e| > 1 px)", 100.0), ("rmse_px", "RMSE px", 1.0),
           ("input_bad_3px", "disagreement with its own input LiDAR: bad-3 % at the input points", 100.0)]


# the metrics of the per-hold-out table: (key, name in its list of losses); their scales are METRICS'
SUMMARY = [("bad_3px", "bad-3"), ("mae_px", "MAE")]


def sgbm_file(left_path, right_path, ndisp):
    return sgbm(read_bgr(left_path), read_bgr(right_path), ndisp)[0]


def left_right(ds):
    for l, r in (("left.png", "right.png"), ("im0.png", "im1.png")):
        if os.path.exists(os.path.join(ds, l)):
            return os.path.join(ds, l), os.path.join(ds, r)
    raise SystemExit("%s: no left/right images" % ds)


def run_eval(binary, ds, layout, holdout, out, extra):
    return ccvnorm_eval(binary, ["--dataset", ds, "--layout", layout, "--holdout", holdout, "--save-disparity"]
                        + extra, out)


BANDS = [(0, 10), (10, 20), (20, 40), (40, 80), (80, None)]
GROSS = 10.0


def read_disp16(path):
    """A KITTI 16-bit disparity PNG (value / 256, 0 = none) as float32."""
    import cv2
    im = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if im is None or im.dtype != np.uint16 or im.ndim != 2:
        raise SystemExit("%s: not a 16-bit gray PNG" % path)
    return im.astype(np.float32) / 256.0


def in_band(x, lo, hi):
    """x in [lo, hi) (hi None: no upper bound), elementwise."""
    return (x >= lo) & (x < hi) if hi is not None else x >= lo


def breakdown(pred, gt):
    """{band: (pixels, MAE)} over GT disparity bands, and the share of sum |e| from |e| > GROSS."""
    v = gt > 0
    e, g = np.abs(pred[v] - gt[v]), gt[v]
    bands = {}
    for lo, hi in BANDS:
        s = in_band(g, lo, hi)
        bands[(lo, hi)] = (int(s.sum()), float(e[s].mean()) if s.any() else None)
    return bands, float(e[e > GROSS].sum() / max(e.sum(), 1e-12))


TILE = 64
WORST = 3


def excess_tiles(pred, ref, gt):
    """Where a method's error exceeds a reference method's on the same scored pixels: the net excess
    (sum |e| - sum |e_ref|, over the scored pixels: the MAE difference) and the WORST image tiles of TILE px by
    their share of it, each as (x0, y0, points, excess in MAE px, mean GT, mean pred, mean ref)."""
    v = gt > 0
    ys, xs = np.nonzero(v)
    g, p, r = gt[v], pred[v], ref[v]
    d = np.abs(p - g) - np.abs(r - g)
    n = max(int(v.sum()), 1)
    key = (ys // TILE) * (gt.shape[1] // TILE + 1) + xs // TILE
    tiles = []
    for k in np.unique(key):
        s = key == k
        tiles.append((int(xs[s][0] // TILE * TILE), int(ys[s][0] // TILE * TILE), int(s.sum()),
                      float(d[s].sum() / n), float(g[s].mean()), float(p[s].mean()), float(r[s].mean())))
    tiles.sort(key=lambda t: -t[3])
    return float(d.sum() / n), tiles[:WORST]


EDGE_STEP = 2.0                       # a depth edge: neighbouring scored pixels whose GT differs by more
EDGE_BANDS = [(0, 2), (2, 5), (5, 10), (10, 20), (20, None)]  # px from the nearest edge
DENSE = 0.5   # edges only where the ground truth is dense: most scored pixels have all 4 neighbours scored


def edge_distance(gt):
    """Distance (px) of every pixel to the nearest depth edge of the scored ground truth, or None when the
    ground truth is too sparse to have edges (scored LiDAR points: rows of a sweep lie pixels apart)."""
    import cv2
    v = gt > 0
    inner = v[1:-1, 1:-1] & v[:-2, 1:-1] & v[2:, 1:-1] & v[1:-1, :-2] & v[1:-1, 2:]
    if inner.sum() < DENSE * max(int(v.sum()), 1):
        return None
    edge = np.zeros(gt.shape, bool)
    jx = (np.abs(np.diff(gt, axis=1)) > EDGE_STEP) & v[:, 1:] & v[:, :-1]
    jy = (np.abs(np.diff(gt, axis=0)) > EDGE_STEP) & v[1:] & v[:-1]
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    edge[1:] |= jy
    edge[:-1] |= jy
    return cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 5)


def by_edge_distance(pred, ref, gt, dist):
    """{band: (pixels, bad-3 %, ref's bad-3 %, its part of the bad-3 difference in points of the whole frame,
    its part of the MAE difference)} over EDGE_BANDS of distance to the nearest depth edge."""
    v = gt > 0
    n = max(int(v.sum()), 1)
    e, r = np.abs(pred - gt), np.abs(ref - gt)
    out = {}
    for lo, hi in EDGE_BANDS:
        s = v & in_band(dist, lo, hi)
        px = int(s.sum())
        be, br = int((e[s] > 3).sum()), int((r[s] > 3).sum())
        out[(lo, hi)] = (px, 100.0 * be / max(px, 1), 100.0 * br / max(px, 1), 100.0 * (be - br) / n,
                         float((e[s].sum() - r[s].sum()) / n))
    return out


NEAR_EDGE = 10   # px: what "near a depth edge" means for edge_error_kinds
SIDE = 3.0       # px: a value this close to one side's disparity is on that side


def edge_error_kinds(pred, gt, dist, near=NEAR_EDGE):
    """What a method's bad-3 pixels near depth edges are: for the scored pixels within `near` px of an edge
    (edge_distance) that are more than 3 px off, where the predicted value lies between the two sides of the edge.
    The sides are the largest (foreground) and smallest (background) scored ground truth within `near` px
    (a square window). Returns (scored pixels near edges, bad ones, {kind: share of the bad ones}) with kinds
    "foreground" (within SIDE px of the foreground's disparity), "background" (of the background's, and not
    the foreground's), "between" (more than SIDE px inside both: a blend of the two surfaces), "outside" (the
    rest: beyond both sides), and "gt between": the share of those bad pixels whose ground truth itself lies
    between the sides (a mixed pixel of the ground truth)."""
    import cv2
    v = gt > 0
    k = np.ones((2 * near + 1, 2 * near + 1), np.uint8)
    hi = cv2.dilate(np.where(v, gt, 0.0).astype(np.float32), k)
    lo = cv2.erode(np.where(v, gt, 1e6).astype(np.float32), k)
    s = v & (dist < near)
    bad = s & (np.abs(pred - gt) > 3)
    nb = int(bad.sum())
    fg = bad & (np.abs(pred - hi) <= SIDE)
    bg = bad & (np.abs(pred - lo) <= SIDE) & ~fg
    between = bad & (pred > lo + SIDE) & (pred < hi - SIDE)
    outside = bad & ~fg & ~bg & ~between
    gt_mixed = bad & (gt > lo + SIDE) & (gt < hi - SIDE)
    share = lambda m: float(m.sum()) / max(nb, 1)  # noqa: E731
    return int(s.sum()), nb, {"foreground": share(fg), "background": share(bg), "between": share(between),
                              "outside": share(outside), "gt between": share(gt_mixed)}


def band_name(lo, hi):
    return "%d–%d px" % (lo, hi) if hi is not None else "≥ %d px" % lo


MARKS = ("<!-- real_eval.py: begin -->", "<!-- real_eval.py: end -->")


def replace_between(path, text):
    """Replace what lies between the MARKS lines of `path` by `text` (atomically), so that a README's copy of
    the tables is never an older run's."""
    with open(path) as f:
        lines = f.read().split("\n")
    try:
        i, j = lines.index(MARKS[0]), lines.index(MARKS[1])
    except ValueError:
        raise SystemExit("%s: no lines %r and %r to put the tables between" % (path, *MARKS))
    if j < i:
        raise SystemExit("%s: %r comes before %r" % (path, MARKS[1], MARKS[0]))
    with open(path + ".tmp", "w") as f:
        f.write("\n".join(lines[:i + 1] + [text.strip("\n")] + lines[j:]))
    os.replace(path + ".tmp", path)


def metric_cell(v, scale):
    """A metric's value as the tables print it: a percentage (scale 100) with 2 decimals, pixels with 3."""
    return "%.2f" % (v * scale) if scale != 1 else "%.3f" % v


def per_column_table(methods, columns, results):
    """One row per frame / hold-out: bad-3 and MAE of every method side by side (the lowest in bold), then every
    column where a model (a method after the two baselines) is not below each baseline, listed by name."""
    names = [m for m, _ in methods]
    short = ["fill", "SGBM"] + [n.replace(".safetensors", "") for n in names[2:]]
    lines = ["**bad-3 %% and MAE px, one row per frame / hold-out** (lowest of each metric in bold; fill: %s, "
             "SGBM: %s)\n" % (names[0], names[1]),
             "| frame, hold-out | scored px | " + " | ".join("bad-3 %%: %s" % n for n in short) + " | "
             + " | ".join("MAE px: %s" % n for n in short) + " |",
             "| --- | --- |" + " --- |" * (2 * len(names))]
    losses = []
    for c in columns:
        cells = []
        for key, label in SUMMARY:
            scale = next(sc for k, _, sc in METRICS if k == key)
            vals = [results[(n, c)][key] for n in names]
            best = metric_cell(min(vals), scale)
            cells += ["**%s**" % best if metric_cell(v, scale) == best else metric_cell(v, scale) for v in vals]
            for n, v in zip(short[2:], vals[2:]):
                for b, bv in zip(short[:2], vals[:2]):
                    if v >= bv:
                        losses.append("%s, %s: %s %s against %s's %s" % (
                            c, label, n, metric_cell(v, scale), b, metric_cell(bv, scale)))
        lines.append("| %s | %d | %s |" % (c, results[(names[0], c)]["disp_valid_px"], " | ".join(cells)))
    lines.append("")
    lines.append("Where a model is not below a baseline (%d of %d comparisons): %s." % (
        len(losses), 4 * (len(names) - 2) * len(columns), "; ".join(losses) if losses else "nowhere"))
    lines.append("")
    return lines


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--weights", nargs="+", default=["weights/ccvnorm_full.safetensors", "weights/gcnet.safetensors"])
    ap.add_argument("--out", default="out/real_eval")
    ap.add_argument("--bin", default="target/release/ccvnorm")
    ap.add_argument("--md", default=None, help="also write the tables to this markdown file")
    ap.add_argument("--json", default=None, help="also write every mean row to this JSON file")
    ap.add_argument("--into", default=None, metavar="FILE",
                    help="also replace the tables in FILE (a README), between the lines %r and %r" % MARKS)
    ap.add_argument("--frames", nargs="*", default=None, help="only these frame labels")
    ap.add_argument("--holdouts", nargs="+", default=None, metavar="HOLDOUT",
                    help="score these hold-outs (ccvnorm eval --holdout values) on every frame instead of each "
                         "frame's own list")
    a = ap.parse_args(argv)
    os.makedirs(os.path.join(ROOT, a.out), exist_ok=True)
    methods = [("LiDAR only: nearest input point", ["--method", "lidar-nearest"])]
    methods.append(("stereo only: OpenCV SGBM", None))
    for w in a.weights:
        methods.append((os.path.basename(w), ["--weights", w]))
    results = {}   # (method, column) -> mean row
    scored_gt = {}  # column -> the scored ground truth (identical for every method)
    where = {}     # (method, column) -> breakdown()
    preds = {}     # (method, column) -> its disparity map
    columns = []
    for label, ds, layout, fname, ndisp, holdouts in FRAMES:
        if a.frames and label not in a.frames:
            continue
        holdouts = a.holdouts or holdouts
        sg_dir = os.path.join(a.out, "sgbm", fname)
        os.makedirs(os.path.join(ROOT, sg_dir), exist_ok=True)
        lp, rp = left_right(os.path.join(ROOT, ds))
        write_kitti_png(os.path.join(ROOT, sg_dir, fname + ".png"), sgbm_file(lp, rp, ndisp))
        for ho in holdouts:
            col = "%s, hold-out %s" % (label, ho)
            columns.append(col)
            for mname, extra in methods:
                if extra is None:
                    extra = ["--method", "files", "--disparity-dir", sg_dir]
                tag = "%s_%s_%s" % (fname, ho.replace(":", "-"), mname.split(":")[0].replace(" ", "_"))
                row = run_eval(a.bin, ds, layout, ho, os.path.join(a.out, tag), extra)
                results[(mname, col)] = row
                run_dir = os.path.join(ROOT, a.out, tag)
                gt = read_disp16(os.path.join(run_dir, "ground_truth", fname + ".png"))
                pred = read_disp16(os.path.join(run_dir, "disparity", fname + ".png"))
                if col in scored_gt and not np.array_equal(scored_gt[col], gt):
                    raise SystemExit("%s: %s was scored on other pixels than the first method" % (col, mname))
                scored_gt.setdefault(col, gt)
                where[(mname, col)] = breakdown(pred, gt)
                preds[(mname, col)] = pred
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
                cells.append("—" if v is None else metric_cell(v, scale))
            lines.append("| %s | %s |" % (mname, " | ".join(cells)))
        lines.append("")
    px = ["%s: %d" % (c, results[(methods[0][0], c)]["disp_valid_px"]) for c in columns]
    lines.append("Scored pixels (the same for every row): " + "; ".join(px) + ".")
    lines.append("")
    lines.extend(per_column_table(methods, columns, results))
    lines.append("**Where the error is: MAE px by ground-truth disparity (pixels in the band), and the share of "
                 "the summed |error| from pixels off by more than %g px**\n" % GROSS)
    for c in columns:
        bands = where[(methods[0][0], c)][0]
        keep = [b for b in bands if bands[b][0] > 0]
        lines.append("*%s*\n" % c)
        lines.append("| method | " + " | ".join("%s (%d)" % (band_name(*b), bands[b][0]) for b in keep)
                     + " | share from > %g px |" % GROSS)
        lines.append("| --- |" + " --- |" * (len(keep) + 1))
        for mname, _ in methods:
            bd, share = where[(mname, c)]
            lines.append("| %s | %s | %.0f%% |" % (mname, " | ".join("%.2f" % bd[b][1] for b in keep), 100 * share))
        lines.append("")
    fill = methods[0][0]
    lines.append("**Where a method loses to the LiDAR-only fill: its MAE minus the fill's on the same pixels, "
                 "and the %d image tiles of %d×%d px that add the most to it** (each: left, top; scored points; "
                 "its part of the MAE difference; mean GT / method / fill disparity there)\n" % (WORST, TILE, TILE))
    lines.append("| method | frame, hold-out | MAE − fill's | " + " | ".join("tile %d" % (i + 1) for i in range(WORST))
                 + " |")
    lines.append("| --- | --- | --- |" + " --- |" * WORST)
    for mname, _ in methods[1:]:
        for c in columns:
            net, worst = excess_tiles(preds[(mname, c)], preds[(fill, c)], scored_gt[c])
            cells = ["(%d, %d) %d pts %+.2f px; %.0f / %.0f / %.0f" % t for t in worst]
            cells += [""] * (WORST - len(cells))
            lines.append("| %s | %s | %+.3f | %s |" % (mname, c, net, " | ".join(cells)))
    lines.append("")
    dense = [(c, edge_distance(scored_gt[c])) for c in columns]
    dense = [(c, d) for c, d in dense if d is not None]
    if dense:
        lines.append("**Where a method loses to the LiDAR-only fill, by distance to a depth edge** (frames with "
                     "dense ground truth; an edge: neighbouring scored pixels more than %g px apart). Each cell: "
                     "its bad-3 / the fill's bad-3 in that band, and that band's part of the frame's bad-3 and "
                     "MAE differences (method − fill)\n" % EDGE_STEP)
        lines.append("| method | frame, hold-out | " + " | ".join(
            "%s from an edge" % band_name(*b) for b in EDGE_BANDS) + " |")
        lines.append("| --- | --- |" + " --- |" * len(EDGE_BANDS))
        for mname, _ in methods[1:]:
            for c, d in dense:
                eb = by_edge_distance(preds[(mname, c)], preds[(fill, c)], scored_gt[c], d)
                lines.append("| %s | %s | %s |" % (mname, c, " | ".join(
                    "%.1f%% / %.1f%%; %+.2f pt, %+.3f px (%d)" % (eb[b][1], eb[b][2], eb[b][3], eb[b][4], eb[b][0])
                    for b in EDGE_BANDS)))
        lines.append("")
        lines.append("**What the bad pixels near depth edges are** (frames with dense ground truth; the scored "
                     "pixels within %d px of an edge that are more than 3 px off). The edge's two sides: the "
                     "largest and smallest scored ground truth within %d px. Shares of those bad pixels: the "
                     "value is on the foreground's side, on the background's (within %g px of it), between the "
                     "two (a blend of the surfaces), or beyond both; and the share whose ground truth itself lies "
                     "between (a mixed pixel of the ground truth)\n" % (NEAR_EDGE, NEAR_EDGE, SIDE))
        lines.append("| method | frame, hold-out | bad near edges (of the frame's scored) | foreground | background "
                     "| between | beyond both | ground truth between |")
        lines.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for mname, _ in methods:
            for c, d in dense:
                nn, nb, kinds = edge_error_kinds(preds[(mname, c)], scored_gt[c], d)
                lines.append("| %s | %s | %d of %d (%.2f%% of %d) | %s |" % (
                    mname, c, nb, nn, 100.0 * nb / max(int((scored_gt[c] > 0).sum()), 1),
                    int((scored_gt[c] > 0).sum()), " | ".join("%.0f%%" % (100 * kinds[k]) for k in (
                        "foreground", "background", "between", "outside", "gt between"))))
        lines.append("")
    text = "\n".join(lines)
    print()
    print(text)
    if a.md:
        with open(a.md, "w") as f:
            f.write(text + "\n")
    if a.into:
        replace_between(a.into, text)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"%s | %s" % k: dict(v, mae_by_gt_band={band_name(*b): m for b, (_, m) in
                                                               where[k][0].items()},
                                           share_of_abs_error_over_10px=where[k][1])
                       for k, v in results.items()}, f, indent=1)


if __name__ == "__main__":
    sys.exit(main())
