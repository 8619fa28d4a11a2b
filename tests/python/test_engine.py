"""The Python package against the CLI and its own contract: same disparity bit for bit, confidence,
submit/collect, the GIL released, bad arguments raising ValueError that names them."""

import subprocess
import threading

import numpy as np
import pytest

import ccvnorm
from conftest import CROP_H, CROP_W, KITTI, WEIGHTS, cli_binary, read_pfm


def run_cli(out, *extra):
    cmd = [
        str(cli_binary()),
        "infer",
        "--left", str(KITTI / "left.png"),
        "--right", str(KITTI / "right.png"),
        "--velodyne", str(KITTI / "velodyne.bin"),
        "--calib", str(KITTI / "calib.txt"),
        "--crop", f"{CROP_W}x{CROP_H}",
        "--weights", str(WEIGHTS),
        "--out", str(out),
        *extra,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def cli_out(tmp_path_factory):
    return run_cli(tmp_path_factory.mktemp("cli"))


def test_same_disparity_as_the_cli_bit_for_bit(engine, kitti, cli_out):
    d, c = engine.infer(kitti["left"], kitti["right"], kitti["lidar_left"], kitti["lidar_right"])
    assert d.shape == (CROP_H, CROP_W) and d.dtype == np.float32
    assert c.shape == (CROP_H, CROP_W) and c.dtype == np.float32
    # disparity.pfm holds the CLI's float32 disparity (inf where invalid)
    want = read_pfm(cli_out / "disparity.pfm")
    got = np.where(np.isfinite(d) & (d > 0), d, np.float32(np.inf)).astype(np.float32)
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    # confidence.png: round(confidence * 65535)
    cpng = ccvnorm.read_kitti_png(cli_out / "confidence.png") * 256.0
    assert np.array_equal(np.round(c.astype(np.float64) * 65535.0), cpng.astype(np.float64))
    assert 0.0 <= c.min() and c.max() <= 1.0 and 0.05 < c.mean() < 0.99


def test_scale_matches_the_cli_bit_for_bit_and_keeps_the_size(engine, kitti, tmp_path):
    out = run_cli(tmp_path, "--scale", "0.5")
    args = (kitti["left"], kitti["right"], kitti["lidar_left"], kitti["lidar_right"])
    d, c = engine.infer(*args, scale=0.5)
    assert d.shape == (CROP_H, CROP_W) and c.shape == (CROP_H, CROP_W)
    want = read_pfm(out / "disparity.pfm")
    got = np.where(np.isfinite(d) & (d > 0), d, np.float32(np.inf)).astype(np.float32)
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
    assert 0.0 <= c.min() and c.max() <= 1.0
    # the same frame through submit/collect, and not the full-size result
    t = engine.submit(*args, scale=0.5)
    assert t.shape == (CROP_H, CROP_W)
    a = engine.collect(t)
    assert np.array_equal(a[0], d) and np.array_equal(a[1], c)
    assert not np.array_equal(d, engine.infer(*args)[0])
    for bad in (0.0, -0.5, 4.5, float("nan")):
        with pytest.raises(ValueError, match="scale"):
            engine.infer(*args, scale=bad)


def test_auto_scale_is_the_clis_bit_for_bit(engine, kitti, tmp_path):
    s = ccvnorm.auto_scale(kitti["lidar_left"])
    out = run_cli(tmp_path, "--scale", "auto")
    d, _ = engine.infer(kitti["left"], kitti["right"], kitti["lidar_left"], kitti["lidar_right"], scale=s)
    want = read_pfm(out / "disparity.pfm")
    got = np.where(np.isfinite(d) & (d > 0), d, np.float32(np.inf)).astype(np.float32)
    assert np.array_equal(got.view(np.uint32), want.view(np.uint32)), s


def test_auto_scale_follows_the_lidar_range():
    lidar = np.zeros((40, 60), np.float32)
    lidar[::3, ::2] = np.linspace(10.0, 58.0, lidar[::3, ::2].size, dtype=np.float32).reshape(lidar[::3, ::2].shape)
    assert ccvnorm.auto_scale(lidar) == 2.0  # 144 / ~57.5 = 2.5, capped at 2
    assert ccvnorm.auto_scale(lidar, max_scale=4.0) == 2.5
    assert ccvnorm.auto_scale(lidar * 2.6) == 1.0  # ~150 px: no room to enlarge
    top = float(np.percentile(lidar[lidar > 0], 99))
    assert ccvnorm.auto_scale(lidar * (191.0 / top)) == 1.0  # up to the range's end: kept
    # beyond the range: shrunk in steps of 0.05 until the 99th percentile is within it
    s = ccvnorm.auto_scale(lidar * (250.0 / top))
    assert s == 0.75, s  # 192 / ~250 = 0.768
    assert ccvnorm.auto_scale(lidar * 100.0) == 0.25  # no smaller than a quarter
    assert ccvnorm.auto_scale(np.zeros((4, 4), np.float32)) == 1.0
    with pytest.raises(ValueError, match="max_scale"):
        ccvnorm.auto_scale(lidar, max_scale=0.5)
    with pytest.raises(ValueError, match="lidar_left"):
        ccvnorm.auto_scale(lidar.astype(np.float64))


def test_uint8_images_equal_float_images(engine, kitti):
    f = engine.infer(kitti["left"], kitti["right"], kitti["lidar_left"], kitti["lidar_right"])
    u8 = [np.round(kitti[k] * 255.0).astype(np.uint8) for k in ("left", "right")]
    g = engine.infer(u8[0], u8[1], kitti["lidar_left"], kitti["lidar_right"])
    for a, b in zip(f, g):
        assert np.array_equal(a, b)


def test_submit_collect_overlaps_and_matches_infer(engine, kitti):
    args = (kitti["left"], kitti["right"], kitti["lidar_left"], kitti["lidar_right"])
    want = engine.infer(*args)
    t1 = engine.submit(*args)
    # the second frame uploads while the first runs: a different input, so the results must differ
    t2 = engine.submit(kitti["left"], kitti["right"], kitti["lidar_left"] * 0, kitti["lidar_right"] * 0)
    assert t1.pending and t2.shape == (CROP_H, CROP_W)
    a = engine.collect(t1)
    b = engine.collect(t2)
    assert np.array_equal(a[0], want[0]) and np.array_equal(a[1], want[1])
    assert not np.array_equal(b[0], want[0])
    with pytest.raises(ValueError, match="ticket: already collected"):
        engine.collect(t1)


def test_gil_released_while_the_device_works(engine, kitti):
    args = (kitti["left"], kitti["right"], kitti["lidar_left"], kitti["lidar_right"])
    done = threading.Event()

    def run():
        engine.infer(*args)
        done.set()

    t = threading.Thread(target=run)
    ticks = 0
    t.start()
    while not done.is_set():
        ticks += 1
    t.join()
    # a frame takes at least tens of ms; with the GIL held the loop would barely run
    assert ticks > 10_000, ticks


def frame_args(kitti, **over):
    a = {k: kitti[k] for k in ("left", "right", "lidar_left", "lidar_right")}
    a.update(over)
    return a


@pytest.mark.parametrize(
    "name,bad,pattern",
    [
        ("left", lambda k: k["left"][..., :2].copy(), r"left: expected an \(H, W, 3\)"),
        ("left", lambda k: k["left"][..., 0].copy(), r"left: expected an \(H, W, 3\)"),
        ("right", lambda k: k["right"].astype(np.float64), r"right: .*float64"),
        ("left", lambda k: k["left"].astype(np.int32), r"left: .*int32"),
        ("left", lambda k: np.where(np.arange(CROP_W)[None, :, None] == 7, np.nan, k["left"]).astype(np.float32), r"left: value NaN at \(row 0, column 7, channel 0\)"),
        ("right", lambda k: k["right"] * 2, r"right: value .* \[0, 1\]"),
        ("right", lambda k: k["right"][1:].copy(), r"right: 127x320 .* left is 128x320"),
        ("lidar_left", lambda k: np.full((CROP_H, CROP_W), np.nan, np.float32), r"lidar_left: value NaN at \(row 0, column 0\)"),
        ("lidar_right", lambda k: -np.ones((CROP_H, CROP_W), np.float32), r"lidar_right: value -1"),
        ("lidar_right", lambda k: k["lidar_right"][:, 1:].copy(), r"lidar_right: 128x319"),
        ("lidar_left", lambda k: k["lidar_left"].astype(np.float64), r"lidar_left: expected an \(H, W\) float32 array, got dtype float64"),
        ("left", lambda k: [[0.0]], r"left: expected .* got a list"),
    ],
)
def test_bad_arrays_raise_value_error_naming_the_argument(engine, kitti, name, bad, pattern):
    with pytest.raises(ValueError, match=pattern):
        engine.infer(**frame_args(kitti, **{name: bad(kitti)}))


def test_missing_lidar(engine, kitti):
    with pytest.raises(ValueError, match="lidar_left, lidar_right: this model uses LiDAR"):
        engine.infer(kitti["left"], kitti["right"])
    with pytest.raises(ValueError, match="lidar_right: missing"):
        engine.infer(kitti["left"], kitti["right"], kitti["lidar_left"])


def test_frame_too_small_is_a_value_error(engine):
    z = np.zeros((16, 16, 3), np.float32)
    m = np.zeros((16, 16), np.float32)
    with pytest.raises(ValueError, match="at least 32x32"):
        engine.infer(z, z, m, m)


def test_engine_errors(tmp_path):
    with pytest.raises(OSError, match="nope.safetensors"):
        ccvnorm.Engine(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file")
    with pytest.raises(ccvnorm.CcvnormError, match="bad.safetensors"):
        ccvnorm.Engine(bad)
    with pytest.raises(ValueError, match="device"):
        ccvnorm.Engine(WEIGHTS, device="tpu")
    with pytest.raises(ValueError, match="storage"):
        ccvnorm.Engine(WEIGHTS, storage="f8")
