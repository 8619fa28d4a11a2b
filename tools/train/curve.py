#!/usr/bin/env python3
"""Learning curve: synthetic held-out error and real-frame errors against training iterations.

Reads each run's held-out log (tools/train/checkpoints/<run>.val.csv and, for the moving average of the weights, <run>.val_ema.csv, written
by train.py every --val-every iterations) and scores the snapshots train.py exported (<run>.history/step-N.safetensors) on the real frames with
the project's own `ccvnorm eval` (the KITTI frame with its sweep held out by tiles:64:0, Motorcycle with no scored
pixel in the input). Real-frame results are cached in weights/learning_curve.csv, so a later call only scores new
snapshots (the snapshots themselves are not committed). The two baselines are drawn as lines from
weights/real_eval.json (tools/real_eval.py).

    python3 tools/train/curve.py [--runs full full-ema gcnet gcnet-ema] [--every 1] [--bin target/release/ccvnorm]
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
CK = os.path.join(HERE, "checkpoints")
sys.path.insert(0, os.path.join(ROOT, "tools"))
from baselines import ccvnorm_eval  # noqa: E402
REAL = [("kitti", "data/kitti", "kitti-velodyne", "tiles:64:0"),
        ("motorcycle", "data/middlebury-motorcycle", "middlebury", "none")]
CURVE = os.path.join(ROOT, "weights", "learning_curve.csv")
SERIES = ["full", "full-ema", "gcnet", "gcnet-ema"]
HOLES_FROM = 12542  # the full run's first iteration on frames with LiDAR-free areas (train.py --holes-p)
THIN_FROM = 26200   # both runs' first iteration on frames with thin structures (train.py --thin-from)
GLASS_FROM = 33600  # both runs' first iteration on frames with gloss, glass and glare (--spec-from, --expose-from)
CAMO_FROM = 40600   # both runs' first iteration on frames with look-alike surfaces (--camo-from)
SCORE_FROM = 22000  # the score panel starts at the lower learning rate
FIELDS = ["run", "step", "frame", "holdout", "bad_3px", "mae_px", "err_3px", "input_bad_3px"]


def series(run):
    """`full` / `gcnet`: the raw weights of that training run; `full-ema` / `gcnet-ema`: its moving average
    (train.py --ema). Returns (checkpoint name, suffix of the val log and of the snapshot files)."""
    if run.endswith("-ema"):
        return run[:-4], "_ema"
    return run, ""


def snapshots(run):
    """[(step, path)] of a series' exported snapshots, in step order."""
    ck, suf = series(run)
    out = []
    for p in glob.glob(os.path.join(CK, ck + ".history", "step-*.safetensors")):
        stem = os.path.basename(p)[len("step-"):-len(".safetensors")]
        if suf:
            if not stem.endswith("-ema"):
                continue
            stem = stem[:-4]
        elif not stem.isdigit():
            continue
        out.append((int(stem), p))
    return sorted(out)


HELDOUT_SETS = [("", "heldout"), ("area", "heldout_area"), ("thin", "heldout_thin"),
                ("glass", "heldout_glass"), ("close", "heldout_close")]  # (log suffix, folder)


def recorded_sets(md):
    """The held-out sets a snapshot's score (its metadata `md`) is over, as train.py records them (heldout_sets);
    snapshots from before that was recorded: heldout/, plus heldout_area/ if they have a two-set heldout_score."""
    return md.get("heldout_sets", "heldout+heldout_area" if "heldout_score" in md else "heldout")


def val_path(run, which=""):
    """The held-out log of a series on the set `which` (see read_val)."""
    ck, suf = series(run)
    return os.path.join(CK, "%s.val%s%s.csv" % (ck, suf, "_" + which if which else ""))


def read_val(run, which=""):
    """Rows of a series' held-out log: `which` "" the held-out set, "area" the same scenes with LiDAR-free areas,
    "thin" the set of other scenes with thin structures, "glass" the one with gloss, glass and glare, "close" the
    close-range scenes (HELDOUT_SETS)."""
    path = val_path(run, which)
    if not os.path.exists(path):
        return []
    with open(path) as f:
        rows = [dict(r) for r in csv.DictReader(f)]
    # a step validated twice (a run resumed on a machine without its snapshot files scores it again): the
    # last row counts, once
    last = {r["step"]: r for r in rows}
    return sorted(last.values(), key=lambda r: int(r["step"]))


