"""Checks: training cost volume == reference cost volume; factored l19 / l21 == 3D conv of it; small convs via oneDNN == PyTorch's; training forward (eval mode) == reference forward."""
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import factored as FC  # noqa: E402
import smallconv as SC  # noqa: E402
import trainable as T  # noqa: E402

R = T.R
torch.manual_seed(0)
fl, fr = torch.randn(1, 8, 4, 40), torch.randn(1, 8, 4, 40)
assert torch.equal(T.cost_volume(fl, fr, 48), R.build_cost_volume(fl, fr, 48))
# l19 / l21 from the 2D features (factored.py) == the 3D convolution of the reference volume, values and gradients,
# in float64: both strides, odd sizes, D above w, D = 1
for (C, co, h, w, D, s) in [(3, 5, 7, 11, 6, 1), (3, 5, 7, 11, 6, 2), (4, 6, 9, 13, 7, 1), (4, 6, 8, 12, 7, 2),
                            (2, 3, 5, 4, 9, 1), (2, 3, 5, 4, 9, 2), (8, 4, 16, 40, 48, 1), (5, 3, 6, 9, 1, 2)]:
    a = torch.randn(1, C, h, w, dtype=torch.float64, requires_grad=True)
    b = torch.randn(1, C, h, w, dtype=torch.float64, requires_grad=True)
    conv = torch.nn.Conv3d(2 * C, co, 3, s, 1).double()
    ref = conv(R.build_cost_volume(a, b, D))
    got = FC.conv_factored(conv, FC.Cost(a, b, D))
    assert got.shape == ref.shape and (got - ref).abs().max() < 1e-12, (C, co, h, w, D, s)
    g = torch.randn_like(ref)
    for x, y in zip(torch.autograd.grad((ref * g).sum(), [a, b, conv.weight, conv.bias]),
                    torch.autograd.grad((got * g).sum(), [a, b, conv.weight, conv.bias])):
        assert (x - y).abs().max() < 1e-10 * max(1.0, x.abs().max().item()), (C, co, h, w, D, s)
# small stride-1 convolutions through oneDNN (smallconv.py): the weight gradient in float64 exactly, the Function
# against PyTorch's own path in float32 (values and the three gradients)
for shape, co in [((1, 5, 3, 4, 7), 6), ((1, 32, 24, 16, 32), 32), ((1, 9, 7, 9, 5), 3)]:
    x = torch.randn(*shape, dtype=torch.float64)
    gy = torch.randn(1, co, *shape[2:], dtype=torch.float64)
    w = torch.randn(co, shape[1], 3, 3, 3, dtype=torch.float64)
    ref = torch.ops.aten.convolution_backward(gy, x, w, [co], [1] * 3, [1] * 3, [1] * 3, False, [0] * 3, 1,
                                              [False, True, False])[1]
    assert (SC.weight_grad(gy, x) - ref).abs().max() < 1e-12 * ref.abs().max(), shape
    conv = torch.nn.Conv3d(shape[1], co, 3, 1, 1).to(memory_format=torch.channels_last_3d)
    x = x.float().requires_grad_()
    want = SC.applies(conv, x)
    assert want == (shape[1] * shape[2] * shape[3] >= SC.MIN), shape
    got, ref = SC.conv(conv, x), conv._conv_forward(x, conv.weight, conv.bias)
    g = gy.float()
    for p, q in zip((got,) + torch.autograd.grad((got * g).sum(), [x, conv.weight, conv.bias]),
                    (ref,) + torch.autograd.grad((ref * g).sum(), [x, conv.weight, conv.bias])):
        assert (p - q).abs().max() < 1e-5 * q.abs().max(), shape
