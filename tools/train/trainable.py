"""Training-mode wrapper around tools/reference/ccvnorm_ref.py (which is inference-only).

The reference model always normalises with the running statistics and runs its `forward` under
torch.no_grad(). For training (as the authors: batch 1, model.train()) every BN / CCVNorm must use the
batch statistics and update the running buffers (momentum 0.1, §1/§8.1), and gradients must flow.
This module patches the normalisation of the reference modules *per instance* (the reference file itself is
not modified) and provides a differentiable forward with exactly the same data flow as ccvnorm_ref.forward.
"""

from __future__ import annotations

import sys
import types
from pathlib import Path

import torch
import torch.nn.functional as TF

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools" / "reference"))
import ccvnorm_ref as R  # noqa: E402

import factored as FC  # noqa: E402
import smallconv as SC  # noqa: E402

MOMENTUM = 0.1

_soft_argmin_ref = R.soft_argmin


def _soft_argmin_fp32(cost37):
    """The reference soft-argmin, always in float32: under bf16 autocast its sum over 192 levels would round the
    disparity to 0.5-1 px. Value-identical in float32 runs; float64 stays float64."""
    with torch.autocast(cost37.device.type, enabled=False):
        return _soft_argmin_ref(cost37 if cost37.dtype == torch.float64 else cost37.float())


R.soft_argmin = _soft_argmin_fp32
CL = False  # channels_last_3d cost volume (faster mkldnn 3D convs on CPU)
FACTORED = True  # l19 / l21 from the 2D features without the 5D volume (factored.py)


def _bn_forward(self, x):
    # nn.BatchNorm semantics: batch stats + running update in train mode, running stats in eval mode.
    if self.training:
        self.num_batches_tracked.add_(1)
    return TF.batch_norm(x, self.running_mean, self.running_var, self.weight, self.bias,
                         self.training, MOMENTUM, self.eps)


def _ccv_normalize(self, x):
    # authors: F.batch_norm(x, running_mean, running_var, None, None, self.training, momentum, eps=2e-5)
    if self.training:
        self.num_batches_tracked.add_(1)
    return TF.batch_norm(x, self.running_mean, self.running_var, None, None,
                         self.training, MOMENTUM, R.CCV_EPS)


def make_trainable(model: R.CCVNormRef) -> R.CCVNormRef:
    for m in model.modules():
        if isinstance(m, (R.BatchNorm2dInfer, R.BatchNorm3dInfer)):
            m.forward = types.MethodType(_bn_forward, m)
        elif isinstance(m, R._CCVNormBase):
            m._normalize = types.MethodType(_ccv_normalize, m)
    return model


def net_init(model: R.CCVNormRef) -> R.CCVNormRef:
    """Authors' net_init (§12): Conv2d/Conv3d ~ N(0, sqrt(2/(k_volume*out))); ConvTranspose3d keeps the PyTorch
    default; BN weight 1 bias 0; CCVNorm tables as constructed."""
    import math
    for m in model.modules():
        if isinstance(m, (torch.nn.Conv2d, torch.nn.Conv3d)):
            n = m.out_channels
            for k in m.kernel_size:
                n *= k
            m.weight.data.normal_(0, math.sqrt(2.0 / n))
        elif isinstance(m, (torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            m.weight.data.fill_(1)
            m.bias.data.zero_()
    return model


def build(variant, widths, seed=0):
    torch.manual_seed(seed)
    m = R.build_model(variant, **widths)
    net_init(m)
    make_trainable(m)
    FC.make_factored(m)
    SC.make_small(m)
    return m


def cost_volume(fl: torch.Tensor, fr: torch.Tensor, D: int) -> torch.Tensor:
    """Same values as R.build_cost_volume (§4), built without per-d in-place slice assignment: the reference's
    96 CopySlices make the backward pass quadratic in D (6 s of a 10 s iteration). Checked equal in selftest."""
    cost = FC.volume_columns(fl, fr, D)
    if CL:
        cost = cost.contiguous(memory_format=torch.channels_last_3d)
    return cost


def forward_train(model: R.CCVNormRef, left_rgb, right_rgb, left_sd, right_sd):
    """Differentiable forward; H, W must be multiples of 32. Inputs [1,3,H,W] in [0,1], [1,1,H,W] px."""
    if model.is_lidar:
        xl = torch.cat([left_rgb, left_sd], dim=1)
        xr = torch.cat([right_rgb, right_sd], dim=1)
    else:
        xl, xr = left_rgb, right_rgb
    fl = model.layer2d(xl)
    fr = model.layer2d(xr)
    # l19 and l21 read the volume in factored form (factored.py); cost_volume(fl, fr, model.D) is the same input
    cost = FC.Cost(fl, fr, model.D, CL) if FACTORED else cost_volume(fl, fr, model.D)
    if model.variant in ("categorical_hier", "categorical"):
        cond = R.categorical_condition_maps(left_sd, model.maxdisp)
    elif model.variant == "continuous":
        cond = R.continuous_condition_maps(left_sd)
    else:
        cond = {}
    return model.layer3d(cost, cond)
