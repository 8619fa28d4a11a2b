"""Synthetic stereo + LiDAR generator for training CCVNorm / GC-Net (numpy only, deterministic per seed).

Scene model (all in left-camera pixel coordinates, KITTI-like pixel scale: disparity d = b*f/z, b*f ~ 389 px*m):
  * every layer is a planar surface d(x, y) = a + b*x + c*y with a shape mask and its own texture, so both views
    (and the LiDAR's own view) can be rendered *exactly* by inverting the plane per pixel and z-buffering
    (larger disparity = nearer wins): correct occlusions, no forward-warping holes;
  * layers: a far background (d in [1, 4]), a ground plane ramping from the horizon to ~60-115 px at the bottom
    row, optional slanted side walls, and 6-18 objects (boxes, ellipses, poles, polygons), mostly standing on the
    ground, with a KITTI-like disparity distribution (log-uniform 3..120 px, plus 20% near objects 100..190 px);
  * textures: value noise at several scales, stripes, blobs, checkers, colour mixing, some weakly textured
    layers (road, sky-like background) so LiDAR matters;
  * photometric differences between the views: per-view gain (per channel), bias, gamma, sensor noise;
  * LiDAR: a Velodyne-like sensor mounted ~0.06 m right of and ~0.08 m above the left camera, rendered as its own
    view (so it sees points hidden to the camera at foreground edges: the LiDAR-camera parallax), 64 beams with
    uneven elevation spacing mapped to sensor rows, azimuth step of a few px, ~4% density in the camera image,
    range noise (disparity noise grows with d^2), random and per-surface dropouts, no returns from the far
    background, 0.3% outliers, optionally LiDAR-free areas (area_holes: tiles, bands of rows,
    rectangles); each point is projected into the left view (rounded, nearest kept) and, shifted by its
    disparity, into the right view;
  * optionally perforated and thin structures (thin_layers: fences, rails on legs, lattices, foliage with gaps)
    that the background shows through;
  * optionally gloss and glass (specular_layers): glossy surfaces whose texture mixes in a reflection that moves
    between the views with the disparity of a virtual plane behind the surface, not the surface's (the ground
    truth stays the surface), and window panes cut out of surfaces: what is behind shows through, darkened,
    under such a reflection, and is the ground truth (as it is for a LiDAR, which mostly passes clear glass);
  * optionally blown-out highlights (overexpose): sky and some surfaces clip at white, textureless in both views;
  * optionally camouflage: many layers cut from one shared texture, so that depth edges need not be texture
    edges (in half of those frames the texture runs on across them in the left view);
  * optionally the optics' blur (soften): both views Gaussian-blurred by 0.4-1.2 px, so that depth edges are
    no longer hard one-pixel steps;
  * optionally a close-range scene instead of a street scene (_make_close_scene): a back wall at 6-50 px, a
    floor, objects anywhere in the frame, nothing far, and LiDAR beams evenly spaced over the whole frame.
Ground truth: dense left disparity (all pixels), plus a non-occluded version (0 where the left pixel is occluded
in, or out of, the right view).

    from synth import make_frame
    fr = make_frame(seed, H=256, W=512)   # dict of float32 arrays: left, right [H,W,3] in 0..255,
                                          # disp [H,W], disp_noc [H,W], lidar_left [H,W], lidar_right [H,W] (0=none)
"""

from __future__ import annotations

import numpy as np

BF = 389.63          # 0.54 m * 721.5377 px (the repo's KITTI convention)
ALPHA = 0.06 / 0.54  # LiDAR offset to the right of the left camera, in units of the baseline
BETA = 0.08 / 0.54   # LiDAR offset above the left camera, in units of the baseline
MX0, MX1, MY = 48, 224, 48   # canvas margins (left, right, top/bottom) around the image


# --------------------------------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------------------------------