for variant in ("categorical_hier", "gcnet"):
    m = T.build(variant, dict(F=8, c1=8, c2=16, c3=16, maxdisp=192))
    for mod in m.modules():  # non-trivial running stats
        if hasattr(mod, "running_var") and mod.running_var is not None:
            mod.running_mean.uniform_(-0.1, 0.1)
            mod.running_var.uniform_(0.5, 2)
    m.eval()
    l, r = torch.rand(1, 3, 64, 128), torch.rand(1, 3, 64, 128)
    sd = (torch.rand(1, 1, 64, 128) < 0.05) * torch.rand(1, 1, 64, 128) * 150
    # float64: the training forward (factored l19 / l21) equals the reference; float32: both round, by about as much
    m.double()
    b = R.forward(m, l, r, sd, sd)
    with torch.no_grad():
        a = T.forward_train(m, l.double(), r.double(), sd.double(), sd.double())
    assert a.dtype == b.dtype == torch.float64
    print(variant, "float64 max |diff| %.2e" % (a - b).abs().max().item())
    assert (a - b).abs().max() < 1e-9
    m.float()
    with torch.no_grad():
        a32 = T.forward_train(m, l, r, sd, sd)
    e_train, e_ref = ((x.double() - b).abs().max().item() for x in (a32, R.forward(m, l, r, sd, sd)))
    print(variant, "float32 against float64: training forward %.2e, reference %.2e" % (e_train, e_ref))
    assert e_train < 1e-2 and e_train < 1.5 * e_ref + 1e-5

# LiDAR-free areas: the same frame otherwise, a subset of its points, removed from both views consistently
from synth import area_holes, make_frame  # noqa: E402

for seed in (900_000_003, 500_017):
    a, b = make_frame(seed, 128, 256), make_frame(seed, 128, 256, holes_p=1.0)
    for k in ("left", "right", "disp", "disp_noc"):
        assert np.array_equal(a[k], b[k]), k
    holes = area_holes(seed, 128, 256, 1.0)
    # left view: exactly the points outside the holes (all points of one left pixel share its fate)
    assert not (b["lidar_left"][holes] > 0).any() and np.array_equal(b["lidar_left"][~holes], a["lidar_left"][~holes])
    # right view: a subset of the same scan, so fewer points
    assert 0 < (b["lidar_right"] > 0).sum() < (a["lidar_right"] > 0).sum()

# thin structures: without them a frame is unchanged; with them, extra layers only, so a pixel can only come nearer,
# and the image changes only where the visible surface does
from synth import thin_layers  # noqa: E402

for seed in (900_001_002, 500_033):
    a, b = make_frame(seed, 128, 256), make_frame(seed, 128, 256, thin_p=0.0)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    c = make_frame(seed, 128, 256, thin_p=1.0)
    assert (c["disp"] >= a["disp"]).all()
    same = c["disp"] == a["disp"]
    assert (~same).any() and np.array_equal(c["left"][same], a["left"][same])
assert thin_layers(7, 128, 256, (-40.0, 0.0, 1.0), 0.0) == []

# gloss and glass: off leaves a frame unchanged; on, panes are cut out of surfaces, so a pixel can only get
# further (what is behind shows through), some pixels look different; a pane only glazes what is behind it; a
# pure mirror's image moves between the views with its virtual plane, not the surface.
# Blown-out highlights: the same scene, ground truth and LiDAR, only the images brighter (more white pixels).
import synth  # noqa: E402
from synth import overexpose, specular_layers  # noqa: E402

for seed in (900_002_005, 500_041):
    a, b = make_frame(seed, 128, 256, thin_p=0.5), make_frame(seed, 128, 256, thin_p=0.5, spec_p=0.0, expose_p=0.0)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    c = make_frame(seed, 128, 256, thin_p=0.5, spec_p=1.0)
    assert (c["disp"] <= a["disp"] + 1e-6).all()
    assert (np.abs(c["left"] - a["left"]).max(2) > 3).mean() > 0.02, "no visible glass or gloss"
    e = make_frame(seed, 128, 256, thin_p=0.5, expose_p=1.0)
    for k in ("disp", "disp_noc", "lidar_left", "lidar_right"):
        assert np.array_equal(a[k], e[k]), k
    assert (e["left"].min(2) >= 250).sum() > (a["left"].min(2) >= 250).sum()
