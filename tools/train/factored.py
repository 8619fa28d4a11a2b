"""The two 3D convolutions that read the cost volume (l19, stride 1; l21, stride 2), computed from the 2D feature
maps without building the volume. Training only: same values as `conv3d(R.build_cost_volume(fl, fr, D))` up to
float rounding (checked in selftest.py), about 1.5x less time per CPU iteration (l19's backward alone was a fifth).

Why it works (§4 of the reference: channels [0,C) hold fL(x) at every d, channels [C,2C) hold fR(x-d), 0 for x < d):
- the left half does not depend on d, so its 3x3x3 convolution is, per depth tap kd, a 2D convolution of fL with
  W[:, :C, kd], summed over the taps whose input depth s*d+kd-1 lies inside [0, D);
- the right half depends on x and d only through u = x' - d' (x' = s*x+kw-1, d' = s*d+kd-1), so per kd it is a 2D
  convolution of fR evaluated at v = x - d (shifted by the tap): one map over v, read at D shifts, the same shift
  structure as the volume itself, but with the layer's output channels and after the convolution;
- where the 3D convolution's zero padding at x' = w differs from fR(x'-d') (stride 1, last column), that column is
  recomputed exactly from a two-column slice of the volume.
"""

from __future__ import annotations

import types

import torch
import torch.nn.functional as TF


def volume_columns(fl: torch.Tensor, fr: torch.Tensor, D: int, x0: int = 0, x1: int | None = None) -> torch.Tensor:
    """Columns [x0, x1) of the cost volume (§4: fL(x) at every d, then fR(x - d), 0 for x < d); the whole volume
    by default (trainable.cost_volume). Built without per-d in-place slice assignment."""
    n, c, h, w = fl.shape
    x1 = w if x1 is None else x1
    left = fl[..., x0:x1].unsqueeze(2).expand(n, c, D, h, x1 - x0)
    frp = TF.pad(fr, (D, 0))  # D zero columns on the left
    right = torch.stack([frp[..., D - d + x0: D - d + x1] for d in range(D)], dim=2)
    return torch.cat([left, right], dim=1)


class Cost:
    """The cost volume in factored form: what `l19` and `l21` receive in training instead of the 5D tensor."""

    def __init__(self, fl: torch.Tensor, fr: torch.Tensor, D: int, channels_last: bool = False):
        self.fl, self.fr, self.D, self.cl = fl, fr, D, channels_last

    def columns(self, x0: int, x1: int) -> torch.Tensor:
        """The volume's columns [x0, x1) (for the exact border column)."""
        return volume_columns(self.fl, self.fr, self.D, x0, x1)


def _taps(s: int, d_out: int, D: int):
    """For each output depth index, the depth taps kd whose input depth s*d+kd-1 lies in [0, D)."""
    return [[kd for kd in range(3) if 0 <= s * d + kd - 1 < D] for d in range(d_out)]


def conv_factored(conv: torch.nn.Conv3d, cost: Cost) -> torch.Tensor:
    fl, fr, D = cost.fl, cost.fr, cost.D
    n, C, h, w = fl.shape
    s = conv.stride[0]
    assert conv.kernel_size == (3, 3, 3) and conv.padding == (1, 1, 1) and conv.stride == (s, s, s)
    assert conv.in_channels == 2 * C and s in (1, 2)
    wt, b = conv.weight, conv.bias
    wl, wr = wt[:, :C], wt[:, C:]
    d_out, h_out, w_out = (D - 1) // s + 1, (h - 1) // s + 1, (w - 1) // s + 1
    # left half: one 2D map per depth tap
    A = [TF.conv2d(fl, wl[:, :, kd], None, s, 1) for kd in range(3)]
    # right half, on fR padded with P zero columns on the left (P even: the stride-2 grid keeps its phase) and
    # 2 on the right; H[kd][..., t] is the tap's contribution at v = x - d = t - P // s
    P = D + (D % 2) + 2
    frp = TF.pad(fr, (P + 2, 2))
    H = [TF.conv2d(frp[..., 2 - kd:], wr[:, :, kd], None, s, (1, 0)) for kd in range(3)]
    L = min(t.shape[-1] for t in H)
    H = [t[..., :L] for t in H]
    E = H[0] + H[1] + H[2]
    Aall = A[0] + A[1] + A[2]
    o = P // s  # index of v = 0
    taps = _taps(s, d_out, D)
    sl = []
    for d, ks in enumerate(taps):
        a = o - d
        assert a >= 0 and a + w_out <= L
        if len(ks) == 3:
            sl.append(E[..., a:a + w_out])
        else:  # a border depth: its own taps, and the left taps it lacks taken back off the broadcast sum
            miss = [kd for kd in range(3) if kd not in ks]
            sl.append(sum(H[kd][..., a:a + w_out] for kd in ks) - sum(A[kd] for kd in miss))
    y = torch.stack(sl, dim=2) + Aall.unsqueeze(2)
    if b is not None:
        y = y + b.view(1, -1, 1, 1, 1)
    if s * (w_out - 1) + 1 >= w:  # the last output column reads x' = w, which the 3D padding zeroes
        x0 = s * (w_out - 1) - 1
        col = TF.pad(cost.columns(x0, w), (0, s * (w_out - 1) + 2 - w))
        exact = TF.conv3d(col, wt, b, s, (1, 1, 0))
        y = torch.cat([y[..., :w_out - 1], exact], dim=-1)
    assert y.shape[2:] == (d_out, h_out, w_out), (y.shape, d_out, h_out, w_out)
    if cost.cl:
        y = y.contiguous(memory_format=torch.channels_last_3d)
    return y


def _forward(self, x):
    if isinstance(x, Cost):
        return conv_factored(self, x)
    return self._conv_forward(x, self.weight, self.bias)


def make_factored(model) -> None:
    """Let the convolutions of l19 and l21 take a `Cost` (patched per instance, like trainable's norms)."""
    f3 = model.layer3d
    for name in ("l19", "l21"):
        layer = getattr(f3, name)
        conv = layer.conv3d if hasattr(layer, "conv3d") else layer[0]
        assert isinstance(conv, torch.nn.Conv3d)
        conv.forward = types.MethodType(_forward, conv)
