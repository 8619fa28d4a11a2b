"""Self-checks of tools/reference/ccvnorm_ref.py against the spec (ARCHITECTURE.md), written independently.

Run:  python3 tools/reference/test_ref.py      (or: python3 -m pytest tools/reference/test_ref.py)

The expected values here are computed from the spec's statements with plain numpy loops (or hand-written
formulas), never by calling the code under test a second way.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import traceback
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / "tools"))
import ccvnorm_ref as R  # noqa: E402

torch.set_default_dtype(torch.float32)


# ----------------------------------------------------------------------------------------------------------
# independent helpers (numpy, straight from the spec's wording)
# ----------------------------------------------------------------------------------------------------------

def np_bins(s, n_level=192):
    """§7.1 step A for one scalar: None if invalid, else list of k with 2k-1 < s < 2k+1 (f32 comparisons)."""
    s = np.float32(s)
    if s <= 0:
        return None
    return [k for k in range(n_level) if np.float32(2 * k - 1) < s < np.float32(2 * k + 1)]


def np_closed_form(sd, level, n_level=192):
    """§7.1 closed form at level L: [Dc, H/f, W/f]; -1 for a block without valid pixel, else multi-hot."""
    f = 2 ** level
    dc = n_level // f
    h, w = sd.shape
    out = np.zeros((dc, h // f, w // f))
    for Y in range(h // f):
        for X in range(w // f):
            blk = sd[f * Y: f * Y + f, f * X: f * X + f].reshape(-1)
            valid = [v for v in blk if v > 0]
            if not valid:
                out[:, Y, X] = -1
                continue
            for v in valid:
                for k in np_bins(v, n_level):
                    out[k // f, Y, X] = 1
    return out


def small_model(variant, F=4, c1=4, c2=5, c3=6, maxdisp=64, seed=0):
    """Tiny model with random weights/statistics (float64)."""
    torch.manual_seed(seed)
    m = R.build_model(variant, F, c1, c2, c3, maxdisp)
    g = torch.Generator().manual_seed(seed)
    sd = m.state_dict()
    for k, v in sd.items():
        if v.dtype == torch.int64:
            continue
        if k.endswith("running_var"):
            sd[k] = torch.rand(v.shape, generator=g) + 0.5
        elif "gamma_conv.weight" in k or "beta_conv.weight" in k:
            sd[k] = (torch.rand(v.shape, generator=g) - 0.5) * 0.01
        else:
            sd[k] = (torch.rand(v.shape, generator=g) - 0.5) * (1.0 if v.dim() <= 1 or "bn_layer" in k else 0.6)
    m.load_state_dict(sd)
    return m.double().eval()


def rand_inputs(h, w, seed=0, density=0.3):
    g = np.random.default_rng(seed)
    lrgb = g.random((1, 3, h, w)).astype(np.float32)
    rrgb = g.random((1, 3, h, w)).astype(np.float32)
    lsd = np.where(g.random((1, 1, h, w)) < density, g.uniform(0.1, 60, (1, 1, h, w)), 0).astype(np.float32)
    rsd = np.where(g.random((1, 1, h, w)) < density, g.uniform(0.1, 60, (1, 1, h, w)), 0).astype(np.float32)
    return [torch.from_numpy(a) for a in (lrgb, rrgb, lsd, rsd)]


# ----------------------------------------------------------------------------------------------------------
# state_dict layout (§13)
# ----------------------------------------------------------------------------------------------------------

def test_state_dict_counts_and_params():
    want = {"gcnet": (233, 2846689), "categorical_hier": (275, 2938625),
            "categorical": (233, 3652865), "continuous": (261, 2915585)}
    for v, (nkeys, nparams) in want.items():
        m = R.build_model(v)
        sd = m.state_dict()
        assert len(sd) == nkeys, (v, len(sd))
        assert sum(p.numel() for p in m.parameters()) == nparams, v
        for k, t in sd.items():
            if k.endswith("num_batches_tracked"):
                assert t.dtype == torch.int64 and t.shape == (), k
            else:
                assert t.dtype == torch.float32, k
    hier = R.build_model("categorical_hier").state_dict()
    assert len([k for k, t in hier.items()]) == 275
    nparam = len(list(R.build_model("categorical_hier").parameters()))
    assert nparam == 170 and 275 - nparam == 105


def test_state_dict_names_and_shapes():
    sd = R.build_model("categorical_hier").state_dict()
    keys = list(sd)
    exp_head = ["layer2d.conv1.0.weight", "layer2d.conv1.0.bias", "layer2d.conv1.1.weight", "layer2d.conv1.1.bias",
                "layer2d.conv1.1.running_mean", "layer2d.conv1.1.running_var",
                "layer2d.conv1.1.num_batches_tracked", "layer2d.block1.0.conv1.weight",
                "layer2d.block1.0.bn1.weight"]
    assert keys[:len(exp_head)] == exp_head, keys[:10]
    shapes = {
        "layer2d.conv1.0.weight": [32, 4, 5, 5], "layer2d.block1.7.conv2.weight": [32, 32, 3, 3],
        "layer2d.conv2.weight": [32, 32, 3, 3], "layer2d.conv2.bias": [32],
        "layer3d.l19.0.weight": [32, 64, 3, 3, 3], "layer3d.l20.0.weight": [32, 32, 3, 3, 3],
        "layer3d.l21.conv3d.weight": [64, 64, 3, 3, 3], "layer3d.l21.bn_layer.catcbn_weight_weight": [1, 64, 48],
        "layer3d.l21.bn_layer.invalid_weight": [1, 64, 48, 1], "layer3d.l24.bn_layer.catcbn_bias": [1, 64, 24],
        "layer3d.l27.bn_layer.invalid_bias": [1, 64, 12, 1], "layer3d.l30.conv3d.weight": [128, 64, 3, 3, 3],
        "layer3d.l30.bn_layer.catcbn_weight": [1, 128, 6], "layer3d.l31.0.weight": [128, 128, 3, 3, 3],
        "layer3d.l33.conv3d.weight": [128, 64, 3, 3, 3], "layer3d.l33.conv3d.bias": [64],
        "layer3d.l34.conv3d.weight": [64, 64, 3, 3, 3], "layer3d.l35.bn_layer.catcbn_weight_weight": [1, 64, 48],
        "layer3d.l36.0.weight": [64, 32, 3, 3, 3], "layer3d.l36.1.running_var": [32],
        "layer3d.l37.weight": [32, 1, 3, 3, 3], "layer3d.l37.bias": [1],
    }
    for k, s in shapes.items():
        assert list(sd[k].shape) == s, (k, list(sd[k].shape), s)
    assert keys[-2:] == ["layer3d.l37.weight", "layer3d.l37.bias"]
    hier_order = ["catcbn_weight_weight", "catcbn_weight_bias", "catcbn_bias_weight", "catcbn_bias_bias",
                  "catcbn_weight", "catcbn_bias", "invalid_weight", "invalid_bias", "running_mean", "running_var",
                  "num_batches_tracked"]
    assert [k.split(".")[-1] for k in keys if k.startswith("layer3d.l21.bn_layer.")] == hier_order
    cat = R.build_model("categorical").state_dict()
    assert list(cat["layer3d.l21.bn_layer.weight"].shape) == [1, 3072, 49]
    assert list(cat["layer3d.l30.bn_layer.weight"].shape) == [1, 768, 7]
    cont = R.build_model("continuous").state_dict()
    assert [k[len("layer3d.l21.bn_layer."):] for k in cont if k.startswith("layer3d.l21.bn_layer.")] == [
        "weight", "bias", "running_mean", "running_var", "num_batches_tracked", "gamma_conv.weight",
        "gamma_conv.bias", "beta_conv.weight", "beta_conv.bias"]
    assert list(cont["layer3d.l21.bn_layer.gamma_conv.weight"].shape) == [3072, 1, 1, 1]
    assert list(cont["layer3d.l21.bn_layer.weight"].shape) == [1, 64, 48, 1]
    g = R.build_model("gcnet").state_dict()
    assert list(g["layer2d.conv1.0.weight"].shape) == [32, 3, 5, 5]
    assert "layer3d.l21.0.weight" in g and "layer3d.l21.1.running_mean" in g and "layer3d.l37.weight" in g
    assert list(g["layer3d.l33.0.weight"].shape) == [128, 64, 3, 3, 3]
    # reduced widths as used by the fixtures
    r = R.build_model("categorical", F=16, c1=16, c2=24, c3=32).state_dict()
    assert list(r["layer3d.l19.0.weight"].shape) == [16, 32, 3, 3, 3]
    assert list(r["layer3d.l21.conv3d.weight"].shape) == [24, 32, 3, 3, 3]
    assert list(r["layer3d.l21.bn_layer.weight"].shape) == [1, 24 * 48, 49]
    assert list(r["layer3d.l30.bn_layer.weight"].shape) == [1, 32 * 6, 7]
    assert list(r["layer3d.l33.conv3d.weight"].shape) == [32, 24, 3, 3, 3]
    assert list(r["layer3d.l36.0.weight"].shape) == [24, 16, 3, 3, 3]


def test_eps():
    m = R.build_model("categorical_hier")
    bns = [x for x in m.modules() if isinstance(x, torch.nn.modules.batchnorm._BatchNorm)]
    assert bns and all(b.eps == 1e-5 for b in bns)
    assert R.CCV_EPS == 2e-5
    # plain BN formula with eps 1e-5; CCVNorm normalisation with eps 2e-5
    bn = R.BatchNorm3dInfer(2).double()
    with torch.no_grad():
        bn.running_mean.copy_(torch.tensor([0.3, -0.1], dtype=torch.float64))
        bn.running_var.copy_(torch.tensor([1e-5, 2.0], dtype=torch.float64))
        bn.weight.copy_(torch.tensor([2.0, 0.5], dtype=torch.float64))
        bn.bias.copy_(torch.tensor([0.1, -0.2], dtype=torch.float64))
    bn.train()  # the reference must use running statistics regardless of the train flag
    x = torch.randn(1, 2, 2, 3, 3, dtype=torch.float64)
    y = bn(x)
    ref0 = (x[0, 0] - 0.3) / math.sqrt(1e-5 + 1e-5) * 2.0 + 0.1
    assert torch.allclose(y[0, 0], ref0, rtol=1e-12, atol=1e-12)
    n = R.CategoricalHierCCVNorm(2, 3).double()
    with torch.no_grad():
        n.running_mean.copy_(torch.tensor([0.3, -0.1], dtype=torch.float64))
        n.running_var.copy_(torch.tensor([1e-5, 2.0], dtype=torch.float64))
    xh = n._normalize(torch.ones(1, 2, 3, 1, 1, dtype=torch.float64))
    assert abs(xh[0, 0, 0, 0, 0].item() - 0.7 / math.sqrt(1e-5 + 2e-5)) < 1e-9


# ----------------------------------------------------------------------------------------------------------
# conditioning maps (§7)
# ----------------------------------------------------------------------------------------------------------

def test_onehot_bins():
    nl = 192
    vals = [1.0, 3.0, 5.0, 77.0, 191.0, 381.0, 383.0, 383.5, 400.5, 1e4, 0.5, 2.0, 4.0, 382.9, 0.0, -3.0,
            float(np.nextafter(np.float32(5.0), np.float32(0.0))), float(np.nextafter(np.float32(5.0), np.float32(9))),
            float(np.nextafter(np.float32(1.0), np.float32(0.0))), 1e-6]
    expected = {1.0: [], 3.0: [], 5.0: [], 77.0: [], 191.0: [], 381.0: [], 383.0: [], 383.5: [], 400.5: [],
                1e4: [], 0.5: [0], 2.0: [1], 4.0: [2], 382.9: [191], 0.0: None, -3.0: None}
    for dt in (torch.float32, torch.float64):
        sd = torch.tensor(vals, dtype=torch.float32).to(dt).view(1, 1, 1, -1)
        oh = R.lidar_onehot(sd, nl)
        assert oh.shape == (1, nl, 1, len(vals))
        for i, v in enumerate(vals):
            col = oh[0, :, 0, i]
            want = np_bins(v, nl)
            if v in expected:
                assert want == expected[v], (v, want)
            if want is None:
                assert torch.all(col == -1), v
            else:
                got = torch.nonzero(col == 1).view(-1).tolist()
                assert got == want, (v, got, want, dt)
                assert torch.all((col == 0) | (col == 1))
    # near-odd f32 neighbours land in the neighbouring bins
    assert np_bins(np.nextafter(np.float32(5.0), np.float32(0.0))) == [2]
    assert np_bins(np.nextafter(np.float32(5.0), np.float32(9.0))) == [3]


def _edge_case_sd(h, w, seed):
    g = np.random.default_rng(seed)
    sd = np.where(g.random((h, w)) < 0.25, g.uniform(0.01, 191, (h, w)), 0).astype(np.float32)
    odd = g.random((h, w)) < 0.05
    sd[odd & (sd > 0)] = (2 * g.integers(0, 96, (h, w)) + 1)[odd & (sd > 0)]
    sd[0:32, 32:64] = 0                                   # empty 32x32 block
    blk = sd[32:64, 0:32]                                 # binless 32x32 block
    m = blk > 0
    blk[m] = np.where(g.random(blk.shape) < 0.7, 2 * g.integers(0, 96, blk.shape) + 1, 400.5)[m]
    sd[4:8, 64:68] = 0
    sd[4, 64], sd[5, 66], sd[7, 67] = 10.25, 50.75, 180.5    # multi-hot 4x4 cell
    sd[8:12, 64:68] = 0
    sd[8, 64], sd[9, 65] = 5.0, 77.0                      # binless 4x4 cell
    sd[12, 70], sd[13, 71] = 250.5, 383.0
    return sd


def test_closed_form_equals_cascaded_maxpool():
    h, w = 64, 96
    sd = _edge_case_sd(h, w, 1)
    maps = R.categorical_condition_maps(torch.from_numpy(sd).view(1, 1, h, w).double(), 192)
    assert sorted(maps) == [2, 4, 8, 16, 32]
    for level in range(1, 6):
        f = 2 ** level
        got = maps[f][0].numpy()
        assert got.shape == (192 // f, h // f, w // f), got.shape
        want = np_closed_form(sd, level)
        assert np.array_equal(got, want), (level, np.argwhere(got != want)[:5])
    # the edge cases are really present
    m4 = maps[4][0].numpy()
    assert np.all(m4[:, 0:8, 8:16] == -1)                               # empty block -> invalid
    assert np.all(maps[32][0].numpy()[:, 1, 0] == 0)                    # binless 32x32 block -> all zero
    assert np.all(m4[:, 2, 16] == 0)                                    # binless 4x4 cell
    assert m4[:, 1, 16].sum() == 3                                      # multi-hot cell: 3 entries
    # "in disparity terms": entry j at level L covers (2^(L+1) j - 1, 2^(L+1) (j+1) - 1)
    for level in range(1, 6):
        f = 2 ** level
        for v in [0.3, 10.25, 50.75, 180.5, 250.5, 382.9]:
            j = [jj for jj in range(192 // f) if 2 ** (level + 1) * jj - 1 < v < 2 ** (level + 1) * (jj + 1) - 1]
            assert [k // f for k in np_bins(v)] == j


def test_maxpool3d_pools_bin_axis_of_4d_tensor():
    # a (1, n, H, W) tensor through nn.MaxPool3d(2) halves n, H and W (unbatched C, D, H, W semantics)
    t = torch.zeros(1, 8, 4, 4)
    t[0, 5, 3, 1] = 1.0
    p = torch.nn.MaxPool3d(2)(t)
    assert p.shape == (1, 4, 2, 2) and p[0, 2, 1, 0] == 1 and p.sum() == 1


def test_continuous_condition_maps():
    h, w = 64, 96
    sd = _edge_case_sd(h, w, 2)
    maps = R.continuous_condition_maps(torch.from_numpy(sd).view(1, 1, h, w).double())
    for level in range(1, 6):
        f = 2 ** level
        want = sd.reshape(h // f, f, w // f, f).max(axis=(1, 3))
        assert np.array_equal(maps[f][0, 0].numpy(), want)
    assert np.all(maps[32][0, 0].numpy()[0, 1] == 0)


# ----------------------------------------------------------------------------------------------------------
# CCVNorm variants (§8)
# ----------------------------------------------------------------------------------------------------------

def _cond_cells(Dc):
    """cond [1, Dc, 2, 2]: (0,0) invalid (-1), (0,1) multi-hot {0, 2}, (1,0) all-zero, (1,1) one-hot {Dc-1}."""
    c = torch.zeros(1, Dc, 2, 2, dtype=torch.float64)
    c[0, :, 0, 0] = -1
    c[0, 0, 0, 1] = 1
    c[0, 2, 0, 1] = 1
    c[0, Dc - 1, 1, 1] = 1
    return c


def _randomize(mod, seed):
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in mod.parameters():
            p.copy_(torch.rand(p.shape, generator=g, dtype=torch.float64) * 2 - 0.5)
        mod.running_mean.copy_(torch.rand(mod.C, generator=g, dtype=torch.float64) - 0.5)
        mod.running_var.copy_(torch.rand(mod.C, generator=g, dtype=torch.float64) + 0.5)


def test_categorical_invalid_reads_column_dc_minus_1():
    C, Dc = 3, 5
    n = R.CategoricalCCVNorm(C, Dc).double()
    _randomize(n, 3)
    x = torch.randn(1, C, Dc, 2, 2, dtype=torch.float64)
    y = n(x, _cond_cells(Dc))
    W, B = n.weight.detach()[0], n.bias.detach()[0]
    rm, rv = n.running_mean, n.running_var
    for c in range(C):
        for d in range(Dc):
            r = c * Dc + d
            xh = (x[0, c, d] - rm[c]) / torch.sqrt(rv[c] + 2e-5)
            exp = {
                (0, 0): xh[0, 0] * W[r, Dc - 1] + B[r, Dc - 1],                  # invalid: column Dc-1
                (0, 1): xh[0, 1] * (W[r, 0] + W[r, 2]) + (B[r, 0] + B[r, 2]),    # multi-hot: plain sum
                (1, 0): torch.tensor(0.0, dtype=torch.float64),                  # all-zero -> 0
                (1, 1): xh[1, 1] * W[r, Dc - 1] + B[r, Dc - 1],
            }
            for (yy, xx), e in exp.items():
                assert abs(y[0, c, d, yy, xx].item() - e.item()) < 1e-12, (c, d, yy, xx)
            wrong = xh[0, 0] * W[r, Dc] + B[r, Dc]                              # the "+1" column
            assert abs(y[0, c, d, 0, 0].item() - wrong.item()) > 1e-6
    # column Dc is never read
    with torch.no_grad():
        n.weight[0, :, Dc] = 1234.0
        n.bias[0, :, Dc] = -99.0
    assert torch.equal(n(x, _cond_cells(Dc)), y)


def test_hier_formulas():
    C, Dc = 2, 4
    n = R.CategoricalHierCCVNorm(C, Dc).double()
    _randomize(n, 4)
    x = torch.randn(1, C, Dc, 2, 2, dtype=torch.float64)
    y = n(x, _cond_cells(Dc))
    P = {k: v.detach() for k, v in n.named_parameters()}
    rm, rv = n.running_mean, n.running_var
    for c in range(C):
        for d in range(Dc):
            xh = (x[0, c, d] - rm[c]) / torch.sqrt(rv[c] + 2e-5)
            phig, psig = P["catcbn_weight_weight"][0, c, d], P["catcbn_weight_bias"][0, c, d]
            phih, psih = P["catcbn_bias_weight"][0, c, d], P["catcbn_bias_bias"][0, c, d]
            gt, ht = P["catcbn_weight"][0, c], P["catcbn_bias"][0, c]
            cases = {
                (0, 0): (P["invalid_weight"][0, c, d, 0], P["invalid_bias"][0, c, d, 0]),
                (0, 1): (phig * (gt[0] + gt[2]) + psig, phih * (ht[0] + ht[2]) + psih),
                (1, 0): (psig, psih),
                (1, 1): (phig * gt[Dc - 1] + psig, phih * ht[Dc - 1] + psih),
            }
            for (yy, xx), (gm, bt) in cases.items():
                e = xh[yy, xx] * gm + bt
                assert abs(y[0, c, d, yy, xx].item() - e.item()) < 1e-12, (c, d, yy, xx)


def test_invalid_mask_is_entry0():
    # a cell is invalid iff entry 0 equals -1 (§8.6); other entries are not consulted
    C, Dc = 2, 4
    n = R.CategoricalHierCCVNorm(C, Dc).double()
    _randomize(n, 5)
    cond = torch.zeros(1, Dc, 1, 2, dtype=torch.float64)
    cond[0, 0, 0, 0] = -1
    cond[0, 1:, 0, 1] = -1
    x = torch.randn(1, C, Dc, 1, 2, dtype=torch.float64)
    g, b = n.gamma_beta(cond)
    assert torch.equal(g[0, :, :, 0, 0], n.invalid_weight.detach()[0, :, :, 0])
    assert not torch.equal(g[0, :, :, 0, 1], n.invalid_weight.detach()[0, :, :, 0])


def test_continuous_invalid_gets_conv_bias_and_dead_params():
    C, Dc = 3, 4
    n = R.ContinuousCCVNorm(C, Dc).double()
    _randomize(n, 6)
    P = torch.tensor([[[[0.0, 17.5], [400.5, 0.0]]]], dtype=torch.float64)   # 0 = invalid cell
    x = torch.randn(1, C, Dc, 2, 2, dtype=torch.float64)
    y = n(x, P)
    gw = n.gamma_conv.weight.detach().view(C, Dc)
    gb = n.gamma_conv.bias.detach().view(C, Dc)
    bw = n.beta_conv.weight.detach().view(C, Dc)
    bb = n.beta_conv.bias.detach().view(C, Dc)
    for c in range(C):
        for d in range(Dc):
            xh = (x[0, c, d] - n.running_mean[c]) / torch.sqrt(n.running_var[c] + 2e-5)
            for yy in range(2):
                for xx in range(2):
                    p = P[0, 0, yy, xx]
                    e = xh[yy, xx] * (gw[c, d] * p + gb[c, d]) + (bw[c, d] * p + bb[c, d])
                    assert abs(y[0, c, d, yy, xx].item() - e.item()) < 1e-12
            # invalid (P = 0) cells: exactly the conv bias
            e0 = xh[0, 0] * gb[c, d] + bb[c, d]
            assert abs(y[0, c, d, 0, 0].item() - e0.item()) < 1e-12
    with torch.no_grad():
        n.weight.fill_(777.0)
        n.bias.fill_(-5.0)
    assert torch.equal(n(x, P), y)          # weight / bias are dead


# ----------------------------------------------------------------------------------------------------------
# convolutions, cost volume, soft-argmin (§4, §5, §6)
# ----------------------------------------------------------------------------------------------------------

def test_transposed_conv_output_is_exactly_2n():
    for n in range(1, 8):
        up = R.up(2, 3)
        y = up(torch.zeros(1, 2, n, n + 1, n + 2))
        assert tuple(y.shape[2:]) == (2 * n, 2 * n + 2, 2 * n + 4), (n, y.shape)
        dn = R.down(2, 3)
        y = dn(torch.zeros(1, 2, n, n + 1, n + 2))
        assert tuple(y.shape[2:]) == tuple(math.ceil(m / 2) for m in (n, n + 1, n + 2))


def test_transposed_conv_gather_formula():
    # §5.3: even z = 2t <- i = t (k = 1); odd z = 2t+1 <- i = t (k = 2) and i = t+1 (k = 0) if t+1 < n
    g = torch.Generator().manual_seed(7)
    cin, cout, dims = 2, 3, (3, 2, 4)
    up = R.up(cin, cout).double()
    with torch.no_grad():
        up.weight.copy_(torch.randn(up.weight.shape, generator=g, dtype=torch.float64))
        up.bias.copy_(torch.randn(up.bias.shape, generator=g, dtype=torch.float64))
    x = torch.randn(1, cin, *dims, generator=g, dtype=torch.float64)
    y = up(x)
    W, b = up.weight.detach(), up.bias.detach()

    def taps(z, n):
        t = z // 2
        if z % 2 == 0:
            return [(t, 1)]
        return [(t, 2)] + ([(t + 1, 0)] if t + 1 < n else [])

    ref = torch.zeros_like(y)
    for o in range(cout):
        for z in range(2 * dims[0]):
            for yy in range(2 * dims[1]):
                for xx in range(2 * dims[2]):
                    acc = b[o].item()
                    for iz, kz in taps(z, dims[0]):
                        for iy, ky in taps(yy, dims[1]):
                            for ix, kx in taps(xx, dims[2]):
                                acc += float((W[:, o, kz, ky, kx] * x[0, :, iz, iy, ix]).sum())
                    ref[0, o, z, yy, xx] = acc
    assert torch.allclose(y, ref, atol=1e-12)


def test_cost_volume_border_rule():
    g = torch.Generator().manual_seed(8)
    fl = torch.randn(1, 3, 2, 5, generator=g, dtype=torch.float64)
    fr = torch.randn(1, 3, 2, 5, generator=g, dtype=torch.float64)
    D = 7
    cv = R.build_cost_volume(fl, fr, D)
    assert cv.shape == (1, 6, D, 2, 5)
    for d in range(D):
        for x in range(5):
            assert torch.equal(cv[0, :3, d, :, x], fl[0, :, :, x])              # left at every x
            if x >= d:
                assert torch.equal(cv[0, 3:, d, :, x], fr[0, :, :, x - d])
            else:
                assert torch.all(cv[0, 3:, d, :, x] == 0)


def test_soft_argmin():
    g = torch.Generator().manual_seed(9)
    c = torch.randn(1, 1, 12, 2, 3, generator=g, dtype=torch.float64) * 3
    disp = R.soft_argmin(c)
    assert disp.shape == (1, 1, 2, 3)
    for yy in range(2):
        for xx in range(3):
            v = -c[0, 0, :, yy, xx].numpy()
            p = np.exp(v - v.max())
            p /= p.sum()
            assert abs(disp[0, 0, yy, xx].item() - float((p * np.arange(12)).sum())) < 1e-12


def test_basic_block_and_2d_extractor():
    torch.manual_seed(10)
    m = R.Feature2d(4, 3).double()
    for mod in m.modules():
        if isinstance(mod, torch.nn.BatchNorm2d):
            with torch.no_grad():
                mod.running_mean.uniform_(-0.2, 0.2)
                mod.running_var.uniform_(0.5, 1.5)
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.2, 0.2)
    x = torch.randn(1, 4, 9, 7, dtype=torch.float64)
    y = m(x)
    assert y.shape == (1, 3, 5, 4)                    # ceil(H/2) x ceil(W/2)

    def bn(t, b):
        return (t - b.running_mean.view(1, -1, 1, 1)) / torch.sqrt(b.running_var.view(1, -1, 1, 1) + 1e-5) \
            * b.weight.view(1, -1, 1, 1) + b.bias.view(1, -1, 1, 1)

    conv = torch.nn.functional.conv2d
    t = torch.relu(bn(conv(x, m.conv1[0].weight, m.conv1[0].bias, 2, 2), m.conv1[1]))
    for blk in m.block1:
        assert blk.conv1.bias is None and blk.conv2.bias is None
        u = torch.relu(bn(conv(t, blk.conv1.weight, None, 1, 1), blk.bn1))
        t = torch.relu(bn(conv(u, blk.conv2.weight, None, 1, 1), blk.bn2) + t)
    ref = conv(t, m.conv2.weight, m.conv2.bias, 1, 1)
    assert torch.allclose(y, ref, atol=1e-12)


def test_skip_adds_after_relu_and_layer_wiring():
    # recompute layers 19-37 by hand from the captured inputs and compare with the captured outputs
    m = small_model("categorical_hier", seed=11)
    inp = rand_inputs(32, 64, seed=11)
    cap = {}
    R.forward(m, *inp, capture=cap)
    L = m.layer3d
    relu = torch.relu
    cv = R.build_cost_volume(cap["feat_left"], cap["feat_right"], m.D)
    maps = R.categorical_condition_maps(inp[2].double(), m.maxdisp)
    seq = lambda layer, x: relu(layer[1](layer[0](x)))
    ccv = lambda layer, x, f: relu(layer.bn_layer(layer.conv3d(x), maps[f]))
    with torch.no_grad():
        exp = {
            "l19": seq(L.l19, cv), "l20": seq(L.l20, cap["l19"]), "l21": ccv(L.l21, cv, 4),
            "l24": ccv(L.l24, cap["l21"], 8), "l27": ccv(L.l27, cap["l24"], 16), "l30": ccv(L.l30, cap["l27"], 32),
            "l23": seq(L.l23, cap["l22"]), "l29": seq(L.l29, cap["l28"]), "l32": seq(L.l32, cap["l31"]),
            "l33": ccv(L.l33, cap["l32"], 16) + cap["l29"], "l34": ccv(L.l34, cap["l33"], 8) + cap["l26"],
            "l35": ccv(L.l35, cap["l34"], 4) + cap["l23"], "l36": seq(L.l36, cap["l35"]) + cap["l20"],
            "l37": L.l37(cap["l36"]),
        }
    for k, v in exp.items():
        assert torch.allclose(cap[k], v, atol=1e-12), k
    D, h, w = m.D, 16, 32
    assert cap["l19"].shape == (1, 4, D, h, w) and cap["l21"].shape == (1, 5, D // 2, h // 2, w // 2)
    assert cap["l30"].shape == (1, 6, D // 16, h // 16, w // 16)
    assert cap["l37"].shape == (1, 1, m.maxdisp, 32, 64)
    assert set(cap) == set(R.CAPTURE_NAMES)
    # skip sums may be negative-free but are NOT re-activated: l33 - l29 must equal ReLU(...) >= 0
    assert torch.all(cap["l33"] - cap["l29"] >= -1e-12)


# ----------------------------------------------------------------------------------------------------------
# padding rule (engine extension)
# ----------------------------------------------------------------------------------------------------------

def test_padding_identity_on_multiples_of_32():
    inp = rand_inputs(64, 96, seed=12)
    out = R.pad_inputs(*inp)
    for a, b in zip(inp, out):
        assert a is b
    m = small_model("categorical", seed=12)
    cap = {}
    disp = R.forward(m, *inp, capture=cap)
    assert disp.shape == (1, 1, 64, 96)
    # the same computation without any padding step
    with torch.no_grad():
        x = [t.double() for t in inp]
        fl = m.layer2d(torch.cat([x[0], x[2]], 1))
        fr = m.layer2d(torch.cat([x[1], x[3]], 1))
        d2 = m.layer3d(R.build_cost_volume(fl, fr, m.D), R.categorical_condition_maps(x[2], m.maxdisp))
    assert torch.equal(disp, d2)
    assert torch.equal(cap["feat_left"], fl)


def test_padding_rule_non_multiple():
    h, w = 50, 45
    inp = rand_inputs(h, w, seed=13)
    lr, rr, ls, rs = R.pad_inputs(*inp)
    assert lr.shape == (1, 3, 64, 64) and ls.shape == (1, 1, 64, 64)
    assert torch.equal(lr[..., :h, :w], inp[0]) and torch.equal(ls[..., :h, :w], inp[2])
    assert torch.equal(lr[0, :, h:, :w], inp[0][0, :, h - 1:h, :].expand(3, 64 - h, w))     # edge replication
    assert torch.equal(lr[0, :, :h, w:], inp[0][0, :, :, w - 1:w].expand(3, h, 64 - w))
    assert torch.all(lr[0, :, h:, w:] == inp[0][0, :, h - 1, w - 1].view(3, 1, 1))
    assert torch.all(ls[..., h:, :] == 0) and torch.all(ls[..., :, w:] == 0) and torch.all(rs[..., h:, :] == 0)
    for variant in ("categorical_hier", "continuous", "gcnet"):
        m = small_model(variant, seed=13)
        cap = {}
        disp = R.forward(m, *inp, capture=cap)
        assert disp.shape == (1, 1, h, w)
        full = R.forward(m, lr, rr, ls, rs)
        assert torch.equal(disp, full[..., :h, :w]), variant
        assert cap["l37"].shape[-2:] == (64, 64)
    # without padding the LiDAR model cannot run at this size (§1: maps floor, stride-2 convs ceil)
    m = small_model("categorical_hier", seed=13)
    x = [t.double() for t in inp]
    failed = False
    try:
        with torch.no_grad():
            fl = m.layer2d(torch.cat([x[0], x[2]], 1))
            fr = m.layer2d(torch.cat([x[1], x[3]], 1))
            m.layer3d(R.build_cost_volume(fl, fr, m.D), R.categorical_condition_maps(x[2], m.maxdisp))
    except (AssertionError, RuntimeError) as e:
        failed = "mismatch" in str(e)
    assert failed, "expected a condition-map size mismatch without padding"


# ----------------------------------------------------------------------------------------------------------
# checkpoint converter
# ----------------------------------------------------------------------------------------------------------

def test_convert_checkpoint():
    import convert_checkpoint as CC
    from safetensors.torch import load_file
    m = R.build_model("continuous", F=4, c1=4, c2=5, c3=6, maxdisp=64)
    sd = m.state_dict()
    with tempfile.TemporaryDirectory() as td:
        for name, obj in [("dp", {"model": OrderedDict(("module." + k, v) for k, v in sd.items()), "epoch": 3,
                                  "global_step": 10, "optim": {"state": {}, "param_groups": []}}),
                          ("bare", OrderedDict((k, v) for k, v in sd.items()))]:
            src, dst = os.path.join(td, name + ".ckpt"), os.path.join(td, name + ".safetensors")
            torch.save(obj, src)
            info = CC.convert(src, dst, quiet=True)
            assert info["variant"] == "continuous" and info["F"] == 4 and info["maxdisp"] == 64, info
            out = load_file(dst)
            assert set(out) == set(sd)
            for k, v in sd.items():
                assert out[k].dtype == v.dtype and torch.equal(out[k], v), k
            assert out["layer3d.l21.bn_layer.num_batches_tracked"].shape == ()
        bad = os.path.join(td, "bad.ckpt")
        torch.save({"state_dict": sd, "epoch": 1}, bad)
        try:
            CC.convert(bad, os.path.join(td, "x.safetensors"), quiet=True)
            raise AssertionError("expected ConvertError")
        except CC.ConvertError as e:
            assert "bad.ckpt" in str(e) and "'model'" in str(e), e
        bad2 = os.path.join(td, "bad2.ckpt")
        d = OrderedDict(sd)
        d["layer3d.l37.extra"] = 3
        torch.save({"model": d}, bad2)
        try:
            CC.convert(bad2, os.path.join(td, "y.safetensors"), quiet=True)
            raise AssertionError("expected ConvertError")
        except CC.ConvertError as e:
            assert "bad2.ckpt" in str(e) and "layer3d.l37.extra" in str(e) and "not a tensor" in str(e), e
        for v in ("gcnet", "categorical_hier", "categorical"):
            s = R.build_model(v, F=4, c1=4, c2=5, c3=6, maxdisp=64).state_dict()
            assert CC.detect_variant(s)["variant"] == v


# ----------------------------------------------------------------------------------------------------------
# committed fixtures reproduce (skipped when absent)
# ----------------------------------------------------------------------------------------------------------

def _check_fixture_edge_cases(inp, size):
    """The LiDAR edge cases promised in tests/fixtures/README.md are present (closed form, numpy)."""
    sd = inp["left_sd"][0, 0].numpy()
    h, w = sd.shape
    hp, wp = R.padded_size(h, w)
    sdp = np.zeros((hp, wp), np.float32)
    sdp[:h, :w] = sd
    v = sd[sd > 0]
    assert 0.05 <= (sd > 0).mean() <= 0.30
    assert np.any(v == 5.0) and np.any(v == 1.0) and np.any(v == 3.0) and np.any(v == 77.0)
    assert np.any(v == 383.0) and np.any(v == 400.5)
    assert np.any((v > 0) & (v < 191) & (v != np.round(v)))
    m4, m32 = np_closed_form(sdp, 2), np_closed_form(sdp, 5)
    ey, ex = (32, 96) if size == "64x128" else (0, 32)
    assert not np.any(sd[ey:ey + 32, ex:ex + 32] > 0) and np.all(m32[:, ey // 32, ex // 32] == -1)
    assert np.all(m32[:, 0, 0] == 0)                                   # binless 32x32 block
    assert np.all(m4[:, 10, 7] == 0) and np.any(sd[40:44, 28:32] > 0)  # binless 4x4 cell (40, 28)
    for y, x in [(40, 8), (40, 12), (44, 16), (44, 20)]:
        assert len(set(sd[y:y + 4, x:x + 4][sd[y:y + 4, x:x + 4] > 0].tolist())) >= 4
        assert m4[:, y // 4, x // 4].sum() >= 2                        # multi-hot


def test_committed_fixtures_reproduce():
    fix = ROOT / "tests" / "fixtures"
    if not (fix / "gcnet" / "weights.safetensors").exists():
        print("  (no fixtures, skipped)")
        return
    from safetensors import safe_open
    from safetensors.torch import load_file
    for variant in ("gcnet", "categorical", "continuous", "categorical_hier"):
        vdir = fix / variant
        wpath = str(vdir / "weights.safetensors")
        with safe_open(wpath, "pt") as f:
            meta = f.metadata()
        widths = {k: int(meta[k]) for k in ("F", "c1", "c2", "c3", "maxdisp")}
        m = R.build_model(variant, **widths)
        m.load_state_dict(load_file(wpath))
        m = m.double().eval()
        for size in ("64x128", "50x90"):
            inp = load_file(str(vdir / ("inputs_%s.safetensors" % size)))
            _check_fixture_edge_cases(inp, size)
            exp = load_file(str(vdir / ("expected_%s.safetensors" % size)))
            cap = {}
            disp = R.forward(m, inp["left_rgb"], inp["right_rgb"], inp["left_sd"], inp["right_sd"], cap)
            assert disp.shape == exp["disparity"].shape
            assert torch.allclose(disp.float(), exp["disparity"], rtol=1e-6, atol=1e-5), (variant, size)
            for name in R.CAPTURE_NAMES:
                assert exp[name + ".shape"].tolist() == list(cap[name].shape), (variant, size, name)
                val = cap[name].reshape(-1)[exp[name + ".idx"]].float()
                assert torch.allclose(val, exp[name + ".val"], rtol=1e-6, atol=1e-6), (variant, size, name)


# ----------------------------------------------------------------------------------------------------------

def _main():
    tests = [(k, v) for k, v in sorted(globals().items(), key=lambda kv: kv[1].__code__.co_firstlineno
                                        if callable(kv[1]) and hasattr(kv[1], "__code__") else 0)
             if k.startswith("test_") and callable(v)]
    failed = 0
    for name, fn in tests:
        try:
            fn()
            print("PASS %s" % name)
        except Exception:  # noqa: BLE001
            failed += 1
            print("FAIL %s" % name)
            traceback.print_exc()
    print("%d/%d passed" % (len(tests) - failed, len(tests)))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(_main())
