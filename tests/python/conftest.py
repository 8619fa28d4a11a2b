"""Fixtures of the Python suite: the repository's shipped KITTI frame and model, the CLI binary."""

import os
import pathlib

import numpy as np
import pytest

import ccvnorm

ROOT = pathlib.Path(__file__).resolve().parents[2]
KITTI = ROOT / "data" / "kitti"
WEIGHTS = ROOT / "weights" / "ccvnorm_full.safetensors"
# a bottom-left crop (as `--crop WxH` takes it) small enough for lavapipe
CROP_W, CROP_H = 320, 128


def cli_binary() -> pathlib.Path:
    """The ccvnorm binary `cargo test --release` builds (or CCVNORM_BIN)."""
    p = pathlib.Path(os.environ.get("CCVNORM_BIN", ROOT / "target" / "release" / "ccvnorm"))
    if not p.is_file():
        pytest.fail(f"{p}: no ccvnorm binary (run `cargo build --release` or set CCVNORM_BIN)")
    return p


def bottom_left(a: np.ndarray, w: int = CROP_W, h: int = CROP_H) -> np.ndarray:
    return np.ascontiguousarray(a[a.shape[0] - h :, :w])


@pytest.fixture(scope="session")
def engine() -> ccvnorm.Engine:
    return ccvnorm.Engine(WEIGHTS, device=os.environ.get("CCVNORM_DEVICE", "auto"))


@pytest.fixture(scope="session")
def kitti():
    """The shipped frame as the CLI reads it: images, the Velodyne sweep projected with the calibration
    on the full frame, then the bottom-left crop."""
    left = ccvnorm.read_rgb(KITTI / "left.png")
    right = ccvnorm.read_rgb(KITTI / "right.png")
    calib = ccvnorm.read_calib(KITTI / "calib.txt")
    pts = ccvnorm.read_velodyne(KITTI / "velodyne.bin")
    ll, lr = ccvnorm.project_velodyne(pts, calib, left.shape[:2])
    return {
        "left": bottom_left(left),
        "right": bottom_left(right),
        "lidar_left": bottom_left(ll),
        "lidar_right": bottom_left(lr),
        "full_left": left,
        "calib": calib,
        "points": pts,
    }


def read_pfm(path: pathlib.Path) -> np.ndarray:
    """A little-endian one-channel PFM (rows stored bottom to top) as (H, W) float32."""
    data = path.read_bytes()
    parts = data.split(b"\n", 3)
    assert parts[0] == b"Pf", parts[0]
    w, h = map(int, parts[1].split())
    assert float(parts[2]) < 0, "little-endian PFM"
    a = np.frombuffer(parts[3], dtype="<f4", count=w * h).reshape(h, w)
    return a[::-1].astype(np.float32)