# look-alike surfaces: off leaves a frame unchanged; on, the same scene, ground truth and LiDAR, other textures; in
# an aligned frame the left view runs on across the edges between two layers cut from the shared texture
from synth import camouflage  # noqa: E402

for seed in (900_002_005, 500_041, 500_044):
    a = make_frame(seed, 128, 256, thin_p=0.5, spec_p=0.5, expose_p=0.5)
    b = make_frame(seed, 128, 256, thin_p=0.5, spec_p=0.5, expose_p=0.5, camo_p=0.0)
    c = make_frame(seed, 128, 256, thin_p=0.5, spec_p=0.5, expose_p=0.5, camo_p=1.0)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    for k in ("disp", "disp_noc", "lidar_left", "lidar_right"):
        assert np.array_equal(a[k], c[k]), k
    assert (np.abs(c["left"] - a["left"]).max(2) > 3).mean() > 0.1, "textures unchanged"
assert camouflage(7, 128, 256, [], 0.0) is False
# the optics' blur: off unchanged; on, the same ground truth and LiDAR, both views smoother (less high-frequency
# energy), the mean brightness kept; the blur itself: a constant image stays constant, and an impulse spreads
# into a normalised Gaussian
from synth import _gauss_blur, soften  # noqa: E402

for seed in (900_002_005, 500_041, 500_044):
    a = make_frame(seed, 128, 256, thin_p=0.5)
    assert all(np.array_equal(a[k], v) for k, v in make_frame(seed, 128, 256, thin_p=0.5, blur_p=0.0).items())
    c = make_frame(seed, 128, 256, thin_p=0.5, blur_p=1.0)
    for k in ("disp", "disp_noc", "lidar_left", "lidar_right"):
        assert np.array_equal(a[k], c[k]), k
    for v in ("left", "right"):
        hf = lambda im: np.abs(np.diff(im, axis=1)).mean()  # noqa: E731
        assert hf(c[v]) < 0.9 * hf(a[v]), (seed, v)  # measured 0.73-0.84 (the sensor noise comes after the blur)
        assert abs(c[v].mean() - a[v].mean()) < 2.0
assert np.allclose(_gauss_blur(np.full((9, 11, 3), 7.0, np.float32), 0.8), 7.0)
# close-range scenes: off unchanged; on, nothing far (every pixel at least the wall's 6 px), LiDAR in the top
# rows as in the rest of the frame (street scenes have none above the horizon), most of its points on the ground
# truth (the parallax puts 5-30% of them on the far side of a depth edge), and at 50% about half of the frames
# are close ones
for seed in (900_003_001, 500_051, 500_052):
    a = make_frame(seed, 128, 256, thin_p=0.5)
    assert all(np.array_equal(a[k], v) for k, v in make_frame(seed, 128, 256, thin_p=0.5, close_p=0.0).items())
    c = make_frame(seed, 128, 256, holes_p=0.0, thin_p=0.5, close_p=1.0)
    assert c["disp"].min() >= 5.9 and not np.array_equal(a["disp"], c["disp"]), seed
    top, rest = (c["lidar_left"][:24] > 0).mean(), (c["lidar_left"][24:] > 0).mean()
    assert top > 0.4 * rest and rest > 0.01, (seed, top, rest)
    m = c["lidar_left"] > 0
    assert np.median(np.abs(c["lidar_left"][m] - c["disp"][m])) < 1.0, seed
