"""Training only, CPU float32: the stride-1 3x3x3 convolutions on small volumes (l25-l26, l28-l29, l31-l32 at the
training crops) through oneDNN instead of PyTorch's native loop.

PyTorch sends a batch-1 Conv3d to oneDNN only when N*C*D*H exceeds 20480; below that it takes `slow_conv3d`, whose
backward costs 20x oneDNN's forward here (a 32->32 conv on 24x16x32: 127 ms against 6.5 ms). This Function runs
the forward and the input gradient as oneDNN forward convolutions (the input gradient of a stride-1, padding-1
3x3x3 convolution is the convolution of the output gradient with the flipped, transposed kernel) and the weight
gradient as 27 matrix products on the zero-padded, flattened volumes (one per tap, each a shift in the flat
index). Values equal PyTorch's to float rounding (selftest); everything else takes the ordinary path.
"""

from __future__ import annotations

import types

import torch
import torch.nn.functional as TF

THRESHOLD = 20480  # PyTorch's own (Convolution.cpp, use_mkldnn): above it, oneDNN is used anyway
MIN = 512  # below it (the 1/32 volumes of small crops) the native loop is as fast


def _mkldnn(x, w, b):
    return torch.ops.aten.mkldnn_convolution(x, w, b, [1, 1, 1], [1, 1, 1], [1, 1, 1], 1)


def weight_grad(gy: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """d(sum(gy * conv3d(x, w, padding=1)))/dw for a 3x3x3 kernel: [co, ci, 3, 3, 3]."""
    n, ci, D, H, W = x.shape
    co = gy.shape[1]
    assert n == 1
    xf = TF.pad(x, (1, 1, 1, 1, 1, 1)).permute(0, 2, 3, 4, 1).reshape(-1, ci)
    gf = TF.pad(gy, (1, 1, 1, 1, 1, 1)).permute(0, 2, 3, 4, 1).reshape(-1, co)
    hw, wp = (H + 2) * (W + 2), W + 2
    m = hw + wp + 1  # flat rows before the first interior voxel (and after the last): the padding gy is 0 there
    gT = gf[m:gf.shape[0] - m].t()
    taps = []
    for kd in range(3):
        for kh in range(3):
            for kw in range(3):
                off = (kd - 1) * hw + (kh - 1) * wp + (kw - 1)
                taps.append(gT @ xf[m + off:xf.shape[0] - m + off])
    return torch.stack(taps, -1).view(co, ci, 3, 3, 3)


class _Conv(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, w, b):
        ctx.save_for_backward(x, w)
        ctx.has_bias = b is not None
        return _mkldnn(x, w, b)

    @staticmethod
    def backward(ctx, gy):
        x, w = ctx.saved_tensors
        gy = gy.contiguous(memory_format=torch.channels_last_3d)
        gx = gw = gb = None
        if ctx.needs_input_grad[0]:
            wf = w.flip(2, 3, 4).transpose(0, 1).contiguous(memory_format=torch.channels_last_3d)
            gx = _mkldnn(gy, wf, None)
        if ctx.needs_input_grad[1]:
            gw = weight_grad(gy, x)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            gb = gy.sum((0, 2, 3, 4))
        return gx, gw, gb


def applies(conv: torch.nn.Conv3d, x: torch.Tensor) -> bool:
    return (x.device.type == "cpu" and x.dtype == torch.float32 and x.dim() == 5 and x.shape[0] == 1
            and conv.weight.dtype == torch.float32 and not torch.is_autocast_enabled("cpu")
            and conv.kernel_size == (3, 3, 3) and conv.stride == (1, 1, 1) and conv.padding == (1, 1, 1)
            and conv.dilation == (1, 1, 1) and conv.groups == 1 and conv.padding_mode == "zeros"
            and MIN <= x.shape[0] * x.shape[1] * x.shape[2] * x.shape[3] <= THRESHOLD
            and torch.backends.mkldnn.is_available())


def conv(conv: torch.nn.Conv3d, x: torch.Tensor) -> torch.Tensor:
    if applies(conv, x):
        return _Conv.apply(x.contiguous(memory_format=torch.channels_last_3d), conv.weight, conv.bias)
    return conv._conv_forward(x, conv.weight, conv.bias)


def _forward(self, x):
    return conv(self, x)


def make_small(model) -> None:
    """Route every plain Conv3d of the model through `conv` (patched per instance; l19 / l21 are factored.py's)."""
    for m in model.modules():
        if type(m) is torch.nn.Conv3d and "forward" not in m.__dict__:
            m.forward = types.MethodType(_forward, m)