def score(binary, weights, ds, layout, holdout, out):
    return ccvnorm_eval(binary, ["--dataset", ds, "--layout", layout, "--holdout", holdout, "--weights", weights, "--scale", "1"],
                        out)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", nargs="+", default=SERIES, help="the series to score (all four are drawn)")
    ap.add_argument("--every", type=int, default=1, help="score every Nth snapshot on the real frames")
    ap.add_argument("--bin", default="target/release/ccvnorm")
    ap.add_argument("--out", default="out/curve")
    ap.add_argument("--no-real", action="store_true", help="only redraw from what is cached")
    ap.add_argument("--since", type=int, default=0, help="score only snapshots from this step on (the plot keeps "
                                                          "every cached point)")
    a = ap.parse_args(argv)
    cached = {}
    if os.path.exists(CURVE):
        with open(CURVE) as f:
            for r in csv.DictReader(f):
                cached[(r["run"], int(r["step"]), r["frame"])] = r
    if not a.no_real:
        for run in a.runs:
            snaps = [(st, p) for st, p in snapshots(run) if st >= a.since]
            for i, (step, s) in enumerate(snaps):
                if i % a.every and i != len(snaps) - 1:
                    continue
                for name, ds, layout, ho in REAL:
                    if (run, step, name) in cached:
                        continue
                    m = score(a.bin, s, ds, layout, ho, os.path.join(a.out, "%s_%d_%s" % (run, step, name)))
                    cached[(run, step, name)] = dict(run=run, step=step, frame=name, holdout=ho,
                                                     **{k: m[k] for k in FIELDS[4:]})
                    print(run, step, name, "bad-3 %.2f%% MAE %.3f" % (100 * m["bad_3px"], m["mae_px"]), flush=True)
                    rows = sorted(cached.values(), key=lambda r: (r["run"], int(r["step"]), r["frame"]))
                    with open(CURVE + ".tmp", "w", newline="") as f:
                        w = csv.DictWriter(f, FIELDS)
                        w.writeheader()
                        w.writerows(rows)
                    os.replace(CURVE + ".tmp", CURVE)
    plot(SERIES, cached)


