#!/usr/bin/env python3
"""Random weights of any variant at any widths, for timing only (the values do not matter to the speed).

The model fixtures hold the authors' widths (32/32/64/128) for the full model only; timing CCVNorm's overhead
over plain GC-Net at those widths needs a GC-Net file of the same widths, which this writes:

    python3 tools/make_bench_weights.py gcnet out/bench/gcnet_authors.safetensors
    cargo bench --bench e2e -- 128x256 5 tests/fixtures/categorical_hier/weights.safetensors \\
        out/bench/gcnet_authors.safetensors

Weights: tools/make_fixtures.py's deterministic initialisation (its seed for the variant), without the
fixtures' calibration; the file's metadata says `purpose: timing`.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import make_fixtures as M  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("variant", choices=list(M.VARIANTS))
    ap.add_argument("out")
    for k, v in M.FULL.items():
        ap.add_argument("--" + k, type=int, default=v, help="default %d (the authors')" % v)
    a = ap.parse_args(argv)
    widths = {k: getattr(a, k) for k in M.FULL}
    model = M.R.build_model(a.variant, **widths)
    sd = M.init_weights(model, M.WEIGHT_SEED[a.variant])
    info = M.detect_variant(sd)
    if info["variant"] != a.variant:
        raise SystemExit("built %s, detected %s" % (a.variant, info["variant"]))
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    M.save_safetensors(sd, a.out, dict(variant=a.variant, seed=M.WEIGHT_SEED[a.variant], purpose="timing",
                                       **widths))
    print("%s: %s at widths %s" % (a.out, a.variant, widths))


if __name__ == "__main__":
    sys.exit(main())