n_close = sum(make_frame(s, 64, 128, close_p=0.5)["disp"].min() >= 5.9 for s in range(20))
assert 4 <= n_close <= 16, n_close
imp = np.zeros((21, 21, 1), np.float32)
imp[10, 10] = 1
g_ = _gauss_blur(imp, 1.0)[..., 0]
assert abs(g_.sum() - 1) < 1e-5 and g_[10, 10] == g_.max() and abs(g_[10, 11] / g_[10, 10] - np.exp(-0.5)) < 1e-4
l_, r_ = np.ones((4, 4, 3), np.float32), np.ones((4, 4, 3), np.float32)
assert soften(7, l_, r_, 0.0) == (l_, r_)
H_, W_ = 64, 128
X_, Y_ = synth._canvas_coords(H_, W_)
same_, moved_ = 0, 0
for seed in range(60):
    back = synth.Layer(10.0, 0.0, 0.0, np.ones_like(X_, bool), np.random.default_rng(1), 1.0)
    box = synth.Layer(40.0, 0.0, 0.0, (X_ >= 30) & (X_ <= 90) & (Y_ >= 10) & (Y_ <= 50), np.random.default_rng(2), 1.0)
    t0 = (back.tex.copy(), box.tex.copy())
    assert camouflage(seed, H_, W_, [back, box], 1.0) is True
    assert back.tex.shape == t0[0].shape and box.tex.shape == t0[1].shape
    if np.array_equal(back.tex, t0[0]) or np.array_equal(box.tex, t0[1]):
        continue  # not both taken from the shared texture
    # the canvas cells both textures cover: equal where both sit at their own place (the left view then runs on
    # across the box's edge), different otherwise
    h, w = box.tex.shape[:2]
    over = back.tex[box.oy - back.oy:box.oy - back.oy + h, box.ox - back.ox:box.ox - back.ox + w]
    if np.array_equal(over, box.tex):
        same_ += 1
    else:
        assert np.abs(over - box.tex).mean() > 1
        moved_ += 1
assert same_ >= 3 and moved_ >= 3, (same_, moved_)
print("camouflage: %d frames aligned, %d not (of 60)" % (same_, moved_))
assert specular_layers(7, 128, 256, [], None, 0.0) == ([], [])
assert overexpose(7, [], None, 0.0) is None
rng_ = np.random.default_rng(3)  # on the 64x128 canvas (H_, W_, X_, Y_) of the camouflage check above
wall = synth.Layer(40.0, 0.0, 0.0, (X_ >= 20) & (X_ <= 110) & (Y_ >= 5) & (Y_ <= 60), rng_, 1.0)
wall.refl = synth._reflection(rng_, wall, wall.mask, X_, Y_, 1.0)
wall.refl.b = wall.refl.c = 0.0
wall.refl.a = 7.0  # exactly 7 px, so that both views sample the reflection at whole texel offsets
views = {}
for view in ("left", "right"):
    _, idx_, xl_, yl_ = synth._render([wall], H_, W_, view)
    views[view] = (synth._shade([wall], idx_, xl_, yl_, view), idx_)
(lv, li), (rv, ri) = views["left"], views["right"]
# right pixel u shows the reflection's point x = u + 7, which the left view shows at x
both = (li[:, 7:] == 0) & (ri[:, :-7] == 0)
assert both.sum() > 1000 and np.abs(lv[:, 7:][both] - rv[:, :-7][both]).max() < 1e-3
# a pane over part of a far wall: glazes exactly where it is in front; a nearer pole in front of it is not glazed
far = synth.Layer(10.0, 0.0, 0.0, np.ones_like(X_, bool), rng_, 1.0)
pole = synth.Layer(60.0, 0.0, 0.0, (X_ >= 60) & (X_ <= 64), rng_, 1.0)
pane = synth.Layer(30.0, 0.0, 0.0, (X_ >= 40) & (X_ <= 90) & (Y_ >= 10) & (Y_ <= 40), rng_, 0.5)
pane.refl = synth._reflection(rng_, pane, pane.mask, X_, Y_, 0.5)
pane.refl.tint = 0.5
dv, iv, xv, yv = synth._render([far, pole], H_, W_, "left")
img_ = synth._shade([far, pole], iv, xv, yv, "left")
before = img_.copy()
glazed = synth._glaze(img_, [pane], dv, "left")
_, ip_, _, _ = synth._render([pane], H_, W_, "left")
assert np.array_equal(glazed, (ip_ >= 0) & (iv == 0)) and glazed.sum() > 500
assert np.array_equal(img_[~glazed], before[~glazed]) and (np.abs(img_ - before).max(2)[glazed] > 0).mean() > 0.9

