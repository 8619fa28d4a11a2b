#!/usr/bin/env python3
"""The stopping rule, applied: copy the snapshot with the lowest synthetic held-out score of a training run to a
weights file. The score is the mean EPE over the held-out sets the run is scored on (run_sets): heldout/, for a
model that takes LiDAR the same scenes with LiDAR-free areas (heldout_area/), since full step 26,119 / GC-Net
step 25,809 eight other scenes with thin structures (heldout_thin/), since step 34,000 (both runs)
eight more with gloss, glass and glare (heldout_glass/), and for a run that trains on close-range scenes
(train.py --close-from) eight of those (heldout_close/); the snapshots made before a set existed are scored
on it by revalidate.py. Only snapshots scored on every set count.

The candidates are every validated snapshot of the run, raw (<run>.val.csv, step-N.safetensors) and the moving
average of the weights (<run>.val_ema.csv, step-N-ema.safetensors), optionally only those at or below
--max-step (so that the baseline is chosen from no more iterations than the model it is compared with). The real
frames play no part. Prints the choice and the runner-up candidates.

Snapshot files are git-ignored and do not survive a move to another machine, but the weights file this rule
shipped last time does: when DEST holds a snapshot of the same variant (within --max-step), its own recorded score
is a candidate too, so a run resumed elsewhere never replaces a better shipped snapshot with a worse new one. A
logged score lower than every candidate whose file is gone is reported.

    python3 tools/train/ship.py full weights/ccvnorm_full.safetensors
    python3 tools/train/ship.py gcnet weights/gcnet.safetensors --max-step 9000
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from curve import CK, HELDOUT_SETS, read_val, recorded_sets, snapshots, val_path  # noqa: E402  (logs, snapshots)


def run_sets(run):
    """The held-out sets a run is scored on: [(log suffix, folder)] of those of HELDOUT_SETS that it has a log file
    for (the LiDAR-free one only for a model that takes LiDAR; the thin-structure one since the runs' restart at
    full step 26,119 / GC-Net step 25,809, the glass one since step 34,000; earlier snapshots
    were scored on them by revalidate.py). Their "+"-joined folder names are what train.py records
    in a snapshot's metadata (heldout_sets)."""
    return [(w, name) for w, name in HELDOUT_SETS if not w or os.path.exists(val_path(run, w))]


def series_scores(series, sets):
    """{step: score} of a series (a run or its "-ema" average): the mean EPE over the held-out sets `sets`
    (run_sets), for every step scored on all of them."""
    logs = [{int(r["step"]): float(r["disp_epe"]) for r in read_val(series, w)} for w, _ in sets]
    return {step: sum(lg[step] for lg in logs) / len(logs) for step in logs[0] if all(step in lg for lg in logs)}


def scored(run, max_step=None):
    """[(score, step, kind, path or None)] of every logged validation of the run (path None: its snapshot file
    is not on this machine), lowest score first.

    The score is the mean EPE over every held-out set the run is scored on (run_sets: heldout/, and where the run
    has logs for them heldout_area/ and heldout_thin/); only snapshots scored on all of them count."""
    sets = run_sets(run)
    out = []
    for series, kind in ((run, "raw"), (run + "-ema", "ema")):
        files = dict(snapshots(series))
        for step, score in series_scores(series, sets).items():
            if max_step is None or step <= max_step:
                out.append((score, step, kind, files.get(step)))
    return sorted(out, key=lambda c: c[:3])


def shipped(path, variant, sets, max_step=None):
    """[(score, step, kind, path)]: the weights file at `path` as a candidate, if it is a validated snapshot of
    `variant` (within max_step) with its score on the held-out sets `sets` (run_sets) in its metadata; else []."""
    if not os.path.exists(path):
        return []
    from safetensors import safe_open
    with safe_open(path, "pt") as f:
        md = f.metadata() or {}
    if md.get("stage") != "snapshot" or md.get("variant") != variant:
        return []
    step = int(md.get("iterations", -1))
    if max_step is not None and step > max_step:
        return []
    if recorded_sets(md) != "+".join(name for _, name in sets):
        return []
    score = md.get("heldout_score", md.get("heldout_epe"))
    if score is None:
        return []
    kind = "ema" if md.get("weights", "").startswith("ema") else "raw"
    return [(float(score), step, kind + ", shipped", path)]


def run_variant(run):
    """The variant a run trains, from the metadata of any of its snapshots (None if it has none)."""
    from safetensors import safe_open
    for series in (run, run + "-ema"):
        for _, p in snapshots(series):
            with safe_open(p, "pt") as f:
                return (f.metadata() or {}).get("variant")
    return None


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("dest")
    ap.add_argument("--max-step", type=int, default=None)
    a = ap.parse_args(argv)
    logged = scored(a.run, a.max_step)
    c = [x for x in logged if x[3] is not None]
    variant = run_variant(a.run)
    if variant is not None:
        c = sorted(c + shipped(a.dest, variant, run_sets(a.run), a.max_step), key=lambda x: x[:3])
    # a logged score that beats every candidate: its snapshot was made on another machine and not shipped
    lost = [x for x in logged if x[3] is None]
    if c and lost and lost[0][0] < c[0][0]:
        print("note: the log's lowest held-out score (%.4f, step %d, %s) has no snapshot file here" % lost[0][:3])
    if not c:
        raise SystemExit("%s: no validated snapshot in %s" % (a.run, CK))
    for epe, step, kind, p in c[:5]:
        print("  %-4s step %6d  held-out score %.4f px  %s" % (kind, step, epe, os.path.relpath(p)))
    epe, step, kind, p = c[0]
    if os.path.abspath(p) != os.path.abspath(a.dest):
        shutil.copyfile(p, a.dest + ".tmp")
        os.replace(a.dest + ".tmp", a.dest)
    print("%s: step %d (%s), held-out score %.4f px -> %s" % (a.run, step, kind, epe, a.dest))


if __name__ == "__main__":
    sys.exit(main())