def _bilinear(img, xs, ys):
    """Sample img [h, w, ...] at float coords (clamped)."""
    h, w = img.shape[:2]
    xs = np.clip(xs, 0, w - 1.001)
    ys = np.clip(ys, 0, h - 1.001)
    x0 = np.floor(xs).astype(np.int32)
    y0 = np.floor(ys).astype(np.int32)
    fx = (xs - x0)
    fy = (ys - y0)
    if img.ndim == 3:
        fx = fx[..., None]
        fy = fy[..., None]
    a = img[y0, x0]
    b = img[y0, x0 + 1]
    c = img[y0 + 1, x0]
    d = img[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _noise(rng, h, w, cell):
    """Value noise: random grid with spacing `cell` px, bilinearly upsampled to h x w, ~N(0,1)."""
    gh, gw = int(h / cell) + 3, int(w / cell) + 3
    g = rng.standard_normal((gh, gw)).astype(np.float32)
    ys = np.arange(h, dtype=np.float32)[:, None] / cell + rng.uniform(0, 1)
    xs = np.arange(w, dtype=np.float32)[None, :] / cell + rng.uniform(0, 1)
    return _bilinear(g, np.broadcast_to(xs, (h, w)), np.broadcast_to(ys, (h, w)))


PHOTO_P = 0.5        # probability that a layer's texture is a real photograph (textures/photos.npz)
_PHOTOS = None


def _photos():
    global _PHOTOS
    if _PHOTOS is None:
        import os
        z = np.load(os.path.join(os.path.dirname(os.path.abspath(__file__)), "textures", "photos.npz"))
        _PHOTOS = [z[k].astype(np.float32) for k in sorted(z.files)]
    return _PHOTOS


def _reflect(i, n):
    """Mirror-repeat integer indices into 0..n-1."""
    i = np.mod(i, 2 * n)
    return np.where(i >= n, 2 * n - 1 - i, i)


def _photo_texture(rng, h, w, weak=False):
    """A real photograph (random image, 90-degree rotation, flip, scale 0.35-2.5 source px per output px,
    mirror-tiled), colour-jittered; weak layers get a low-contrast version. [h, w, 3] in ~0..255."""
    ph = _photos()
    p = np.rot90(ph[rng.integers(len(ph))], int(rng.integers(4)))
    if rng.uniform() < 0.5:
        p = p[:, ::-1]
    ph_, pw_ = p.shape[:2]
    sc = float(np.exp(rng.uniform(np.log(0.35), np.log(2.5))))
    ys = np.arange(h, dtype=np.float32) * sc + rng.uniform(0, ph_)
    xs = np.arange(w, dtype=np.float32) * sc + rng.uniform(0, pw_)
    y0, x0 = np.floor(ys).astype(np.int64), np.floor(xs).astype(np.int64)
    fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    ya, yb = _reflect(y0, ph_), _reflect(y0 + 1, ph_)
    xa, xb = _reflect(x0, pw_), _reflect(x0 + 1, pw_)
    img = ((p[ya][:, xa] * (1 - fx) + p[ya][:, xb] * fx) * (1 - fy)
           + (p[yb][:, xa] * (1 - fx) + p[yb][:, xb] * fx) * fy)
    # colour: a random matrix near identity (hue / saturation change), gain, offset
    m = np.eye(3) * rng.uniform(0.5, 1.0) + rng.uniform(0.0, 0.5) / 3 + rng.normal(0, 0.08, (3, 3))
    img = img @ m.T.astype(np.float32)
    mean = img.reshape(-1, 3).mean(0)
    contrast = rng.uniform(0.1, 0.35) if weak else rng.uniform(0.6, 1.4)
    img = mean + (img - mean) * contrast + rng.uniform(-40, 40)
    img *= (1 + 0.15 * _noise(rng, h, w, 60))[..., None]
    return np.clip(img, 0, 255).astype(np.float32)


def _texture(rng, h, w, weak=False):
    """Random RGB texture [h, w, 3] in ~0..255: a real photograph with probability PHOTO_P, else procedural."""
    if rng.uniform() < PHOTO_P:
        return _photo_texture(rng, h, w, weak)
    t = np.zeros((h, w), np.float32)
    kind = rng.integers(0, 5)
    # multi-scale noise with a random spectrum slope
    slope = rng.uniform(0.3, 1.2)
    for cell in (1.5, 3, 6, 12, 24, 48):
        t += _noise(rng, h, w, cell) * (cell ** slope) / 48 ** slope * rng.uniform(0.5, 1.5)
    t /= t.std() + 1e-6
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == 1:      # stripes
        th = rng.uniform(0, np.pi)
        period = rng.uniform(3, 30)
        t = 0.6 * t + 1.2 * np.sin((xx * np.cos(th) + yy * np.sin(th)) * 2 * np.pi / period)
    elif kind == 2:    # blobs
        n = int(h * w / rng.uniform(150, 1500))
        bx, by = rng.uniform(0, w, n), rng.uniform(0, h, n)
        br = rng.uniform(1.0, 6.0, n)
        bv = rng.choice([-1.0, 1.0], n) * rng.uniform(1, 2.5, n)
        blob = np.zeros((h, w), np.float32)
        for i in range(n):
            r = br[i]
            x0, x1 = int(max(0, bx[i] - 3 * r)), int(min(w, bx[i] + 3 * r + 1))
            y0, y1 = int(max(0, by[i] - 3 * r)), int(min(h, by[i] + 3 * r + 1))
            if x1 <= x0 or y1 <= y0:
                continue
            sub = ((xx[y0:y1, x0:x1] - bx[i]) ** 2 + (yy[y0:y1, x0:x1] - by[i]) ** 2) / (r * r)
            blob[y0:y1, x0:x1] += bv[i] * np.exp(-sub)
        t = 0.4 * t + blob
    elif kind == 3:    # checker / bricks
        sx, sy = rng.uniform(4, 24), rng.uniform(4, 24)
        t = 0.5 * t + 1.0 * np.sign(np.sin(xx * np.pi / sx) * np.sin(yy * np.pi / sy))
    t /= t.std() + 1e-6
    amp = rng.uniform(4, 12) if weak else rng.uniform(15, 60)
    c1 = rng.uniform(20, 235, 3)
    c2 = np.clip(c1 + rng.normal(0, 40, 3), 0, 255)
    m = np.clip(0.5 + 0.5 * _noise(rng, h, w, rng.uniform(20, 80)), 0, 1)[..., None]
    base = c1 * (1 - m) + c2 * m
    img = base + amp * t[..., None] * rng.uniform(0.7, 1.3, 3)
    # smooth shading gradient
    img *= (1 + 0.15 * _noise(rng, h, w, 60))[..., None]
    return np.clip(img, 0, 255).astype(np.float32)


class Layer:
    __slots__ = ("a", "b", "c", "mask", "tex", "lidar_keep", "ox", "oy", "refl")

    def __init__(self, a, b, c, mask, rng, lidar_keep, weak=False):
        """tex: texture generated over the mask's bounding box only (offset ox, oy in canvas cells)."""
        self.a, self.b, self.c = float(a), float(b), float(c)
        self.mask, self.lidar_keep = mask, float(lidar_keep)
        ys, xs = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
        y0, y1 = max(0, ys[0] - 2), min(mask.shape[0], ys[-1] + 3)
        x0, x1 = max(0, xs[0] - 2), min(mask.shape[1], xs[-1] + 3)
        self.ox, self.oy = x0, y0
        self.tex = _texture(rng, y1 - y0, x1 - x0, weak=weak)
        self.refl = None  # a Reflection (specular_layers) mixed into the texture, or None

    def disp(self, x, y):
        return self.a + self.b * x + self.c * y


def _canvas_coords(H, W):
    ch, cw = H + 2 * MY, W + MX0 + MX1
    yy, xx = np.mgrid[0:ch, 0:cw].astype(np.float32)
    return xx - MX0, yy - MY  # image coordinates of every canvas cell


def _mask_lookup(mask, x, y):
    ch, cw = mask.shape
    xi = np.clip(np.rint(x + MX0).astype(np.int32), 0, cw - 1)
    yi = np.clip(np.rint(y + MY).astype(np.int32), 0, ch - 1)
    inside = (x + MX0 >= -0.5) & (x + MX0 <= cw - 0.5) & (y + MY >= -0.5) & (y + MY <= ch - 0.5)
    return mask[yi, xi] & inside


# --------------------------------------------------------------------------------------------------------------
# scene
# --------------------------------------------------------------------------------------------------------------

def _place(rng, H, W, ground, d0, w_m, h_m, wclip, hmin, p_ground, y_float):
    """Size and position in the image of a w_m x h_m metre object at disparity d0: near ones (d0 > 60) shrunk
    so that they do not fill the frame (parts of things seen close up), the size clipped to wclip (min, max px)
    and at least hmin px high (at most 0.8 H); with probability p_ground it stands on the ground plane `ground`
    (a, b, c) where its disparity equals d0, else it floats with its foot between y_float * H and below the
    image. Returns (x centre, y foot, width, height) in px."""
    ga, gb, gc = ground
    ppm = d0 / 0.54  # px per metre at this disparity
    if d0 > 60:
        w_m, h_m = w_m * 60 / d0, h_m * 60 / d0 * rng.uniform(1, 2)
    wpx = float(np.clip(w_m * ppm, *wclip))
    hpx = float(np.clip(h_m * ppm, hmin, 0.8 * H))
    y_foot = (d0 - ga - gb * W / 2) / gc
    if rng.uniform() < p_ground and -0.2 * H < y_foot < H + 0.5 * hpx:
        yb = y_foot + rng.uniform(-2, 2)
    else:
        yb = rng.uniform(y_float * H, H + 0.3 * hpx)
    xc = rng.uniform(-0.1 * W, 1.1 * W + 0.5 * d0)
    return xc, yb, wpx, hpx


def _slant(rng, d0, xc, yb, sb, bmax, sc):
    """Plane coefficients (a, b, c) through disparity d0 at (xc, yb): mostly fronto-parallel (x slope ~N(0, sb)),
    with probability 0.3 yawed (slope uniform in +-bmax), tilted ~N(0, sc) in y."""
    b = rng.normal(0, sb) if rng.uniform() < 0.7 else rng.uniform(-bmax, bmax)
    c = rng.normal(0, sc)
    return d0 - b * xc - c * yb, b, c


def _convex_polygon(rng, X, Y, xc, yc, wpx, hpx):
    """The canvas mask of a random convex polygon of 3-7 corners inside the wpx x hpx ellipse around (xc, yc)."""
    n = rng.integers(3, 8)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(0.5, 1.0, n)
    px, py = xc + np.cos(ang) * rad * wpx / 2, yc + np.sin(ang) * rad * hpx / 2
    mask = np.ones(X.shape, bool)
    for i in range(n):  # the intersection of half-planes (angles sorted => CCW)
        ax, ay, bx, by = px[i], py[i], px[(i + 1) % n], py[(i + 1) % n]
        mask &= ((bx - ax) * (Y - ay) - (by - ay) * (X - ax)) >= 0
    return mask


def _make_scene(rng, H, W):
    X, Y = _canvas_coords(H, W)
    ch, cw = X.shape
    layers = []
    full = np.ones((ch, cw), bool)

    # horizon row and ground ramp (d at the bottom image row ~ 60..115 px)
    yh = rng.uniform(0.12, 0.35) * H
    d_bottom = rng.uniform(60, 115)
    gc = d_bottom / (H - 1 - yh)
    gb = rng.uniform(-0.02, 0.02)
    ga = -gc * yh - gb * W / 2

    # far background (sky / far buildings): d in [1, 4], almost no LiDAR returns
    layers.append(Layer(rng.uniform(1, 4), rng.uniform(-0.002, 0.002), 0.0, full, rng, 0.0,
                        weak=rng.uniform() < 0.5))
    # a far structure band near the horizon (buildings/trees), d 3..15
    if rng.uniform() < 0.7:
        dfar = rng.uniform(3, 15)
        top = yh - rng.uniform(10, 0.5 * H)
        prof = top + 15 * _noise(rng, 1, cw, rng.uniform(8, 60))[0]
        mask = Y >= prof[None, :]
        if mask.any():
            layers.append(Layer(dfar, rng.uniform(-0.01, 0.01), 0.0, mask, rng, 0.9))
    # ground
    gmask = (ga + gb * X + gc * Y) > 0.5
    layers.append(Layer(ga, gb, gc, gmask, rng, 0.97, weak=rng.uniform() < 0.6))

    # slanted side walls (d grows towards the image border)
    for side in (0, 1):
        if rng.uniform() < 0.35:
            d_in = rng.uniform(4, 30)
            slope = rng.uniform(0.05, 0.35)
            x_in = rng.uniform(0.15, 0.4) * W if side == 0 else rng.uniform(0.6, 0.85) * W
            b = -slope if side == 0 else slope
            a = d_in - b * x_in
            d_here = a + b * X
            mask = (X <= x_in) if side == 0 else (X >= x_in)
            top = yh - d_here * rng.uniform(0.5, 2.0)
            mask &= (Y >= top) & (d_here > 1) & (d_here < 190)
            if mask.any():
                layers.append(Layer(a, b, 0.0, mask, rng, rng.uniform(0.6, 1.0)))

    # objects
    n_obj = rng.integers(6, 19)
    for _ in range(n_obj):
        if rng.uniform() < 0.2:
            d0 = rng.uniform(100, 190)
        else:
            d0 = float(np.exp(rng.uniform(np.log(3), np.log(120))))
        kind = rng.choice(["box", "box", "ellipse", "pole", "poly"])
        if kind == "pole":
            w_m, h_m = rng.uniform(0.1, 0.5), rng.uniform(1.5, 5)
        elif kind == "box":
            w_m, h_m = rng.uniform(0.6, 5), rng.uniform(0.5, 3)
        else:
            w_m, h_m = rng.uniform(0.5, 3), rng.uniform(0.5, 2.5)
        xc, yb, wpx, hpx = _place(rng, H, W, (ga, gb, gc), d0, w_m, h_m, (4, 0.5 * W), 4, 0.8, 0.3)
        x0, x1, y0, y1 = xc - wpx / 2, xc + wpx / 2, yb - hpx, yb
        if kind == "ellipse":
            mask = ((X - xc) / (wpx / 2)) ** 2 + ((Y - (y0 + y1) / 2) / (hpx / 2)) ** 2 <= 1
        elif kind == "poly":
            mask = _convex_polygon(rng, X, Y, xc, (y0 + y1) / 2, wpx, hpx)
        else:
            mask = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
            if kind == "box" and rng.uniform() < 0.4:  # car-like: narrower cabin on top
                cab = (Y < y0 + 0.4 * hpx) & ((X < x0 + 0.2 * wpx) | (X > x1 - 0.25 * wpx))
                mask &= ~cab
        a, b, c = _slant(rng, d0, xc, yb, 0.04, 0.3, 0.02)
        d_here = a + b * X + c * Y
        mask &= (d_here >= 1) & (d_here <= 190)
        if not mask.any():
            continue
        layers.append(Layer(a, b, c, mask, rng, 0.0 if rng.uniform() < 0.08 else rng.uniform(0.5, 1.0)))
    return layers


def _make_close_scene(rng, H, W):
    """A close-range scene with nothing far (a room, a workbench, a studio set as in Middlebury): a back wall at
    6-50 px (slanted a little), a floor or table from 45-95% of the frame's height down, rising 10-60 px towards
    the bottom row, and 5-16 objects anywhere in the frame, also across its top rows, at disparities from just
    before the wall to 185 px. Nothing is sky, and the LiDAR (_lidar, `full_rows`) covers the whole frame, so
    the top rows of a frame are as near as the rest and carry LiDAR like the rest."""
    X, Y = _canvas_coords(H, W)
    full = np.ones(X.shape, bool)
    layers = []
    d_bg = float(np.exp(rng.uniform(np.log(6), np.log(50))))
    b, c = rng.uniform(-0.03, 0.03) * d_bg / W * 4, rng.uniform(-0.02, 0.02) * d_bg / H * 4
    a = d_bg - b * W / 2 - c * H / 2
    layers.append(Layer(a, b, c, full, rng, rng.uniform(0.85, 1.0), weak=rng.uniform() < 0.3))
    # floor / table: a plane meeting the wall at row y_f, rising towards the bottom row
    y_f = rng.uniform(0.45, 0.95) * H
    d_f = a + b * W / 2 + c * y_f
    gc = rng.uniform(10, 60) / (H - 1 - y_f)
    gb = rng.uniform(-0.02, 0.02)
    ga = d_f - gb * W / 2 - gc * y_f
    d_floor = ga + gb * X + gc * Y
    # the z-buffer cuts it where it passes behind the wall: the floor-wall edge is the planes' intersection
    layers.append(Layer(ga, gb, gc, (d_floor > 0.5) & (d_floor < 190), rng, rng.uniform(0.85, 1.0),
                        weak=rng.uniform() < 0.4))
    for _ in range(int(rng.integers(5, 17))):
        d0 = float(np.exp(rng.uniform(np.log(d_bg + 2), np.log(185))))
        kind = rng.choice(["box", "box", "ellipse", "pole", "poly"])
        if kind == "pole":
            wpx, hpx = rng.uniform(4, 24), rng.uniform(0.3, 1.0) * H
        else:
            wpx, hpx = rng.uniform(16, 0.5 * W), rng.uniform(16, 0.7 * H)
        xc, yc = rng.uniform(-0.1 * W, 1.1 * W), rng.uniform(-0.15 * H, 1.1 * H)
        x0, x1, y0, y1 = xc - wpx / 2, xc + wpx / 2, yc - hpx / 2, yc + hpx / 2
        if kind == "ellipse":
            mask = ((X - xc) / (wpx / 2)) ** 2 + ((Y - yc) / (hpx / 2)) ** 2 <= 1
        elif kind == "poly":
            mask = _convex_polygon(rng, X, Y, xc, yc, wpx, hpx)
        else:
            mask = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
        oa, ob, oc = _slant(rng, d0, xc, yc, 0.04, 0.3, 0.04)
        d_here = oa + ob * X + oc * Y
        mask &= (d_here >= d_bg) & (d_here <= 190)
        if not mask.any():
            continue
        layers.append(Layer(oa, ob, oc, mask, rng, 0.0 if rng.uniform() < 0.05 else rng.uniform(0.6, 1.0)))
    return layers


def thin_layers(seed: int, H: int, W: int, ground, p: float = 0.5):
    """Perforated and thin structures for frame `seed` (a list of Layers, empty with probability 1 - p).

    Street scenes are full of things the background shows through: fences and railings (vertical bars with one to
    three rails), roof rails and barriers (a thin bar on two legs, open below), lattices and window frames,
    foliage with gaps. Solid shapes alone teach a stereo network to smear a foreground disparity over such gaps
    (on the KITTI frame the model's largest losses to the LiDAR fill are background points seen under a car's
    roof rails). With probability `p` a frame gets 1-4 of them, standing on the ground (`ground`: its plane
    coefficients a, b, c) or floating, with bars 1-8 px wide at their distance. Drawn from their own generator,
    so every other part of the frame is the same with or without them."""
    rng = np.random.default_rng([seed, 0x7417])
    if rng.uniform() >= p:
        return []
    X, Y = _canvas_coords(H, W)
    out = []
    for _ in range(int(rng.integers(1, 5))):
        d0 = rng.uniform(100, 190) if rng.uniform() < 0.15 else float(np.exp(rng.uniform(np.log(5), np.log(120))))
        ppm = d0 / 0.54
        kind = rng.choice(["fence", "rail", "lattice", "foliage"])
        if kind == "foliage":
            w_m, h_m = rng.uniform(1, 6), rng.uniform(1, 4)
        elif kind == "rail":
            w_m, h_m = rng.uniform(0.8, 4), rng.uniform(0.1, 0.6)
        else:
            w_m, h_m = rng.uniform(1, 8), rng.uniform(0.6, 2.5)
        xc, yb, wpx, hpx = _place(rng, H, W, ground, d0, w_m, h_m, (8, 0.7 * W), 6, 0.7, 0.2)
        x0, x1, y0, y1 = xc - wpx / 2, xc + wpx / 2, yb - hpx, yb
        box = (X >= x0) & (X <= x1) & (Y >= y0) & (Y <= y1)
        bar = lambda m: max(1.0, m * ppm)  # noqa: E731  (a bar of m metres, at least a pixel)
        if kind == "fence":
            bw, gap = bar(rng.uniform(0.02, 0.12)), bar(rng.uniform(0.08, 0.5))
            period = bw + gap
            m = np.mod(X - x0 + rng.uniform(0, period), period) < bw
            for _ in range(int(rng.integers(1, 4))):
                yr, rh = rng.uniform(y0, y1), bar(rng.uniform(0.03, 0.12))
                m |= np.abs(Y - yr) <= rh / 2
            m &= box
        elif kind == "rail":
            rh, lw = bar(rng.uniform(0.02, 0.08)), bar(rng.uniform(0.03, 0.1))
            m = box & ((Y <= y0 + rh) | (X <= x0 + lw) | (X >= x1 - lw))
            if rng.uniform() < 0.5:  # a middle leg
                m |= box & (np.abs(X - rng.uniform(x0, x1)) <= lw / 2)
        elif kind == "lattice":
            bw = bar(rng.uniform(0.03, 0.15))
            px, py = bw + bar(rng.uniform(0.1, 0.8)), bw + bar(rng.uniform(0.1, 0.8))
            m = box & ((np.mod(X - x0, px) < bw) | (np.mod(Y - y0, py) < bw) | (X >= x1 - bw) | (Y >= y1 - bw))
        else:
            ell = ((X - xc) / (wpx / 2)) ** 2 + ((Y - (y0 + y1) / 2) / (hpx / 2)) ** 2 <= 1
            cell = rng.uniform(2, 10)
            n = _noise(rng, X.shape[0], X.shape[1], cell) + 0.5 * _noise(rng, X.shape[0], X.shape[1], 3 * cell)
            m = ell & (n > rng.uniform(-0.6, 0.4))
        a, b, c = _slant(rng, d0, xc, yb, 0.03, 0.25, 0.01)
        m &= ((a + b * X + c * Y) >= 1) & ((a + b * X + c * Y) <= 190)
        if m.sum() < 4:
            continue
        out.append(Layer(a, b, c, m, rng, rng.uniform(0.5, 1.0)))
    return out


class Reflection:
    """A mirror image mixed into a layer's own texture with weight `alpha`: the texture `tex` (offset ox, oy in
    canvas cells) of a virtual plane d_r(x, y) = a + b*x + c*y (left-image coordinates) that lies behind the
    surface. It moves between the views with d_r, not with the surface; the ground truth stays the surface's.
    `tint`: for a window pane, the transmission of what is seen through it (None on an opaque surface)."""
    __slots__ = ("alpha", "a", "b", "c", "tex", "ox", "oy", "tint")


def _reflected(R, sel, view):
    """The colours of Reflection R at the pixels `sel` [H, W] of a view: where its virtual plane is seen from that
    view, at the pixel itself in the left view, at x with x - d_r(x, y) = u in the right one."""
    vs, us = (i.astype(np.float64) for i in np.nonzero(sel))
    xr = us if view == "left" else (us + R.a + R.c * vs) / (1 - R.b)
    return _bilinear(R.tex, xr + MX0 - R.ox, vs + MY - R.oy)


def _reflection(rng, L, mask, X, Y, alpha):
    """A Reflection for the part `mask` of layer L: the virtual plane anywhere from far behind the surface (the sky,
    the street behind the camera: d_r ~ 0.5) to just behind it (a convex car body: d_r up to 0.85 of the
    surface's least disparity), nearly fronto-parallel; its texture bright and often weak, like sky and facades
    seen in glass, and wide enough for both views (the right view sees it up to the surface's disparity further
    left)."""
    d = (L.a + L.b * X + L.c * Y)[mask]
    dmin, dmax = float(d.min()), float(d.max())
    ys, xs = np.nonzero(mask.any(1))[0], np.nonzero(mask.any(0))[0]
    R = Reflection()
    R.alpha, R.tint = float(alpha), None
    xc, yc = float(X[0, xs].mean()), float(Y[ys, 0].mean())
    dr = float(np.exp(rng.uniform(np.log(0.5), np.log(max(0.6, 0.85 * dmin)))))
    R.b, R.c = float(rng.normal(0, 0.003)), float(rng.normal(0, 0.003))
    corners = [dr + R.b * (X[0, x] - xc) + R.c * (Y[y, 0] - yc) for x in (xs[0], xs[-1]) for y in (ys[0], ys[-1])]
    if min(corners) < 0.3 or max(corners) > 0.9 * dmin:
        R.b = R.c = 0.0
    R.a = dr - R.b * xc - R.c * yc
    pad = int(np.ceil(dmax)) + 3
    R.ox, R.oy = int(xs[0]) - pad, int(ys[0]) - 2
    tex = _texture(rng, int(ys[-1] - ys[0]) + 5, int(xs[-1] - xs[0]) + pad + 3, weak=rng.uniform() < 0.5)
    R.tex = np.clip(tex * rng.uniform(0.6, 1.0) + rng.uniform(0, 100), 0, 255).astype(np.float32)
    return R


def specular_layers(seed: int, H: int, W: int, layers, ground, p: float = 0.5):
    """Gloss and glass for frame `seed`: reflections set on some of `layers` and window panes cut out of some of
    them (both in place), plus new interior layers; returns (new layers, panes). Nothing with probability 1 - p.

    Paint, polished stone and glass mirror their surroundings: on the KITTI frame the model's stereo sinks below
    the near car's glossy doors (it matches what they reflect), and its windows show trees and sky. Every object
    or wall layer nearer than 3 px (not the far background, not the `ground` layer) independently
    * becomes glossy with probability 0.35: a reflection of weight 0.15-0.5 over all of it; the ground truth and
      the LiDAR stay the surface's;
    * gets windows with probability 0.4: one or two panes in its upper part (a car; a large layer, a car seen
      close up or a facade, gets them or, half the time, a grid of panes). A pane is cut out of the layer, so
      what is behind it shows through and is the ground truth there (as for the LiDAR, which mostly passes clear
      glass: that is what a LiDAR-scored frame scores), seen darkened (transmission 0.15-0.8 of what passes the
      reflection) under a reflection of weight 0.2-0.8; in half of them an interior (seats: a dark layer 3-15%
      further than the surface) fills the lower part. LiDAR returns through a pane are kept with probability
      0.3-0.9 (make_frame).
    Panes are rendered as Layers that are not part of the scene (no ground truth), only a glaze over whatever is
    behind them (_glaze). Drawn from their own generator, so the rest of the frame is the same with or without
    them."""
    rng = np.random.default_rng([seed, 0x5BEC])
    if rng.uniform() >= p:
        return [], []
    X, Y = _canvas_coords(H, W)
    new, panes = [], []
    for L in list(layers):
        if L is ground or L is layers[0]:
            continue
        d = L.a + L.b * X + L.c * Y
        if float(d[L.mask].min()) < 3:
            continue
        if rng.uniform() < 0.35:
            L.refl = _reflection(rng, L, L.mask, X, Y, rng.uniform(0.15, 0.5))
        if rng.uniform() >= 0.4:
            continue
        ys, xs = np.nonzero(L.mask.any(1))[0], np.nonzero(L.mask.any(0))[0]
        x0, x1, y0, y1 = float(X[0, xs[0]]), float(X[0, xs[-1]]), float(Y[ys[0], 0]), float(Y[ys[-1], 0])
        w, h = x1 - x0, y1 - y0
        if w < 16 or h < 12:
            continue
        if (w < 0.35 * W and h < 0.5 * H) or rng.uniform() < 0.5:  # car-like: one or two panes in the upper part
            px0, px1 = x0 + w * rng.uniform(0.05, 0.3), x1 - w * rng.uniform(0.05, 0.3)
            py0, py1 = y0 + h * rng.uniform(0.0, 0.15), y0 + h * rng.uniform(0.3, 0.55)
            m = (X >= px0) & (X <= px1) & (Y >= py0) & (Y <= py1)
            if rng.uniform() < 0.6:  # a pillar between two panes
                xp, pw = rng.uniform(px0 + 0.3 * (px1 - px0), px1 - 0.3 * (px1 - px0)), max(1.0, 0.04 * w)
                m &= np.abs(X - xp) > pw / 2
        else:  # a facade: a grid of panes
            sx, sy = rng.uniform(12, 60), rng.uniform(12, 50)
            fx, fy = rng.uniform(0.4, 0.75), rng.uniform(0.4, 0.75)
            m = (np.mod(X - x0 + rng.uniform(0, sx), sx) < fx * sx) & (np.mod(Y - y0 + rng.uniform(0, sy), sy) < fy * sy)
        m &= L.mask
        if m.sum() < 16 or m.sum() == L.mask.sum():
            continue
        P = Layer(L.a, L.b, L.c, m, rng, rng.uniform(0.3, 0.9), weak=True)  # lidar_keep: pass-through
        P.refl = _reflection(rng, P, m, X, Y, rng.uniform(0.2, 0.8))
        P.refl.tint = rng.uniform(0.15, 0.8)
        L.mask = L.mask & ~m
        panes.append(P)
        if rng.uniform() < 0.5:  # an interior: seats and headrests in the lower part of the pane
            k = 1 - rng.uniform(0.03, 0.15)
            pys = np.nonzero(m.any(1))[0]
            ycut = float(Y[pys[0], 0]) + rng.uniform(0.3, 0.8) * (len(pys) - 1)
            mi = m & (Y >= ycut + 3 * _noise(rng, X.shape[0], X.shape[1], 8))
            if mi.sum() >= 16:
                I = Layer(L.a * k, L.b * k, L.c * k, mi, rng, rng.uniform(0.5, 1.0), weak=True)
                I.tex *= rng.uniform(0.15, 0.5)
                new.append(I)
    return new, panes


def _glaze(img, panes, dvis, view):
    """The panes (specular_layers) over a view's image `img` [H, W, 3] in place, where a pane is in front of the
    visible surface (disparity `dvis`): transmission tint * (1 - alpha) of what is behind plus alpha times the
    reflection (_reflected). Returns the mask of glazed pixels."""
    H, W = dvis.shape
    on = np.zeros((H, W), bool)
    if not panes:
        return on
    dP, iP, _, _ = _render(panes, H, W, view)
    on = (iP >= 0) & (dP >= dvis - 0.05)
    for i, P in enumerate(panes):
        sel = on & (iP == i)
        if sel.any():
            R = P.refl
            img[sel] = R.tint * (1 - R.alpha) * img[sel] + R.alpha * _reflected(R, sel, view)
    return on


def overexpose(seed: int, layers, ground, p: float = 0.5):
    """Blown-out highlights for frame `seed`, in place: with probability p, the far background (sky) with
    probability 0.7, and every other layer except the `ground` layer with probability 0.2 (the sky when that picks
    none), get a texture so bright that most of it clips at white after the photometric step: flat, textureless,
    identical in both views, like the sunlit walls and sky of a KITTI frame (16% of its pixels are saturated, 30%
    of the background above its near car, where the model's largest losses to the LiDAR fill are). Stereo has
    nothing to match there. Its own generator, as for the other options."""
    rng = np.random.default_rng([seed, 0xE7905])
    if rng.uniform() >= p:
        return
    pick = [i for i, L in enumerate(layers) if L is not ground and rng.uniform() < (0.7 if i == 0 else 0.2)]
    for i in pick or [0]:
        L = layers[i]
        L.tex = (L.tex * rng.uniform(1.0, 2.0) + rng.uniform(120, 260)).astype(np.float32)


def camouflage(seed: int, H: int, W: int, layers, p: float = 0.5):
    """With probability p (drawn from its own generator, so a frame without it is unchanged), surfaces that look
    alike across their depth edges: one texture is made for the whole canvas and about 60% of the layers
    (background, ground and walls included) take their texture from it, half of those frames at the layer's
    own place in the canvas (in the left view the texture then runs on across the edge between two such
    layers, so that edge is visible only through the disparity: the right view, and the LiDAR), the other
    half at a random place (the same material on both sides of the edge, with a seam). Elsewhere every layer
    has its own texture, so a depth edge is nearly always a texture edge too, which real scenes do not
    guarantee (a dark motorbike in front of dark parts of itself). Works on the layers in place; returns
    whether it did anything."""
    rng = np.random.default_rng([seed, 0xCA40F])
    if not p > 0 or rng.uniform() >= p:
        return False
    ch, cw = H + 2 * MY, W + MX0 + MX1
    shared = _texture(rng, ch, cw, weak=rng.uniform() < 0.2)
    aligned = rng.uniform() < 0.5
    for L in layers:
        if rng.uniform() >= 0.6:
            continue
        h, w = L.tex.shape[:2]
        if aligned:
            y0, x0 = L.oy, L.ox
        else:
            y0, x0 = int(rng.integers(0, ch - h + 1)), int(rng.integers(0, cw - w + 1))
        L.tex = shared[y0:y0 + h, x0:x0 + w].copy()
    return True


def _render(layers, H, W, view):
    """Z-buffered rendering. view: 'left', 'right' or 'lidar' (sensor coordinates, same grid as the image).

    For each output pixel (u, v) and layer, the left-image point (x, y) mapping to it is found in closed form:
      left:  x = u, y = v
      right: u = x - d(x, y)                      (rows unchanged)
      lidar: u = x - ALPHA*d(x, y),  v = y + BETA*d(x, y)
    Returns (disp [H,W] of the visible layer, layer index [H,W], x_left [H,W], y_left [H,W])."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    zbuf = np.full((H, W), -np.inf)
    idx = np.full((H, W), -1, np.int32)
    xl = np.zeros((H, W))
    yl = np.zeros((H, W))
    for i, L in enumerate(layers):
        if view == "left":
            x, y = u, v
        elif view == "right":
            x = (u + L.a + L.c * v) / (1 - L.b)
            y = v
        else:
            # [(1 - A b), -A c; B b, 1 + B c] [x; y] = [u + A a; v - B a]
            A, B = ALPHA, BETA
            m11, m12, m21, m22 = 1 - A * L.b, -A * L.c, B * L.b, 1 + B * L.c
            r1, r2 = u + A * L.a, v - B * L.a
            det = m11 * m22 - m12 * m21
            x = (r1 * m22 - m12 * r2) / det
            y = (m11 * r2 - m21 * r1) / det
        d = L.disp(x, y)
        cov = _mask_lookup(L.mask, x, y) & (d > zbuf)
        zbuf[cov] = d[cov]
        idx[cov] = i
        xl[cov] = x[cov]
        yl[cov] = y[cov]
    return zbuf.astype(np.float32), idx, xl, yl


def _shade(layers, idx, xl, yl, view="left"):
    """The image of a view ('left' or 'right') from _render's layer index and left-image coordinates, a layer's
    reflection (if any) mixed in as that view sees it (_reflected)."""
    H, W = idx.shape
    img = np.zeros((H, W, 3), np.float32)
    for i, L in enumerate(layers):
        sel = idx == i
        if sel.any():
            col = _bilinear(L.tex, xl[sel] + MX0 - L.ox, yl[sel] + MY - L.oy)
            R = L.refl
            if R is not None:
                col = (1 - R.alpha) * col + R.alpha * _reflected(R, sel, view)
            img[sel] = col
    return img


def _gauss_blur(img, sigma):
    """Separable Gaussian blur of an [H, W, C] image (edge pixels repeated), radius ceil(3 sigma)."""
    r = int(np.ceil(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k = (k / k.sum()).astype(np.float32)
    H, W = img.shape[:2]
    p = np.pad(img, ((r, r), (0, 0), (0, 0)), mode="edge")
    out = sum(k[i] * p[i:i + H] for i in range(2 * r + 1))
    p = np.pad(out, ((0, 0), (r, r), (0, 0)), mode="edge")
    return sum(k[i] * p[:, i:i + W] for i in range(2 * r + 1)).astype(np.float32)


def soften(seed: int, left, right, p: float = 0.5):
    """With probability p (its own generator), the optics' blur that the renderer lacks: every depth edge is
    otherwise a hard step between two point-sampled surfaces, where a real camera (lens, demosaicing, and any
    downsampling, as of the Middlebury frames) mixes the two across a pixel or two. Both views get a Gaussian of
    sigma 0.4-1.2 px, each view's within 15% of the other's. Returns (left, right), new arrays or the inputs."""
    rng = np.random.default_rng([seed, 0xB1A5])
    if not p > 0 or rng.uniform() >= p:
        return left, right
    s = rng.uniform(0.4, 1.2)
    return _gauss_blur(left, s * rng.uniform(0.85, 1.15)), _gauss_blur(right, s * rng.uniform(0.85, 1.15))


def _photometric(rng, img):
    gain = rng.uniform(0.8, 1.2) * rng.uniform(0.95, 1.05, 3)
    bias = rng.uniform(-12, 12)
    gamma = rng.uniform(0.8, 1.25)
    out = 255.0 * (np.clip(img * gain + bias, 0, 255) / 255.0) ** gamma
    out += rng.normal(0, rng.uniform(0.5, 3.0), out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.float32)


def area_holes(seed: int, H: int, W: int, p: float = 0.5):
    """LiDAR-free areas (left-image coordinates, True = no point kept) for frame `seed`, or None.

    Real LiDAR leaves large areas empty (beyond range, absorbing or specular surfaces, occlusion by the sensor
    mount, a cropped field of view), and a hold-out by area (`ccvnorm eval --holdout tiles:N` / `bands:N`) does the
    same on purpose, so the model has to fall back on stereo over tens of pixels. With probability `p` a frame gets
    one of: a checkerboard of square tiles (24-96 px, random phase and colour), alternating bands of image rows
    (12-48 rows), or 1-5 rectangles (30-220 x 24-140 px). Drawn from its own generator, so the images, the ground
    truth and the rest of the LiDAR simulation of a frame do not depend on it."""
    rng = np.random.default_rng([seed, 0x40135])
    if rng.uniform() >= p:
        return None
    v, u = np.mgrid[0:H, 0:W]
    kind = rng.integers(0, 3)
    if kind == 0:
        n = int(rng.integers(24, 97))
        ox, oy = rng.integers(0, n, 2)
        return ((u + ox) // n + (v + oy) // n) % 2 == rng.integers(0, 2)
    if kind == 1:
        n = int(rng.integers(12, 49))
        return ((v + rng.integers(0, n)) // n) % 2 == rng.integers(0, 2)
    m = np.zeros((H, W), bool)
    for _ in range(int(rng.integers(1, 6))):
        w, h = int(rng.integers(30, 221)), int(rng.integers(24, 141))
        x0, y0 = int(rng.integers(-w // 2, W - w // 2)), int(rng.integers(-h // 2, H - h // 2))
        m[max(y0, 0):y0 + h, max(x0, 0):x0 + w] = True
    return m


def _lidar(rng, layers, H, W, yh, gt_left, holes=None, panes=(), glass_rng=None, full_rows=False):
    """Velodyne-like scan in the sensor's own view, projected into the left and right images; points whose
    left-image pixel falls in `holes` (area_holes) are dropped from both, and a point seen through one of the
    `panes` (specular_layers) is kept with the pane's pass-through probability (its lidar_keep, drawn from
    `glass_rng`, so that the other points are the same with or without panes). `full_rows`: beams evenly
    spaced (3.5-5.5 rows) over the whole sensor image instead of the HDL-64's elevations below +2 degrees, as a
    scanner that covers the frame (the close-range scenes; `ccvnorm eval --layout middlebury`'s sensor)."""
    dl, il, xl, yl = _render(layers, H, W, "lidar")
    if full_rows:
        sp = rng.uniform(3.5, 5.5)
        rows = np.arange(rng.uniform(0, sp), H, sp)
        rows = rows + rng.normal(0, 0.3, len(rows))
        step = rng.uniform(3.0, 4.5)
    else:
        # 64 beams: HDL-64-like uneven elevation spacing (upper block ~1/3 deg, lower ~1/2 deg), f = 721.5 px
        elev = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.83, -24.8, 32)])
        elev = elev + rng.normal(0, 0.03, 64)
        rows = yh + 721.5 * np.tan(np.deg2rad(-elev)) + rng.uniform(-3, 3)
        step = rng.uniform(2.6, 3.6)          # azimuth step in px (tuned for ~4% density in the camera image)
    pts = []
    for r in rows:
        if r < 0 or r > H - 1:
            continue
        phase = rng.uniform(0, step)
        us = np.arange(phase, W, step)
        us = us + rng.normal(0, 0.15, us.shape)
        # beams are cones: rows curve slightly across the image
        vs = r + 1e-5 * (us - W / 2) ** 2 * rng.uniform(-1, 1)
        ui = np.clip(np.rint(us).astype(int), 0, W - 1)
        vi = np.clip(np.rint(vs).astype(int), 0, H - 1)
        pts.append(np.stack([ui, vi], 1))
    if not pts:
        z = np.zeros((H, W), np.float32)
        return z, z.copy()
    pts = np.concatenate(pts)
    ui, vi = pts[:, 0], pts[:, 1]
    lay = il[vi, ui]
    d = dl[vi, ui].astype(np.float64)
    x, y = xl[vi, ui], yl[vi, ui]
    keep = lay >= 0
    keep &= np.array([layers[k].lidar_keep if k >= 0 else 0.0 for k in lay]) > rng.uniform(0, 1, len(lay))
    keep &= rng.uniform(0, 1, len(lay)) > rng.uniform(0.03, 0.12)     # random dropouts
    if len(panes):
        dP, iP, _, _ = _render(panes, H, W, "lidar")
        ip = iP[vi, ui]
        through = (ip >= 0) & (dP[vi, ui] >= d - 0.05)
        pk = np.array([panes[k].lidar_keep if k >= 0 else 1.0 for k in ip])
        keep &= ~through | (glass_rng.uniform(0, 1, len(lay)) < pk)
    keep &= d > 1.6                                                     # out of range (> ~240 m)
    # range noise: sigma_z ~ 2-3 cm -> sigma_d = d^2 sigma_z / BF, plus a small calibration jitter
    sz = rng.uniform(0.015, 0.03)
    d = d + rng.normal(0, 1, d.shape) * (d * d * sz / BF + 0.05)
    out = rng.uniform(0, 1, d.shape) < 0.003
    d[out] = rng.uniform(1, 190, out.sum())
    # project into the left camera (x, y already are left-image coords of the hit point)
    xi = np.rint(x).astype(int)
    yi = np.rint(y).astype(int)
    keep &= (xi >= 0) & (xi < W) & (yi >= 0) & (yi < H) & (d > 0.5)
    if holes is not None:
        keep &= ~holes[np.clip(yi, 0, H - 1), np.clip(xi, 0, W - 1)]
    xi, yi, d = xi[keep], yi[keep], d[keep].astype(np.float32)
    left = np.zeros((H, W), np.float32)
    right = np.zeros((H, W), np.float32)
    # nearest wins (max disparity): write in increasing d order
    o = np.argsort(d)
    left[yi[o], xi[o]] = d[o]
    xr = np.rint(x[keep] - d).astype(int)[o]
    ok = (xr >= 0) & (xr < W)
    right[yi[o][ok], xr[ok]] = d[o][ok]
    return left, right