def plot(runs, cached):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    base = {}
    rj = os.path.join(ROOT, "weights", "real_eval.json")
    if os.path.exists(rj):
        with open(rj) as f:
            base = json.load(f)
    colors = {"full": "tab:red", "gcnet": "tab:blue", "full-ema": "darkred", "gcnet-ema": "navy"}
    fig, axs = plt.subplots(2, 3, figsize=(16, 8.6))
    ax = axs[0]
    # the stopping rule's score (ship.py): mean EPE over the run's sets, only where a step has all of them;
    # dashed, the score before the glass set; dotted, before the thin set (heldout, and heldout_area for the full
    # model)
    from ship import run_sets, series_scores  # ship imports this module
    axz = axs[1, 0]
    for run in runs:
        sets = run_sets(series(run)[0])
        for use, style, what in ((sets, "-o", "score over %s" % "+".join(n for _, n in sets)),
                                 ([s for s in sets if s[0] != "close"], "-.", "before the close-range set"),
                                 ([s for s in sets if s[0] not in ("glass", "close")], "--", "before the glass set"),
                                 ([s for s in sets if s[0] in ("", "area")], ":", "before the thin set")):
            if style != "-o" and use == sets:
                continue
            pts = sorted((k, v) for k, v in series_scores(run, use).items() if k >= SCORE_FROM)
            if pts:
                axz.plot([p[0] for p in pts], [p[1] for p in pts], style, ms=3, color=colors.get(run),
                         label="%s: %s" % (run, what))
    axz.set_title("stopping-rule score (mean held-out EPE over the sets), from step %d" % SCORE_FROM, fontsize=9)
    axz.set_xlabel("training iteration")
    axz.set_ylabel("px")
    axz.axvline(THIN_FROM, color="gray", lw=0.8)
    axz.axvline(GLASS_FROM, color="gray", lw=0.8)
    axz.axvline(CAMO_FROM, color="gray", lw=0.8)
    axz.legend(fontsize=6.5)
    axz.grid(alpha=0.3)
    for run in runs:
        v = read_val(run)
        if v:
            st = [int(r["step"]) for r in v]
            ax[0].plot(st, [float(r["disp_epe"]) for r in v], "-o", ms=3, color=colors.get(run),
                       label="%s: EPE px" % run)
            ax[0].plot(st, [float(r["disp_bad3"]) / 10 for r in v], "--", color=colors.get(run),
                       label="%s: bad-3 %% / 10" % run)
        for which, style, what in (("area", ":^", "same scenes with LiDAR-free areas"),
                                   ("thin", "-.s", "other scenes with thin structures"),
                                   ("glass", "--D", "other scenes with gloss, glass and glare"),
                                   ("close", "-.v", "close-range scenes, LiDAR-free areas")):
            va = read_val(run, which)
            if va:
                ax[0].plot([int(r["step"]) for r in va], [float(r["disp_epe"]) for r in va], style, ms=4,
                           color=colors.get(run), label="%s: EPE px, %s" % (run, what))
    ax[0].axvline(HOLES_FROM, color="gray", lw=0.8)
    ax[0].text(HOLES_FROM, 0.2, " LiDAR-free areas\n in training", fontsize=7, color="gray", va="bottom")
    ax[0].axvline(THIN_FROM, color="gray", lw=0.8)
    ax[0].text(THIN_FROM, 0.2, " thin structures\n in training", fontsize=7, color="gray", va="bottom")
    ax[0].axvline(GLASS_FROM, color="gray", lw=0.8)
    ax[0].text(GLASS_FROM, 0.2, " gloss, glass,\n glare", fontsize=7, color="gray", va="bottom")
    ax[0].axvline(CAMO_FROM, color="gray", lw=0.8)
    ax[0].text(CAMO_FROM, 0.2, " look-alike\n surfaces", fontsize=7, color="gray", va="bottom")
    ax[0].set_title("synthetic held-out (8 frames per set, 256x512)")
    ax[0].set_xlabel("training iteration")
    ax[0].legend(fontsize=6.5, loc="upper right")
    ax[0].grid(alpha=0.3)
    frames = [("kitti", "KITTI frame, LiDAR held out by tiles:64:0", "KITTI frame, hold-out tiles:64:0"),
              ("motorcycle", "Motorcycle, no scored pixel in the input", "Motorcycle, hold-out none")]
    metrics = [(0, "bad_3px", 100.0, "bad-3 % (|e| > 3 px)"), (1, "mae_px", 1.0, "MAE px")]
    for (k, (name, title, col)), (row, key, scale, ylabel) in [(f, m) for m in metrics for f in enumerate(frames)]:
        axk = axs[row, k + 1]
        for run in runs:
            pts = sorted((int(r["step"]), float(r[key]) * scale) for (rn, s, fr), r in cached.items()
                         if rn == run and fr == name)
            if pts:
                axk.plot([p[0] for p in pts], [p[1] for p in pts], "-o", ms=3, color=colors.get(run),
                         label="%s (ccvnorm eval)" % run)
        for label, style in (("LiDAR only: nearest input point", "k--"), ("stereo only: OpenCV SGBM", "g:")):
            r = base.get("%s | %s" % (label, col))
            if r:
                axk.axhline(scale * r[key], linestyle=style[1:], color=style[0], label=label)
        axk.set_title(title)
        axk.set_xlabel("training iteration")
        axk.set_ylabel(ylabel)
        if row == 1:  # the early snapshots' errors are far above the rest: the recent ones set the scale
            last = [float(r[key]) * scale for (rn, s, fr), r in cached.items() if fr == name and s >= 10000]
            if last:
                axk.set_ylim(0, 1.5 * max(last))
        axk.legend(fontsize=8)
        axk.grid(alpha=0.3)
    fig.tight_layout()
    out = os.path.join(ROOT, "weights", "learning_curve.png")
    fig.savefig(out, dpi=90)
    print("wrote", out, CURVE)


if __name__ == "__main__":
    sys.exit(main())
