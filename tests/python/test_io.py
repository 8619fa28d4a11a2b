"""File helpers: KITTI PNG round trip, calibration, Velodyne projection against the CLI's LiDAR maps."""

import numpy as np
import pytest

import ccvnorm
from conftest import KITTI


def test_kitti_png_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    a = (rng.random((37, 53)) * 100).astype(np.float32)
    a[rng.random(a.shape) < 0.3] = 0
    p = tmp_path / "d.png"
    ccvnorm.write_kitti_png(p, a)
    b = ccvnorm.read_kitti_png(p)
    assert b.shape == a.shape and b.dtype == np.float32
    assert np.array_equal(b, np.round(a * 256) / 256)
    with pytest.raises(ValueError, match="array: expected an \\(H, W\\) float32 array, got dtype float64"):
        ccvnorm.write_kitti_png(p, a.astype(np.float64))
    with pytest.raises(OSError, match="missing.png"):
        ccvnorm.read_kitti_png(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"junk")
    with pytest.raises(ValueError, match="junk.png"):
        ccvnorm.read_kitti_png(tmp_path / "junk.png")


def test_calib_and_projection(kitti):
    c = kitti["calib"]
    assert abs(c.fb - 384.38) < 0.01 and len(c.p2) == 3 and len(c.p3[0]) == 4
    ll, lr = ccvnorm.project_velodyne(kitti["points"], c, kitti["full_left"].shape[:2])
    # the shipped lidar_disp.png is the left projection of the same sweep, stored as KITTI PNG
    shipped = ccvnorm.read_kitti_png(KITTI / "lidar_disp.png")
    assert ll.shape == shipped.shape
    assert np.array_equal(np.round(ll * 256) / 256, shipped)
    assert (lr > 0).sum() > 10_000 and (ll > 0).sum() > 10_000
    with pytest.raises(ValueError, match=r"points: expected an \(N, 4\) float32"):
        ccvnorm.project_velodyne(kitti["points"][:, :3].copy(), c, (375, 1242))
    bad = kitti["points"].copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="points: row 5"):
        ccvnorm.project_velodyne(bad, c, (375, 1242))
    with pytest.raises(ValueError, match="calib"):
        ccvnorm.read_calib(KITTI / "velodyne.bin")
