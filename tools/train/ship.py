#!/usr/bin/env python3
"""The stopping rule, applied: copy the snapshot with the lowest synthetic held-out EPE of a training run to a
weights file.

The candidates are every validated snapshot of the run, raw (<run>.val.csv, step-N.safetensors) and the moving
average of the weights (<run>.val_ema.csv, step-N-ema.safetensors), optionally only those at or below
--max-step (so that the baseline is chosen from no more iterations than the model it is compared with). The real
frames play no part. Prints the choice and the runner-up candidates.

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
from curve import CK, read_val, snapshots  # noqa: E402  (the runs' logs and snapshot files, named once)


def candidates(run, max_step=None):
    """[(epe, step, kind, path)] of the run's validated snapshots whose file exists, lowest EPE first."""
    out = []
    for series, kind in ((run, "raw"), (run + "-ema", "ema")):
        files = dict(snapshots(series))
        for r in read_val(series):
            step = int(r["step"])
            if step in files and (max_step is None or step <= max_step):
                out.append((float(r["disp_epe"]), step, kind, files[step]))
    return sorted(out)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("dest")
    ap.add_argument("--max-step", type=int, default=None)
    a = ap.parse_args(argv)
    c = candidates(a.run, a.max_step)
    if not c:
        raise SystemExit("%s: no validated snapshot in %s" % (a.run, CK))
    for epe, step, kind, p in c[:5]:
        print("  %-4s step %6d  held-out EPE %.4f px  %s" % (kind, step, epe, os.path.relpath(p)))
    epe, step, kind, p = c[0]
    shutil.copyfile(p, a.dest + ".tmp")
    os.replace(a.dest + ".tmp", a.dest)
    print("%s: step %d (%s), held-out EPE %.4f px -> %s" % (a.run, step, kind, epe, a.dest))


if __name__ == "__main__":
    sys.exit(main())
