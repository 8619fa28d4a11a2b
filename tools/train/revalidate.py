#!/usr/bin/env python3
"""Score snapshots that train.py exported before a held-out set existed on that set, into the run's log for it.

The LiDAR-free held-out set (heldout_area/, make_heldout.py --holes) came after full step 12,309; for the stopping
rule to compare those earlier snapshots with later ones on the same score, they are scored on it here, exactly as
train.py scores a new snapshot (train.validate, eval mode, the same frames). Rows already in the log are skipped.

    python3 tools/train/revalidate.py full [--min-step 8000] [--every 1000] [--series ema] [--threads 1]
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from curve import CK, read_val, snapshots  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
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
    frames = train.heldout_frames(os.path.join(HERE, "heldout"), os.path.join(HERE, "heldout_area"))
    for series, log in ((a.run, "val_area"), (a.run + "-ema", "val_ema_area")):
        if a.series != "both" and (a.series == "ema") != series.endswith("-ema"):
            continue
        path = os.path.join(CK, "%s.%s.csv" % (a.run, log))
        done = {int(r["step"]) for r in read_val(series, area=True)} if os.path.exists(path) else set()
        plain = {int(r["step"]): r for r in read_val(series)}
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
                print("%s step %d: LiDAR-free areas EPE %.4f (plain %s)" % (series, step, v["disp_epe"],
                                                                           plain[step]["disp_epe"]), flush=True)


if __name__ == "__main__":
    sys.exit(main())
