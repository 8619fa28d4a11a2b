#!/usr/bin/env python3
"""Held-out synthetic set (seeds disjoint from training) in the layout the CLI reads:

    heldout/<frame>/left.png  right.png            8-bit RGB
                    disp_gt.png                    uint16, d*256, dense left disparity (all pixels), 0 = invalid
                    disp_noc.png                   uint16, as disp_gt but 0 where occluded in / outside the right view
                    lidar_left.png lidar_right.png uint16 KITTI disparity PNG (d*256, 0 = no point)

    python tools/train/make_heldout.py [--n 8] [--out tools/train/heldout]

`--holes` writes the same frames with LiDAR-free areas (synth.area_holes, always on) into
tools/train/heldout_area/<frame>/, only lidar_left.png and lidar_right.png: the images and the ground truth are
those of heldout/<frame>/ (same seed, same scene), so the two sets differ only in where the LiDAR is missing.

`--thin` writes a third set, tools/train/heldout_thin/<frame>/ (all six files): other scenes (seeds
900001000+i), each with perforated and thin structures (synth.thin_layers, always on) and, like a training frame,
LiDAR-free areas with probability 0.5.

`--glass` writes a fourth set, tools/train/heldout_glass/<frame>/ (all six files): other scenes (seeds
900002000+i), each with gloss and glass (synth.specular_layers, always on), blown-out highlights
(synth.overexpose) with probability 0.5, and thin structures and LiDAR-free areas with probability 0.5 each.

`--close` writes a fifth set, tools/train/heldout_close/<frame>/ (all six files): close-range scenes (seeds
900003000+i; synth._make_close_scene, always on: nothing far, LiDAR over the whole frame, as a Middlebury frame's),
each with LiDAR-free areas (always on, so that some of the frame, its top rows too, has to be found by stereo),
and thin structures and gloss and glass with probability 0.5 each.
"""
import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from pngio import write_png  # noqa: E402
from synth import make_frame  # noqa: E402

HELDOUT_SEED0 = 900_000_000  # training uses seed*1_000_003 + k with k < 10^6
THIN_SEED0 = HELDOUT_SEED0 + 1000
GLASS_SEED0 = HELDOUT_SEED0 + 2000
CLOSE_SEED0 = HELDOUT_SEED0 + 3000


def to16(d):
    return np.clip(np.rint(np.asarray(d, np.float64) * 256), 0, 65535).astype(np.uint16)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=8)
    p.add_argument("--H", type=int, default=256)
    p.add_argument("--W", type=int, default=512)
    p.add_argument("--out", default=None, help="default tools/train/heldout (heldout_area with --holes)")
    p.add_argument("--holes", action="store_true", help="LiDAR-free areas in every frame; LiDAR files only")
    p.add_argument("--thin", action="store_true", help="the set of other scenes with thin structures")
    p.add_argument("--glass", action="store_true", help="the set of other scenes with gloss, glass and glare")
    p.add_argument("--close", action="store_true", help="the set of close-range scenes (nothing far)")
    a = p.parse_args()
    if a.holes + a.thin + a.glass + a.close > 1:
        p.error("--holes, --thin, --glass and --close are different sets")
    out = a.out or os.path.join(HERE, "heldout_area" if a.holes else "heldout_thin" if a.thin else
                                "heldout_glass" if a.glass else "heldout_close" if a.close else "heldout")
    for i in range(a.n):
        if a.glass:
            f = make_frame(GLASS_SEED0 + i, a.H, a.W, holes_p=0.5, thin_p=0.5, spec_p=1.0, expose_p=0.5)
        elif a.close:
            f = make_frame(CLOSE_SEED0 + i, a.H, a.W, holes_p=1.0, thin_p=0.5, spec_p=0.5, close_p=1.0)
        elif a.thin:
            f = make_frame(THIN_SEED0 + i, a.H, a.W, holes_p=0.5, thin_p=1.0)
        else:
            f = make_frame(HELDOUT_SEED0 + i, a.H, a.W, holes_p=1.0 if a.holes else 0.0)
        d = os.path.join(out, "%06d" % i)
        os.makedirs(d, exist_ok=True)
        if a.holes:
            write_png(os.path.join(d, "lidar_left.png"), to16(f["lidar_left"]))
            write_png(os.path.join(d, "lidar_right.png"), to16(f["lidar_right"]))
            print("%s: lidar %.2f%%" % (d, 100 * (f["lidar_left"] > 0).mean()), flush=True)
            continue
        write_png(os.path.join(d, "left.png"), f["left"].astype(np.uint8))
        write_png(os.path.join(d, "right.png"), f["right"].astype(np.uint8))
        write_png(os.path.join(d, "disp_gt.png"), to16(f["disp"]))
        write_png(os.path.join(d, "disp_noc.png"), to16(f["disp_noc"]))
        write_png(os.path.join(d, "lidar_left.png"), to16(f["lidar_left"]))
        write_png(os.path.join(d, "lidar_right.png"), to16(f["lidar_right"]))
        print("%s: lidar %.2f%%, d max %.1f, noc %.1f%%" % (d, 100 * (f["lidar_left"] > 0).mean(), f["disp"].max(),
                                                            100 * (f["disp_noc"] > 0).mean()), flush=True)


if __name__ == "__main__":
    main()