# a resumed run keeps its schedule: the same flags resume, another --lr-drop stops unless --new-schedule
from train import check_schedule, get_args, schedule_of  # noqa: E402

flags = ["--run", "x", "--lr-drop", "22000:1e-4", "--crop-from", "24000:128x256", "--thin-from", "26200:0.5"]
st = {"global_step": 30000, "schedule": schedule_of(get_args(flags))}
check_schedule("x.ckpt", st, get_args(flags))
check_schedule("x.ckpt", {"global_step": 30000}, get_args(flags[:2]))  # checkpoints from before the guard
for other in (flags[:2], flags + ["--lr-drop", "30500:3e-5"], flags + ["--holes-p", "0.3"],
              flags + ["--spec-from", "33600:0.5"], flags + ["--expose-from", "33600:0.5"],
              flags + ["--camo-from", "40600:0.3"], flags + ["--blur-from", "40600:0.3"],
              flags + ["--close-from", "59562:0.25"]):
    try:
        check_schedule("x.ckpt", st, get_args(other))
        raise AssertionError("resumed with another schedule: %s" % other)
    except SystemExit as e:
        assert "x.ckpt" in str(e) and "step 30000" in str(e), e
check_schedule("x.ckpt", st, get_args(flags[:2] + ["--new-schedule"]))
more = flags + ["--spec-from", "33600:0.5", "--expose-from", "33600:0.5"]
check_schedule("x.ckpt", {"global_step": 34000, "schedule": schedule_of(get_args(more))}, get_args(more))
# regression_modes.regressions: a two-peak distribution over 20 levels (mass 0.6 at level 4, 0.4 at level 15, the
# rest tiny): the soft-argmin lands between the peaks, the argmax on the larger one, a window of +-2 around it
# holds only that peak's levels (its own weighted mean), a window of +-20 is the soft-argmin again
from regression_modes import regressions  # noqa: E402

pr = np.full((20, 3, 2), 1e-6)
pr[3:6, :, :] = np.array([0.1, 0.4, 0.1])[:, None, None]
pr[14:17, :, :] = np.array([0.1, 0.2, 0.1])[:, None, None]
pr /= pr.sum(0)
out = regressions(torch.from_numpy(-np.log(pr))[None, None], [2, 20])
lv = np.arange(20.0)[:, None, None]
assert np.allclose(out["soft-argmin"], (pr * lv).sum(0), atol=1e-5)
assert 7.0 < out["soft-argmin"][0, 0] < 11.0 and np.all(out["argmax"] == 4.0)
win = (pr * (np.abs(lv - 4) <= 2)).sum(0)
assert np.allclose(out["window +-2"], (pr * lv * (np.abs(lv - 4) <= 2)).sum(0) / win, atol=1e-5)
assert np.abs(out["window +-2"] - 4.0).max() < 0.01 and np.allclose(out["window +-20"], out["soft-argmin"], atol=1e-5)
# the weight average resumed from a checkpoint (loaded to the CPU) lives on the model's device, so that a run
# resumed on CUDA can update it ("meta" stands in for a device other than the CPU here)
from train import Ema  # noqa: E402

lin = torch.nn.Linear(3, 2)
cpu_avg = {k: v.detach().clone() + 1 for k, v in lin.state_dict().items()}
em = Ema(lin.to("meta"), 0.9, cpu_avg)
assert all(v.device.type == "meta" for v in em.state.values()) and set(em.state) == set(cpu_avg)
lin2 = torch.nn.Linear(3, 2)
em2 = Ema(lin2, 0.5, {k: v.detach().clone() + 1 for k, v in lin2.state_dict().items()})
em2.update(lin2)
assert all(torch.allclose(em2.state[k], v + 0.5) for k, v in lin2.state_dict().items())
print("selftest ok")
