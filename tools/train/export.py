#!/usr/bin/env python3
"""Export a training checkpoint (or a live model) to safetensors with exactly the authors' state_dict names.

All tensors contiguous; float32 stays float32, num_batches_tracked stays an int64 scalar (shape []).
Metadata (all strings): variant, F, c1, c2, c3, maxdisp, iterations, train_minutes, crop, seed, lr, stage.

    python tools/train/export.py tools/train/ckpt/full/giter-N.ckpt weights/ccvnorm_full.safetensors \\
        --variant categorical_hier [--F 16 --c1 16 --c2 32 --c3 32]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections import OrderedDict

import torch
from safetensors.torch import save_file

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "reference"))
import ccvnorm_ref as R  # noqa: E402


def clean_state_dict(sd, variant, widths):
    """Check names/shapes/order against the reference at these widths; return contiguous tensors."""
    ref = R.build_model(variant, **widths).state_dict()
    if list(ref.keys()) != list(sd.keys()):
        missing = [k for k in ref if k not in sd]
        extra = [k for k in sd if k not in ref]
        raise ValueError("state_dict names differ from the reference: missing %s extra %s" % (missing[:5], extra[:5]))
    out = OrderedDict()
    for k, v in sd.items():
        if tuple(v.shape) != tuple(ref[k].shape):
            raise ValueError("%s: shape %s, reference %s" % (k, tuple(v.shape), tuple(ref[k].shape)))
        if k.endswith("num_batches_tracked"):
            v = v.to(torch.int64).reshape(())
        else:
            v = v.to(torch.float32)
        out[k] = v.detach().to("cpu").clone().contiguous()
    return out


def export_state_dict(sd, path, meta):
    widths = meta["widths"]
    tensors = clean_state_dict(sd, meta["variant"], widths)
    md = {"variant": meta["variant"], "format": "ccvnorm state_dict (authors' names, zswang666/Stereo-LiDAR-CCVNorm)"}
    md.update({k: str(v) for k, v in widths.items()})
    for k, v in meta.items():
        if k not in ("variant", "widths"):
            md[k] = json.dumps(v) if not isinstance(v, str) else v
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    save_file(tensors, tmp, metadata=md)
    os.replace(tmp, path)
    os.chmod(path, 0o644)
    return len(tensors)


def export_model(model, path, meta):
    return export_state_dict(model.state_dict(), path, meta)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("ckpt")
    p.add_argument("out")
    p.add_argument("--variant", required=True)
    p.add_argument("--F", type=int, default=16)
    p.add_argument("--c1", type=int, default=16)
    p.add_argument("--c2", type=int, default=32)
    p.add_argument("--c3", type=int, default=32)
    p.add_argument("--maxdisp", type=int, default=192)
    a = p.parse_args()
    st = torch.load(a.ckpt, map_location="cpu", weights_only=True)
    widths = dict(F=a.F, c1=a.c1, c2=a.c2, c3=a.c3, maxdisp=a.maxdisp)
    n = export_state_dict(st["model"], a.out, dict(variant=a.variant, widths=widths,
                                                   iterations=int(st["global_step"]),
                                                   train_minutes=round(float(st.get("train_seconds", 0)) / 60, 1),
                                                   stage="from checkpoint"))
    print("wrote %s (%d tensors, step %d)" % (a.out, n, st["global_step"]))


if __name__ == "__main__":
    main()
