"""PyTorch reference of GC-Net / GCNetLiDAR (CCVNorm, Wang et al., IROS 2019).

Written only from /work/shared/reference/ARCHITECTURE.md (the spec), which records the authors' code
(zswang666/Stereo-LiDAR-CCVNorm @ c40b09e). Section numbers below refer to that spec.

Variants
    'gcnet'             plain GC-Net, 3-channel RGB input                              (§5.2 last note, §13.2)
    'categorical_hier'  Input Fusion + hierarchical categorical CCVNorm (full model)   (§8.3)
    'categorical'       Input Fusion + categorical CCVNorm                             (§8.2)
    'continuous'        Input Fusion + continuous CCVNorm                              (§8.4)

Widths are parameters (defaults = the authors' model):
    F  = 2D feature width                 (32)
    c1 = l19, l20, l36 output width       (32)
    c2 = l21..l29, l33..l35 output width  (64)
    c3 = l30..l32 output width            (128)
    maxdisp                               (192): cost volume D = maxdisp/2, one-hot n_level = maxdisp,
                                                  CCV Dc = D/2, D/4, D/8, D/16.

Engine extension (NOT in the authors' code): inputs whose H or W is not a multiple of 32 are padded at the
bottom/right to the next multiple of 32 (RGB: edge replication, sparse disparity: 0 = invalid), run, and the
disparity is cropped back to [:H, :W]. On multiples of 32 this is the identity. See `pad_inputs`.

Public API
    build_model(variant, F=32, c1=32, c2=64, c3=128, maxdisp=192) -> CCVNormRef (eval mode)
    forward(model, left_rgb, right_rgb, left_sd, right_sd, capture=None) -> disparity [1,1,H,W]
    CAPTURE_NAMES: names written into `capture`.

RGB is expected already in [0, 1] (i.e. already divided by 255, §9). Sparse disparity is in full-resolution
pixels, 0 = invalid. Batch must be 1 (§1, §8.6).
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as TF

VARIANTS = ("gcnet", "categorical_hier", "categorical", "continuous")
LIDAR_VARIANTS = ("categorical_hier", "categorical", "continuous")
BN_EPS = 1e-5   # every nn.BatchNorm2d / nn.BatchNorm3d (§1)
CCV_EPS = 2e-5  # every CCVNorm (§8.1)
PAD_MULTIPLE = 32

CAPTURE_NAMES = (
    ["feat_left", "feat_right"]
    + ["l%d" % i for i in range(19, 38)]
)

# CCV layer name -> pooling factor of its conditioning map (§7.1 table)
CCV_LEVEL = {"l21": 4, "l24": 8, "l27": 16, "l30": 32, "l33": 16, "l34": 8, "l35": 4}


# ----------------------------------------------------------------------------------------------------------
# Inference-mode batch norm (always uses the running statistics, whatever the module's train flag)
# ----------------------------------------------------------------------------------------------------------

def _bcast(v: torch.Tensor, ndim: int) -> torch.Tensor:
    return v.view(1, -1, *([1] * (ndim - 2)))


def bn_infer(x, mean, var, weight, bias, eps):
    """y = (x - mean[c]) / sqrt(var[c] + eps) * weight[c] + bias[c]   (§1)."""
    n = x.dim()
    y = (x - _bcast(mean, n)) / torch.sqrt(_bcast(var, n) + eps)
    if weight is not None:
        y = y * _bcast(weight, n)
    if bias is not None:
        y = y + _bcast(bias, n)
    return y


class BatchNorm2dInfer(nn.BatchNorm2d):
    def __init__(self, c):
        super().__init__(c, eps=BN_EPS)

    def forward(self, x):
        return bn_infer(x, self.running_mean, self.running_var, self.weight, self.bias, self.eps)


class BatchNorm3dInfer(nn.BatchNorm3d):
    def __init__(self, c):
        super().__init__(c, eps=BN_EPS)

    def forward(self, x):
        return bn_infer(x, self.running_mean, self.running_var, self.weight, self.bias, self.eps)


# ----------------------------------------------------------------------------------------------------------
# 2D feature extractor (§3)
# ----------------------------------------------------------------------------------------------------------

class BasicBlock(nn.Module):
    """ResNet BasicBlock without downsample: ReLU(BN2(conv2(ReLU(BN1(conv1(x))))) + x), bias-free convs."""

    def __init__(self, ch):
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, 1, 1, bias=False)
        self.bn1 = BatchNorm2dInfer(ch)
        self.relu = nn.ReLU()
        self.conv2 = nn.Conv2d(ch, ch, 3, 1, 1, bias=False)
        self.bn2 = BatchNorm2dInfer(ch)

    def forward(self, x):
        t = torch.relu(self.bn1(self.conv1(x)))
        u = self.bn2(self.conv2(t))
        return torch.relu(u + x)


class Feature2d(nn.Module):
    def __init__(self, in_ch, F):
        super().__init__()
        self.conv1 = nn.Sequential(nn.Conv2d(in_ch, F, 5, 2, 2, bias=True), BatchNorm2dInfer(F), nn.ReLU())
        self.block1 = nn.Sequential(*[BasicBlock(F) for _ in range(8)])
        self.conv2 = nn.Conv2d(F, F, 3, 1, 1, bias=True)  # layer 18: no BN, no ReLU

    def forward(self, x):
        return self.conv2(self.block1(self.conv1(x)))


# ----------------------------------------------------------------------------------------------------------
# Cost volume (§4)
# ----------------------------------------------------------------------------------------------------------

def build_cost_volume(fl: torch.Tensor, fr: torch.Tensor, D: int) -> torch.Tensor:
    """[N, 2C, D, h, w]: channels [0,C) = fL at every x (no border zeroing); [C,2C) = fR[x-d] if x >= d else 0."""
    n, c, h, w = fl.shape
    cost = fl.new_zeros(n, 2 * c, D, h, w)
    for d in range(D):
        cost[:, :c, d] = fl
        if d < w:
            cost[:, c:, d, :, d:] = fr[:, :, :, : w - d]
    return cost


# ----------------------------------------------------------------------------------------------------------
# LiDAR conditioning maps (§7)
# ----------------------------------------------------------------------------------------------------------

def lidar_onehot(sd: torch.Tensor, n_level: int) -> torch.Tensor:
    """Full-resolution one-hot over n_level 2-px bins (§7.1 step A).

    sd: [1, 1, H, W] disparity px, <= 0 invalid.  Returns [1, n_level, H, W] with
      invalid pixel (s <= 0): all entries -1;
      valid pixel: entry k = 1 iff 2k-1 < s < 2k+1 (both strict), else 0.
    Bin edges are exact integers, so the comparisons agree between f32 and f64.
    """
    assert sd.dim() == 4 and sd.shape[1] == 1
    k = torch.arange(n_level, dtype=sd.dtype, device=sd.device).view(1, n_level, 1, 1)
    lower = 2.0 * k - 1.0
    upper = 2.0 * k + 1.0
    onehot = ((sd > lower) & (sd < upper)).to(sd.dtype)
    invalid = (sd <= 0).expand_as(onehot)
    return torch.where(invalid, torch.full_like(onehot, -1.0), onehot)


def categorical_condition_maps(sd: torch.Tensor, maxdisp: int) -> dict:
    """Cascaded nn.MaxPool3d(2) on the 4D (1, n_level, H, W) one-hot (§7.1 step B).

    PyTorch treats the 4D tensor as unbatched (C=1, D=n_level, H, W): the bin axis is pooled with space.
    Returns {2: M2, 4: M4, 8: M8, 16: M16, 32: M32}, each [1, n_level/f, H/f, W/f].
    """
    m = lidar_onehot(sd, maxdisp)
    pool = nn.MaxPool3d(2)
    maps = {}
    for f in (2, 4, 8, 16, 32):
        m = pool(m)
        maps[f] = m
    return maps


def continuous_condition_maps(sd: torch.Tensor) -> dict:
    """Cascaded nn.MaxPool2d(2) of the raw sparse disparity (§7.2). {f: [1, 1, H/f, W/f]}."""
    m = sd
    pool = nn.MaxPool2d(2)
    maps = {}
    for f in (2, 4, 8, 16, 32):
        m = pool(m)
        maps[f] = m
    return maps


# ----------------------------------------------------------------------------------------------------------
# CCVNorm modules (§8)
# ----------------------------------------------------------------------------------------------------------

class _CCVNormBase(nn.Module):
    def _register_stats(self, C):
        self.register_buffer("running_mean", torch.zeros(C))
        self.register_buffer("running_var", torch.ones(C))
        self.register_buffer("num_batches_tracked", torch.tensor(0, dtype=torch.long))

    def _normalize(self, x):
        # F.batch_norm(training=False, weight=None, bias=None, eps=2e-5) (§8.1)
        return bn_infer(x, self.running_mean, self.running_var, None, None, CCV_EPS)

    def _check(self, x, cond_hw):
        assert x.dim() == 5 and x.shape[0] == 1, "batch must be 1 (§8.6)"
        assert x.shape[1] == self.C and x.shape[2] == self.Dc, (tuple(x.shape), self.C, self.Dc)
        assert tuple(x.shape[3:]) == tuple(cond_hw), ("condition map size mismatch", tuple(x.shape), cond_hw)


class CategoricalHierCCVNorm(_CCVNormBase):
    """§8.3. cond: [1, Dc, h, w] multi-hot (or -1 where invalid)."""

    def __init__(self, C, Dc):
        super().__init__()
        self.C, self.Dc = C, Dc
        self.catcbn_weight_weight = nn.Parameter(torch.ones(1, C, Dc))   # phi^g[c, d]
        self.catcbn_weight_bias = nn.Parameter(torch.zeros(1, C, Dc))    # psi^g[c, d]
        self.catcbn_bias_weight = nn.Parameter(torch.ones(1, C, Dc))     # phi^h[c, d]
        self.catcbn_bias_bias = nn.Parameter(torch.zeros(1, C, Dc))      # psi^h[c, d]
        self.catcbn_weight = nn.Parameter(torch.ones(1, C, Dc))          # g table [c, bin k]
        self.catcbn_bias = nn.Parameter(torch.zeros(1, C, Dc))           # h table [c, bin k]
        self.invalid_weight = nn.Parameter(torch.ones(1, C, Dc, 1))      # gamma for invalid cells [c, d]
        self.invalid_bias = nn.Parameter(torch.zeros(1, C, Dc, 1))       # beta for invalid cells [c, d]
        self._register_stats(C)

    def gamma_beta(self, cond):
        m = cond[0]                                   # [Dc (bin k), h, w]
        invalid = cond[0, 0] == -1                    # [h, w]  (entry 0 of batch 0, §8.6)
        g = torch.einsum("ck,khw->chw", self.catcbn_weight[0], m)
        h = torch.einsum("ck,khw->chw", self.catcbn_bias[0], m)
        gamma = self.catcbn_weight_weight[0][:, :, None, None] * g[:, None] \
            + self.catcbn_weight_bias[0][:, :, None, None]
        beta = self.catcbn_bias_weight[0][:, :, None, None] * h[:, None] \
            + self.catcbn_bias_bias[0][:, :, None, None]
        inv_g = self.invalid_weight[0, :, :, 0][:, :, None, None].expand_as(gamma)
        inv_b = self.invalid_bias[0, :, :, 0][:, :, None, None].expand_as(beta)
        gamma = torch.where(invalid, inv_g, gamma)
        beta = torch.where(invalid, inv_b, beta)
        return gamma[None], beta[None]                # [1, C, Dc, h, w]

    def forward(self, x, cond):
        self._check(x, cond.shape[2:])
        assert cond.shape[1] == self.Dc
        gamma, beta = self.gamma_beta(cond)
        return self._normalize(x) * gamma + beta


class CategoricalCCVNorm(_CCVNormBase):
    """§8.2. Row r = c*Dc + d, column k = LiDAR bin; invalid cells read column Dc-1; column Dc never read."""

    def __init__(self, C, Dc):
        super().__init__()
        self.C, self.Dc = C, Dc
        self.weight = nn.Parameter(torch.ones(1, C * Dc, Dc + 1))
        self.bias = nn.Parameter(torch.zeros(1, C * Dc, Dc + 1))
        self._register_stats(C)

    def gamma_beta(self, cond):
        C, Dc = self.C, self.Dc
        m = cond[0]                                   # [Dc, h, w]
        invalid = cond[0, 0] == -1
        hh, ww = m.shape[1:]
        gamma = torch.einsum("rk,khw->rhw", self.weight[0, :, :Dc], m).reshape(C, Dc, hh, ww)
        beta = torch.einsum("rk,khw->rhw", self.bias[0, :, :Dc], m).reshape(C, Dc, hh, ww)
        inv_g = self.weight[0, :, Dc - 1].reshape(C, Dc)[:, :, None, None].expand_as(gamma)
        inv_b = self.bias[0, :, Dc - 1].reshape(C, Dc)[:, :, None, None].expand_as(beta)
        gamma = torch.where(invalid, inv_g, gamma)
        beta = torch.where(invalid, inv_b, beta)
        return gamma[None], beta[None]

    def forward(self, x, cond):
        self._check(x, cond.shape[2:])
        assert cond.shape[1] == self.Dc
        gamma, beta = self.gamma_beta(cond)
        return self._normalize(x) * gamma + beta


class ContinuousCCVNorm(_CCVNormBase):
    """§8.4. gamma = gamma_conv(P), beta = beta_conv(P); P = max-pooled raw disparity [1, 1, h, w].

    The authors' invalid test looks for -1 in entry 0 of batch 0; the continuous condition marks invalid with 0,
    so it never fires for sd >= 0 and `weight` / `bias` are dead. It is kept literally here.
    """

    def __init__(self, C, Dc):
        super().__init__()
        self.C, self.Dc = C, Dc
        self.weight = nn.Parameter(torch.ones(1, C, Dc, 1))   # dead
        self.bias = nn.Parameter(torch.zeros(1, C, Dc, 1))    # dead
        self._register_stats(C)
        self.gamma_conv = nn.Conv2d(1, C * Dc, 1, bias=True)
        self.beta_conv = nn.Conv2d(1, C * Dc, 1, bias=True)

    def gamma_beta(self, cond):
        C, Dc = self.C, self.Dc
        hh, ww = cond.shape[2:]
        gamma = self.gamma_conv(cond).reshape(1, C, Dc, hh, ww)
        beta = self.beta_conv(cond).reshape(1, C, Dc, hh, ww)
        invalid = cond[0, 0] == -1                    # never true for sd >= 0
        gamma = torch.where(invalid, self.weight[:, :, :, :, None].expand_as(gamma), gamma)
        beta = torch.where(invalid, self.bias[:, :, :, :, None].expand_as(beta), beta)
        return gamma, beta

    def forward(self, x, cond):
        self._check(x, cond.shape[2:])
        assert cond.shape[1] == 1
        gamma, beta = self.gamma_beta(cond)
        return self._normalize(x) * gamma + beta


NORM_CLASSES = {
    "categorical_hier": CategoricalHierCCVNorm,
    "categorical": CategoricalCCVNorm,
    "continuous": ContinuousCCVNorm,
}


# ----------------------------------------------------------------------------------------------------------
# 3D layers (§5)
# ----------------------------------------------------------------------------------------------------------

def conv3(cin, cout):
    return nn.Conv3d(cin, cout, 3, 1, 1, bias=True)


def down(cin, cout):
    return nn.Conv3d(cin, cout, 3, 2, 1, bias=True)


def up(cin, cout):
    # output_padding = stride - (k - 2*pad) = 1 -> output exactly 2n per dim (§5.1)
    return nn.ConvTranspose3d(cin, cout, 3, 2, 1, output_padding=1, bias=True)


def conv_bn_relu(conv, cout):
    return nn.Sequential(conv, BatchNorm3dInfer(cout), nn.ReLU())


class ConvCCVNorm(nn.Module):
    """conv3d -> CCVNorm(cond) -> ReLU; keys conv3d.* and bn_layer.*"""

    def __init__(self, conv, norm):
        super().__init__()
        self.conv3d = conv
        self.bn_layer = norm
        self.relu = nn.ReLU()

    def forward(self, x, cond):
        return torch.relu(self.bn_layer(self.conv3d(x), cond))


def add3d(a, b):
    """myAdd3d: crop both operands to their common D x H x W, then add (§5.2 notes)."""
    d = min(a.shape[2], b.shape[2])
    h = min(a.shape[3], b.shape[3])
    w = min(a.shape[4], b.shape[4])
    return a[:, :, :d, :h, :w] + b[:, :, :d, :h, :w]


class Feature3d(nn.Module):
    def __init__(self, variant, F, c1, c2, c3, maxdisp):
        super().__init__()
        self.variant = variant
        D = maxdisp // 2
        cv = 2 * F
        lidar = variant in LIDAR_VARIANTS

        def ccv(conv, cout, Dc):
            if lidar:
                return ConvCCVNorm(conv, NORM_CLASSES[variant](cout, Dc))
            return conv_bn_relu(conv, cout)

        self.l19 = conv_bn_relu(conv3(cv, c1), c1)
        self.l20 = conv_bn_relu(conv3(c1, c1), c1)
        self.l21 = ccv(down(cv, c2), c2, D // 2)
        self.l22 = conv_bn_relu(conv3(c2, c2), c2)
        self.l23 = conv_bn_relu(conv3(c2, c2), c2)
        self.l24 = ccv(down(c2, c2), c2, D // 4)
        self.l25 = conv_bn_relu(conv3(c2, c2), c2)
        self.l26 = conv_bn_relu(conv3(c2, c2), c2)
        self.l27 = ccv(down(c2, c2), c2, D // 8)
        self.l28 = conv_bn_relu(conv3(c2, c2), c2)
        self.l29 = conv_bn_relu(conv3(c2, c2), c2)
        self.l30 = ccv(down(c2, c3), c3, D // 16)
        self.l31 = conv_bn_relu(conv3(c3, c3), c3)
        self.l32 = conv_bn_relu(conv3(c3, c3), c3)
        self.l33 = ccv(up(c3, c2), c2, D // 8)
        self.l34 = ccv(up(c2, c2), c2, D // 4)
        self.l35 = ccv(up(c2, c2), c2, D // 2)
        self.l36 = conv_bn_relu(up(c2, c1), c1)
        self.l37 = up(c1, 1)  # bare ConvTranspose3d: keys l37.weight / l37.bias

    def _ccv(self, name, x, cond_maps):
        layer = getattr(self, name)
        if isinstance(layer, ConvCCVNorm):
            return layer(x, cond_maps[CCV_LEVEL[name]])
        return layer(x)

    def forward(self, cost, cond_maps, capture=None):
        cap = capture if capture is not None else {}
        x19 = self.l19(cost); cap["l19"] = x19
        x20 = self.l20(x19); cap["l20"] = x20
        x21 = self._ccv("l21", cost, cond_maps); cap["l21"] = x21
        x22 = self.l22(x21); cap["l22"] = x22
        x23 = self.l23(x22); cap["l23"] = x23
        x24 = self._ccv("l24", x21, cond_maps); cap["l24"] = x24
        x25 = self.l25(x24); cap["l25"] = x25
        x26 = self.l26(x25); cap["l26"] = x26
        x27 = self._ccv("l27", x24, cond_maps); cap["l27"] = x27
        x28 = self.l28(x27); cap["l28"] = x28
        x29 = self.l29(x28); cap["l29"] = x29
        x30 = self._ccv("l30", x27, cond_maps); cap["l30"] = x30
        x31 = self.l31(x30); cap["l31"] = x31
        x32 = self.l32(x31); cap["l32"] = x32
        x33 = add3d(self._ccv("l33", x32, cond_maps), x29); cap["l33"] = x33
        x34 = add3d(self._ccv("l34", x33, cond_maps), x26); cap["l34"] = x34
        x35 = add3d(self._ccv("l35", x34, cond_maps), x23); cap["l35"] = x35
        x36 = add3d(self.l36(x35), x20); cap["l36"] = x36
        x37 = self.l37(x36); cap["l37"] = x37
        return soft_argmin(x37)


def soft_argmin(cost37: torch.Tensor) -> torch.Tensor:
    """§6: softmax over d of -c (max-subtracted), expectation over d = 0..maxdisp-1. [1,1,Dm,H,W] -> [1,1,H,W]."""
    c = cost37[:, 0]                                   # [1, Dm, H, W]
    p = torch.softmax(-c, dim=1)
    d = torch.arange(c.shape[1], dtype=c.dtype, device=c.device).view(1, -1, 1, 1)
    return (p * d).sum(dim=1, keepdim=True)


# ----------------------------------------------------------------------------------------------------------
# Whole model
# ----------------------------------------------------------------------------------------------------------

class CCVNormRef(nn.Module):
    def __init__(self, variant="categorical_hier", F=32, c1=32, c2=64, c3=128, maxdisp=192):
        super().__init__()
        if variant not in VARIANTS:
            raise ValueError("unknown variant %r (expected one of %s)" % (variant, VARIANTS))
        if maxdisp % 32 != 0:
            raise ValueError("maxdisp must be a multiple of 32 (D/16 levels at l30)")
        self.variant = variant
        self.widths = dict(F=F, c1=c1, c2=c2, c3=c3, maxdisp=maxdisp)
        self.maxdisp = maxdisp
        self.D = maxdisp // 2
        in_ch = 3 if variant == "gcnet" else 4
        self.layer2d = Feature2d(in_ch, F)
        self.layer3d = Feature3d(variant, F, c1, c2, c3, maxdisp)

    @property
    def is_lidar(self):
        return self.variant in LIDAR_VARIANTS


def build_model(variant="categorical_hier", F=32, c1=32, c2=64, c3=128, maxdisp=192) -> CCVNormRef:
    return CCVNormRef(variant, F, c1, c2, c3, maxdisp).eval()


# ----------------------------------------------------------------------------------------------------------
# Padding rule (engine extension) and forward
# ----------------------------------------------------------------------------------------------------------

def padded_size(h, w, multiple=PAD_MULTIPLE):
    return int(math.ceil(h / multiple) * multiple), int(math.ceil(w / multiple) * multiple)


def pad_inputs(left_rgb, right_rgb, left_sd, right_sd, multiple=PAD_MULTIPLE):
    """Pad bottom/right to the next multiple: RGB by edge replication, sparse disparity with 0 (invalid)."""
    h, w = left_rgb.shape[-2:]
    hp, wp = padded_size(h, w, multiple)
    if (hp, wp) == (h, w):
        return left_rgb, right_rgb, left_sd, right_sd
    pad = (0, wp - w, 0, hp - h)
    rep = lambda t: TF.pad(t, pad, mode="replicate")
    zero = lambda t: TF.pad(t, pad, mode="constant", value=0.0)
    return rep(left_rgb), rep(right_rgb), zero(left_sd), zero(right_sd)


def forward(model: CCVNormRef, left_rgb, right_rgb, left_sd, right_sd, capture=None):
    """Run the model. Inputs [1,3,H,W] RGB in [0,1], [1,1,H,W] sparse disparity px (0 invalid).

    Computes in the model's dtype (call model.double() for float64). Returns disparity [1,1,H,W].
    If `capture` is a dict it receives CAPTURE_NAMES tensors at the padded size (post-activation / post-skip;
    l37 is the raw output before the softmax).
    """
    p = next(model.parameters())
    dt, dev = p.dtype, p.device
    left_rgb, right_rgb, left_sd, right_sd = (
        torch.as_tensor(t).to(device=dev, dtype=dt) for t in (left_rgb, right_rgb, left_sd, right_sd))
    assert left_rgb.shape[:2] == (1, 3) and right_rgb.shape == left_rgb.shape, left_rgb.shape
    assert left_sd.shape == (1, 1) + tuple(left_rgb.shape[2:]) and right_sd.shape == left_sd.shape
    h, w = left_rgb.shape[-2:]
    lr, rr, ls, rs = pad_inputs(left_rgb, right_rgb, left_sd, right_sd)

    with torch.no_grad():
        if model.is_lidar:
            xl = torch.cat([lr, ls], dim=1)  # Input Fusion: sd as channel 3 (§2, §9)
            xr = torch.cat([rr, rs], dim=1)
        else:
            xl, xr = lr, rr
        fl = model.layer2d(xl)
        fr = model.layer2d(xr)
        if capture is not None:
            capture["feat_left"] = fl
            capture["feat_right"] = fr
        cost = build_cost_volume(fl, fr, model.D)
        if model.variant in ("categorical_hier", "categorical"):
            cond = categorical_condition_maps(ls, model.maxdisp)
        elif model.variant == "continuous":
            cond = continuous_condition_maps(ls)
        else:
            cond = {}
        disp = model.layer3d(cost, cond, capture)
    return disp[:, :, :h, :w]