def make_frame(seed: int, H: int = 256, W: int = 512, holes_p: float = 0.0, thin_p: float = 0.0,
               spec_p: float = 0.0, expose_p: float = 0.0, camo_p: float = 0.0, blur_p: float = 0.0,
               close_p: float = 0.0) -> dict:
    """One frame; `holes_p` is the probability of LiDAR-free areas (area_holes; 1.0 = always), `thin_p` that of
    perforated and thin structures (thin_layers), `spec_p` that of gloss and glass (specular_layers), `expose_p`
    that of blown-out highlights (overexpose), `camo_p` that of surfaces that look alike across depth edges
    (camouflage), `blur_p` that of the optics' blur (soften), `close_p` that of a close-range scene with nothing
    far and LiDAR over the whole frame (_make_close_scene) instead of a street scene (drawn from its own
    generator). With all seven 0 a frame is the same as before any of them existed."""
    rng = np.random.default_rng(seed)
    close = close_p > 0 and np.random.default_rng([seed, 0xC105E]).uniform() < close_p
    for _ in range(20):
        layers = _make_close_scene(rng, H, W) if close else _make_scene(rng, H, W)
        # find the horizon used by the ground layer (third or second layer with c > 0)
        ground = [L for L in layers if L.c > 0.05][0]
        yh = -(ground.a + ground.b * W / 2) / ground.c
        panes = []
        if spec_p > 0:
            extra, panes = specular_layers(seed, H, W, layers, ground, spec_p)
            layers = layers + extra
        if thin_p > 0:
            layers = layers + thin_layers(seed, H, W, (ground.a, ground.b, ground.c), thin_p)
        if camo_p > 0:
            camouflage(seed, H, W, layers, camo_p)
        if expose_p > 0:
            overexpose(seed, layers, ground, expose_p)
        dL, iL, xL, yL = _render(layers, H, W, "left")
        if dL.max() <= 190.5:
            break
    dR, iR, xR, yR = _render(layers, H, W, "right")
    left = _shade(layers, iL, xL, yL, "left")
    right = _shade(layers, iR, xR, yR, "right")
    _glaze(left, panes, dL, "left")
    _glaze(right, panes, dR, "right")
    if blur_p > 0:
        left, right = soften(seed, left, right, blur_p)
    # scene tone, the same in both views: street scenes are far less saturated than random textures
    sat = rng.uniform(0.15, 1.0)
    cast = rng.uniform(0.9, 1.1, 3).astype(np.float32)
    for img in (left, right):
        gray = img.mean(2, keepdims=True)
        img[...] = (gray + sat * (img - gray)) * cast
    # a little extra lighting difference: right view slightly blurred or sharpened
    left = _photometric(rng, left)
    right = _photometric(rng, right)
    # non-occluded GT: left pixel visible in the right view (same layer sees it at x - d)
    v, u = np.mgrid[0:H, 0:W]
    xr = u - dL
    xri = np.rint(xr).astype(int)
    inview = (xri >= 0) & (xri < W)
    xri = np.clip(xri, 0, W - 1)
    noc = inview & (dR[v, xri] <= dL + 1.0)
    lid_l, lid_r = _lidar(rng, layers, H, W, yh, dL, area_holes(seed, H, W, holes_p) if holes_p > 0 else None,
                          panes, np.random.default_rng([seed, 0x61A55]), full_rows=close)
    disp = np.clip(dL, 0, 191).astype(np.float32)
    return dict(left=left, right=right, disp=disp, disp_noc=np.where(noc, disp, 0).astype(np.float32),
                lidar_left=lid_l, lidar_right=lid_r)


if __name__ == "__main__":
    import time
    t = time.time()
    for s in range(3):
        f = make_frame(s)
        print(s, "dmax %.1f" % f["disp"].max(), "dmean %.1f" % f["disp"].mean(),
              "lidar density %.2f%%" % (100 * (f["lidar_left"] > 0).mean()),
              "noc %.1f%%" % (100 * (f["disp_noc"] > 0).mean()))
    print("%.2f s/frame" % ((time.time() - t) / 3))
