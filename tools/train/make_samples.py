"""Write a few generator samples as PNGs for inspection: tools/train/samples/."""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pngio import write_png  # noqa: E402
from synth import make_frame  # noqa: E402


def colorize(d, vmax=192.0):
    t = np.clip(d / vmax, 0, 1)
    rgb = np.stack([np.clip(1.5 - np.abs(4 * t - 3), 0, 1), np.clip(1.5 - np.abs(4 * t - 2), 0, 1),
                    np.clip(1.5 - np.abs(4 * t - 1), 0, 1)], -1)
    rgb[d <= 0] = 0
    return (rgb * 255).astype(np.uint8)


def dilate(d):
    out = d.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out = np.maximum(out, np.roll(np.roll(d, dy, 0), dx, 1))
    return out


if __name__ == "__main__":
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "samples")
    os.makedirs(out, exist_ok=True)
    for s in range(2):
        f = make_frame(10_000_000 + s, 256, 512)
        top = np.concatenate([f["left"], f["right"]], 1).astype(np.uint8)
        bot = np.concatenate([colorize(f["disp_noc"]), colorize(dilate(f["lidar_left"]))], 1)
        write_png(os.path.join(out, "sample%d.png" % s), np.concatenate([top, bot], 0))
        print("sample%d: lidar %.2f%%, dmax %.1f" % (s, 100 * (f["lidar_left"] > 0).mean(), f["disp"].max()))
