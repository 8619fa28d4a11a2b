#!/usr/bin/env python3
"""Builds tools/train/textures/photos.npz: real photographs used as surface textures by synth.py.

Source: the images that ship inside the scikit-image 0.26.0 wheel (skimage/data/), all public domain or CC0
(see textures/LICENSE.md). Never an image that is scored: the Middlebury Motorcycle pair that the same wheel
ships is excluded. Each image becomes RGB uint8 (gray ones replicated), resized so that its longer side is
256 px (area interpolation), and stored as photo_<name>.

    python3 tools/train/make_textures.py
"""

import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
NAMES = ["astronaut", "brick", "camera", "chelsea", "coffee", "coins", "grass", "gravel",
         "immunohistochemistry", "rocket", "text", "page", "clock", "cell"]


def main():
    import cv2
    import skimage.data as data
    out = {}
    for n in NAMES:
        im = np.asarray(getattr(data, n)())
        if im.ndim == 2:
            im = np.repeat(im[..., None], 3, axis=2)
        im = im[..., :3]
        if im.dtype != np.uint8:
            im = (255 * (im.astype(np.float64) / max(1e-9, float(im.max())))).astype(np.uint8)
        h, w = im.shape[:2]
        s = 256.0 / max(h, w)
        im = cv2.resize(im, (max(8, round(w * s)), max(8, round(h * s))), interpolation=cv2.INTER_AREA)
        out["photo_" + n] = np.ascontiguousarray(im)
        print(n, im.shape)
    path = os.path.join(HERE, "textures", "photos.npz")
    np.savez_compressed(path, **out)
    print(path, os.path.getsize(path), "bytes")


if __name__ == "__main__":
    main()
