#!/usr/bin/env python3
"""Convert an authors'-code checkpoint (torch.save) into a safetensors weights file for the ccvnorm engine.

Accepted inputs (spec ARCHITECTURE.md §13):
  * the repo's checkpoint dict {'model': state_dict, 'optim': ..., 'epoch': ..., 'global_step': ...};
  * a bare state_dict (a mapping whose values are all tensors).
Keys may carry the DataParallel prefix 'module.'; it is stripped. Tensor names are otherwise kept exactly.
All tensors are written contiguous; float32 stays float32, num_batches_tracked stays int64 (scalar, shape []).

The detected variant (gcnet / categorical_hier / categorical / continuous / naive_*) and widths are printed,
and recorded in the safetensors metadata. For the four engine variants the key names, order and shapes are
checked against tools/reference/ccvnorm_ref.py built at the detected widths.

Usage:
  python3 tools/convert_checkpoint.py CHECKPOINT.ckpt OUT.safetensors [--unsafe-pickle]

torch.load is called with weights_only=True. Checkpoints whose optimiser/scheduler state holds arbitrary
Python objects need --unsafe-pickle (only for files you trust: it runs pickle).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import OrderedDict

import torch

PREFIX = "module."


class ConvertError(Exception):
    pass


def load_checkpoint(path: str, unsafe_pickle: bool = False):
    if not os.path.isfile(path):
        raise ConvertError("%s: no such file" % path)
    try:
        return torch.load(path, map_location="cpu", weights_only=not unsafe_pickle)
    except Exception as e:  # noqa: BLE001
        hint = "" if unsafe_pickle else " (if the file is trusted and holds non-tensor Python objects, retry with --unsafe-pickle)"
        raise ConvertError("%s: torch.load failed: %s%s" % (path, e, hint)) from e


def extract_state_dict(obj, path: str) -> "OrderedDict[str, torch.Tensor]":
    """Return the state_dict with 'module.' stripped; raise ConvertError naming `path` on bad input."""
    if not isinstance(obj, dict):
        raise ConvertError("%s: top level is %s, expected a dict (checkpoint with key 'model', or a state_dict)"
                           % (path, type(obj).__name__))
    looks_bare = any(isinstance(k, str) and k.split(".", 2)[int(k.startswith(PREFIX))] in ("layer2d", "layer3d")
                     for k in obj)
    if "model" in obj:
        sd = obj["model"]
        if not isinstance(sd, dict):
            raise ConvertError("%s: checkpoint['model'] is %s, expected a state_dict" % (path, type(sd).__name__))
    elif looks_bare:
        sd = obj  # bare state_dict
    else:
        keys = ", ".join(repr(k) for k in list(obj.keys())[:10])
        raise ConvertError("%s: no 'model' key in the checkpoint and it is not a bare state_dict "
                           "(top-level keys: %s)" % (path, keys))
    if not sd:
        raise ConvertError("%s: the state_dict is empty" % path)
    out = OrderedDict()
    for k, v in sd.items():
        if not isinstance(k, str):
            raise ConvertError("%s: state_dict key %r is not a string" % (path, k))
        if not isinstance(v, torch.Tensor):
            raise ConvertError("%s: state_dict entry %r is %s, not a tensor" % (path, k, type(v).__name__))
        name = k[len(PREFIX):] if k.startswith(PREFIX) else k
        if name in out:
            raise ConvertError("%s: duplicate key %r after stripping %r" % (path, name, PREFIX))
        out[name] = v
    return out


def detect_variant(sd) -> dict:
    """Detect model variant and widths from key names / shapes. Returns dict(variant=..., F=..., ...)."""
    def shape(k):
        if k not in sd:
            raise ConvertError("missing key %r: not a GC-Net / GCNetLiDAR state_dict" % k)
        return tuple(sd[k].shape)

    w1 = shape("layer2d.conv1.0.weight")        # [F, in, 5, 5]
    F, in_ch = w1[0], w1[1]
    c1 = shape("layer3d.l19.0.weight")[0]
    c3 = shape("layer3d.l31.0.weight")[0]
    c2 = shape("layer3d.l22.0.weight")[0]
    if "layer3d.l21.0.weight" in sd:
        variant = "gcnet"
        maxdisp = None
    else:
        p = "layer3d.l21.bn_layer."
        if p + "catcbn_weight_weight" in sd:
            variant = "categorical_hier"
            Dc = shape(p + "catcbn_weight_weight")[2]
        elif p + "gamma_conv.weight" in sd:
            if p + "weight" in sd:
                variant = "continuous"
                Dc = shape(p + "weight")[2]
            else:
                variant = "naive_continuous"
                Dc = None
        elif p + "weight" in sd:
            s = shape(p + "weight")
            if s[-1] == 1:
                variant = "naive_categorical"
                Dc = None
            else:
                variant = "categorical"
                Dc = s[2] - 1
        else:
            raise ConvertError("unrecognised layer3d.l21 layout: %s"
                               % [k for k in sd if k.startswith("layer3d.l21.")])
        maxdisp = 4 * Dc if Dc is not None else None
    if variant == "gcnet" and in_ch != 3:
        raise ConvertError("plain GC-Net layout but conv1 has %d input channels (expected 3)" % in_ch)
    if variant != "gcnet" and in_ch != 4:
        raise ConvertError("GCNetLiDAR layout but conv1 has %d input channels (expected 4)" % in_ch)
    return dict(variant=variant, F=F, c1=c1, c2=c2, c3=c3, maxdisp=maxdisp)


def check_against_reference(sd, info, maxdisp_default=192):
    """For the four engine variants, compare names/order/shapes/dtypes with the reference model."""
    if info["variant"] not in ("gcnet", "categorical_hier", "categorical", "continuous"):
        return "not checked (variant has no engine reference)"
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "reference"))
    import ccvnorm_ref as R  # noqa: E402
    md = info["maxdisp"] or maxdisp_default
    ref = R.build_model(info["variant"], info["F"], info["c1"], info["c2"], info["c3"], md).state_dict()
    got, exp = list(sd.keys()), list(ref.keys())
    if set(got) != set(exp):
        missing = [k for k in exp if k not in sd][:5]
        extra = [k for k in got if k not in ref][:5]
        raise ConvertError("key set differs from the reference %s: missing %s, unexpected %s"
                           % (info["variant"], missing, extra))
    for k in exp:
        if tuple(sd[k].shape) != tuple(ref[k].shape):
            raise ConvertError("%s: shape %s, reference expects %s" % (k, tuple(sd[k].shape), tuple(ref[k].shape)))
        if sd[k].dtype != ref[k].dtype:
            raise ConvertError("%s: dtype %s, reference expects %s" % (k, sd[k].dtype, ref[k].dtype))
    return "matches reference (%d keys%s)" % (len(exp), "" if got == exp else ", order differs from reference")


def save_safetensors(sd, out_path, metadata=None):
    from safetensors.torch import save_file
    tensors = OrderedDict((k, v.detach().cpu().contiguous().clone()) for k, v in sd.items())
    meta = {k: str(v) for k, v in (metadata or {}).items()}
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    save_file(tensors, out_path, metadata=meta)


def convert(ckpt_path, out_path, unsafe_pickle=False, quiet=False):
    obj = load_checkpoint(ckpt_path, unsafe_pickle)
    sd = extract_state_dict(obj, ckpt_path)
    try:
        info = detect_variant(sd)
        check = check_against_reference(sd, info)
    except ConvertError as e:
        raise ConvertError("%s: %s" % (ckpt_path, e)) from e
    dtypes = sorted({str(v.dtype) for v in sd.values()})
    nparams = sum(v.numel() for v in sd.values() if v.is_floating_point())
    if not quiet:
        print("%s: variant=%s F=%s c1=%s c2=%s c3=%s maxdisp=%s" % (
            ckpt_path, info["variant"], info["F"], info["c1"], info["c2"], info["c3"], info["maxdisp"]))
        print("  %d tensors, %d floating-point values, dtypes %s; %s" % (len(sd), nparams, dtypes, check))
    meta = dict(info)
    meta["source"] = os.path.basename(ckpt_path)
    save_safetensors(sd, out_path, meta)
    if not quiet:
        print("  wrote %s" % out_path)
    return info


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("output")
    ap.add_argument("--unsafe-pickle", action="store_true",
                    help="torch.load with weights_only=False (runs pickle; trusted files only)")
    a = ap.parse_args(argv)
    try:
        convert(a.checkpoint, a.output, a.unsafe_pickle)
    except ConvertError as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
