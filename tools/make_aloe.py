#!/usr/bin/env python3
"""Builds data/middlebury-aloe/ (a third real frame for tools/real_eval.py) from Debian's opencv-doc package.

Source: `opencv-doc_4.6.0+dfsg-12_all.deb` (Debian bookworm), files
`usr/share/doc/opencv-doc/examples/data/aloeL.jpg`, `aloeR.jpg`, `aloeGT.png` (OpenCV's samples/data; origin:
Middlebury 2006 stereo data set, scene Aloe, full size 1282x1110). The sha256 of the three inputs are checked,
so the output is reproducible byte for byte.

What the script does (all of it; the frame is never used in training, only scored):
  * images: the decoded JPEGs, halved with area interpolation (cv2.INTER_AREA) to 641x555, written as RGB8 PNG;
  * ground truth: aloeGT.png holds the left view's disparity in full-size pixels as integers (0 = unknown;
    the scale was checked against SGBM on the pair: median SGBM / GT = 0.2506 at quarter size). A half-size
    pixel gets the mean of its 2x2 full-size values, halved, when all four are known and span at most 2
    full-size px (1 px at half size); otherwise it has no ground truth (depth edges are not blended).
    Written as a 16-bit PNG, value = d * 256, 0 = none (KITTI devkit convention). The half-size values are
    multiples of 1/8 px, so the PNG holds them exactly and no PFM copy is needed.

    apt-get download opencv-doc && dpkg-deb -x opencv-doc_*.deb x
    python3 tools/make_aloe.py x/usr/share/doc/opencv-doc/examples/data
"""

import hashlib
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "data", "middlebury-aloe")
SHA256 = {
    "aloeL.jpg": "cce5736808efe80d9f04b118dbb978c344d4345672b332718c3e039a3eeb8eee",
    "aloeR.jpg": "9b23100df31a846bc6e6a6545563b2b4120b948c9835c7d36cde00af77f4503e",
    "aloeGT.png": "39ce4f3cb48d797d1091c5152f93361d8104298c337f8a1c134d87dda3442c04",
}


def main():
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    import cv2
    src = sys.argv[1]
    for name, want in SHA256.items():
        with open(os.path.join(src, name), "rb") as f:
            got = hashlib.sha256(f.read()).hexdigest()
        if got != want:
            raise SystemExit("%s: sha256 %s, expected %s" % (os.path.join(src, name), got, want))
    left = cv2.imread(os.path.join(src, "aloeL.jpg"), cv2.IMREAD_COLOR)
    right = cv2.imread(os.path.join(src, "aloeR.jpg"), cv2.IMREAD_COLOR)
    gt = cv2.imread(os.path.join(src, "aloeGT.png"), cv2.IMREAD_UNCHANGED)
    if gt is None or gt.ndim != 2 or left is None or right is None or left.shape[:2] != gt.shape:
        raise SystemExit("%s: unexpected inputs" % src)
    h, w = gt.shape[0] // 2, gt.shape[1] // 2
    half = lambda im: cv2.resize(im[:2 * h, :2 * w], (w, h), interpolation=cv2.INTER_AREA)  # noqa: E731
    g = gt[:2 * h, :2 * w].astype(np.float64).reshape(h, 2, w, 2).transpose(0, 2, 1, 3).reshape(h, w, 4)
    ok = (g > 0).all(axis=2) & (g.max(axis=2) - g.min(axis=2) <= 2.0)
    d = np.where(ok, g.mean(axis=2) / 2.0, np.inf).astype(np.float32)
    os.makedirs(OUT, exist_ok=True)
    cv2.imwrite(os.path.join(OUT, "left.png"), half(left))
    cv2.imwrite(os.path.join(OUT, "right.png"), half(right))
    png = np.where(ok, d, 0) * 256.0
    assert np.array_equal(png, np.round(png)) and png.max() < 65536
    png = png.astype(np.uint16)
    cv2.imwrite(os.path.join(OUT, "disp_gt.png"), png)
    v = d[ok]
    print("%dx%d, GT on %.2f%% of pixels, %.2f .. %.2f px" % (w, h, 100.0 * ok.mean(), v.min(), v.max()))


if __name__ == "__main__":
    main()
