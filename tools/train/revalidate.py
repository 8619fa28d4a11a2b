#!/usr/bin/env python3
"""Score snapshots that train.py exported before a held-out set existed on that set, into the run's log for it.

Three sets came after a run had begun: the LiDAR-free one (heldout_area/, make_heldout.py --holes) after full step
12,309, the thin-structure one (heldout_thin/, make_heldout.py --thin) after full step 26,119 / GC-Net step
25,809, and the one with gloss, glass and glare (heldout_glass/, make_heldout.py --glass) from step 34,000 of
both runs on. For the stopping rule (ship.py) to compare the earlier snapshots with later ones on the same score, they
are scored on the new set here exactly as train.py scores a new snapshot (train.validate, eval mode, the same
frames), and each snapshot file's metadata gets the new set's EPE, its score over every set and the sets' names
(heldout_sets), as train.py writes them, so that a shipped copy of it carries the score of today's rule. Rows
already in the log are skipped.

    python3 tools/train/revalidate.py full [--set thin|area|glass|close] [--min-step 8000] [--every 1000] [--series ema] [--threads 1]

The close-range set (heldout_close/, make_heldout.py --close) came at full step 59,562, when the snapshot files of
earlier steps were on machines long gone: `--file` scores a weights file that is a snapshot of the run (the
shipped one) instead, adds its row to its series' log at its step and restamps its metadata, so that ship.py
keeps comparing it with the new snapshots:

    python3 tools/train/revalidate.py full --set close --file weights/ccvnorm_full.safetensors
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from curve import read_val, snapshots, val_path  # noqa: E402
from ship import run_sets, series_scores  # noqa: E402


def restamp(path, run, step, series):
    """Rewrite the metadata of snapshot `path` with its EPE on every set of the run and their mean (the tensors
    are unchanged); False if a set has no score for it yet."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file
    sets = run_sets(run)
    scores = series_scores(series, sets)
    if step not in scores:
        return False
    with safe_open(path, "pt") as f:
        md = dict(f.metadata() or {})
    for w, name in sets:
        md[name + "_epe"] = "%.4f" % series_scores(series, [(w, name)])[step]
    md["heldout_score"] = "%.4f" % scores[step]
    md["heldout_sets"] = "+".join(name for _, name in sets)
    tensors = load_file(path)
    save_file(tensors, path + ".tmp", metadata=md)
    os.replace(path + ".tmp", path)
    return True


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--set", choices=["area", "thin", "glass", "close"], default="thin",
                    help="the held-out set to score on: area = heldout_area/, thin = heldout_thin/, "
                         "glass = heldout_glass/, close = heldout_close/")
    ap.add_argument("--file", default=None, help="score this weights file, a snapshot of the run (its metadata "
                                                 "names the step and raw or average), instead of its snapshot files")
    ap.add_argument("--min-step", type=int, default=0)
    ap.add_argument("--series", choices=["both", "raw", "ema"], default="both",
                    help="the raw snapshots, their moving averages, or both")
    ap.add_argument("--every", type=int, default=1, help="only steps that are a multiple of this")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    import torch
    from safetensors import safe_open
    from safetensors.torch import load_file
    import train
    import trainable as T
    torch.set_num_threads(a.threads)
    if a.set == "area":
        frames = train.heldout_frames(os.path.join(HERE, "heldout"), os.path.join(HERE, "heldout_area"))
    else:
        frames = train.heldout_frames(os.path.join(HERE, "heldout_" + a.set))
    if not frames:
        raise SystemExit("%s: no held-out frames for --set %s" % (HERE, a.set))
    if a.file is not None:
        with safe_open(a.file, "pt") as f:
            md = f.metadata() or {}
        if md.get("stage") != "snapshot" or "iterations" not in md:
            raise SystemExit("%s: not a validated snapshot (stage %r)" % (a.file, md.get("stage")))
        one = (a.run + "-ema" if md.get("weights", "").startswith("ema") else a.run, int(md["iterations"]), a.file)
        if a.set not in (w for w, _ in run_sets(a.run)):
            # restamp could not put the set into the file's score, and ship.py would drop it as a candidate
            raise SystemExit("%s: %s has no %s log yet; score its snapshots on it first (revalidate.py %s --set %s)"
                             % (a.file, a.run, val_path(a.run, a.set), a.run, a.set))
    for series in (a.run, a.run + "-ema"):
        if a.series != "both" and (a.series == "ema") != series.endswith("-ema"):
            continue
        path = val_path(series, a.set)
        done = {int(r["step"]) for r in read_val(series, a.set)}
        plain = {int(r["step"]): r for r in read_val(series)}
        if a.file is not None:
            if one[0] == series and one[1] not in plain:
                raise SystemExit("%s: step %d is not in %s's held-out log" % (a.file, one[1], series))
            todo = [(one[1], one[2])] if one[0] == series and one[1] not in done else []
        else:
            todo = [(s, p) for s, p in snapshots(series) if s >= a.min_step and s % a.every == 0 and s in plain
                    and s not in done]
        if not todo:
            continue
        new = not os.path.exists(path)
        with open(path, "a", newline="") as fh:
            w = csv.writer(fh)
            if new:
                w.writerow(["step", "train_min"] + train.VAL_KEYS)
            for step, p in todo:
                with safe_open(p, "pt") as f:
                    md = f.metadata() or {}
                model = T.build(md["variant"], {k: int(md[k]) for k in ("F", "c1", "c2", "c3", "maxdisp")})
                model.load_state_dict(load_file(p), strict=True)
                v = train.validate(model, frames, torch.device("cpu"))
                w.writerow([step, plain[step]["train_min"]] + ["%.4f" % v[k] for k in train.VAL_KEYS])
                fh.flush()
                stamped = restamp(p, a.run, step, series)
                print("%s step %d: %s EPE %.4f (heldout %s)%s" % (
                    series, step, a.set, v["disp_epe"], plain[step]["disp_epe"],
                    "" if stamped else "; not scored on every set yet"), flush=True)


if __name__ == "__main__":
    sys.exit(main())
