"""examples/ros2_node.py's conversion helpers on stand-in messages (no ROS needed), and one frame through
run_frame against the engine called directly."""

import importlib.util
import types

import numpy as np
import pytest

import ccvnorm
from conftest import CROP_H, CROP_W, ROOT

spec = importlib.util.spec_from_file_location("ros2_node", ROOT / "examples" / "ros2_node.py")
ros2_node = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ros2_node)


def image_msg(rgb: np.ndarray, encoding: str, pad: int = 0):
    h, w, _ = rgb.shape
    order = {"rgb8": [0, 1, 2], "bgr8": [2, 1, 0], "rgba8": [0, 1, 2, 3], "bgra8": [2, 1, 0, 3]}[encoding]
    rgba = np.concatenate([rgb, np.full((h, w, 1), 255, np.uint8)], axis=2)
    px = rgba[:, :, order]
    c = px.shape[2]
    rows = np.zeros((h, w * c + pad), np.uint8)
    rows[:, : w * c] = px.reshape(h, w * c)
    return types.SimpleNamespace(
        height=h, width=w, encoding=encoding, is_bigendian=0, step=w * c + pad, data=rows.tobytes()
    )


def field(name, offset, datatype=7):
    return types.SimpleNamespace(name=name, offset=offset, datatype=datatype, count=1)


def cloud_msg(pts: np.ndarray, height: int = 1, big_endian: bool = False, with_intensity: bool = True):
    """x, y, z at 0/4/8, intensity at 16 (as Velodyne drivers pack it), 32-byte points, padded rows."""
    n = pts.shape[0]
    width = n // height
    step = 32
    dt = ">f4" if big_endian else "<f4"
    rec = np.zeros((n, step), np.uint8)
    for i, off in enumerate((0, 4, 8, 16)):
        if i == 3 and not with_intensity:
            continue
        rec[:, off : off + 4] = pts[:, i].astype(dt).view(np.uint8).reshape(n, 4)
    row_step = width * step + 8
    rows = np.zeros((height, row_step), np.uint8)
    rows[:, : width * step] = rec.reshape(height, width * step)
    fields = [field("x", 0), field("y", 4), field("z", 8)]
    if with_intensity:
        fields.append(field("intensity", 16))
    return types.SimpleNamespace(
        height=height, width=width, fields=fields, is_bigendian=big_endian,
        point_step=step, row_step=row_step, data=rows.tobytes(),
    )


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "rgba8", "bgra8"])
def test_image_to_array(encoding):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (5, 7, 3), dtype=np.uint8)
    got = ros2_node.image_to_array(image_msg(rgb, encoding, pad=3))
    assert got.dtype == np.uint8 and np.array_equal(got, rgb)


def test_image_errors():
    rgb = np.zeros((4, 4, 3), np.uint8)
    m = image_msg(rgb, "rgb8")
    m.encoding = "mono8"
    with pytest.raises(ValueError, match="mono8"):
        ros2_node.image_to_array(m)
    m = image_msg(rgb, "rgb8")
    m.data = m.data[:-1]
    with pytest.raises(ValueError, match="too small"):
        ros2_node.image_to_array(m)


@pytest.mark.parametrize("height,big", [(1, False), (4, False), (2, True)])
def test_pointcloud2_to_xyzi(height, big):
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(24, 4)).astype(np.float32)
    got = ros2_node.pointcloud2_to_xyzi(cloud_msg(pts, height, big))
    assert got.dtype == np.float32 and np.array_equal(got, pts)


def test_pointcloud2_nan_missing_fields():
    pts = np.arange(32, dtype=np.float32).reshape(8, 4)
    pts[3, 1] = np.nan
    got = ros2_node.pointcloud2_to_xyzi(cloud_msg(pts, with_intensity=False))
    assert got.shape == (7, 4) and np.all(got[:, 3] == 0)
    assert np.array_equal(got[:, :3], np.delete(pts, 3, axis=0)[:, :3])
    m = cloud_msg(pts)
    m.fields = m.fields[1:]
    with pytest.raises(ValueError, match="no field 'x'"):
        ros2_node.pointcloud2_to_xyzi(m)


def test_float_image_round_trip_and_camera_info():
    a = np.random.default_rng(4).random((3, 5)).astype(np.float32)
    f = ros2_node.array_to_image_fields(a)
    assert f["encoding"] == "32FC1" and f["step"] == 20
    back = ros2_node.image_fields_to_array(types.SimpleNamespace(**f))
    assert np.array_equal(back, a)
    assert ros2_node.camera_info_size(types.SimpleNamespace(height=375, width=1242)) == (375, 1242)


def test_run_frame_matches_the_engine(engine, kitti):
    """The Velodyne sweep as a PointCloud2 and the images as bgr8 messages give what the engine gives on
    the arrays (cropped frame: the projection runs at the messages' size, so crop the images and project
    into the crop, as the node would for a camera of that size)."""
    u8 = [np.round(kitti[k] * 255).astype(np.uint8) for k in ("left", "right")]
    lm, rm = image_msg(u8[0], "bgr8"), image_msg(u8[1], "rgb8")
    cloud = cloud_msg(kitti["points"])
    calib = kitti["calib"]
    disp, conf = ros2_node.run_frame(engine, calib, lm, rm, cloud, min_confidence=0.5)
    ll, lr = ccvnorm.project_velodyne(kitti["points"], calib, (CROP_H, CROP_W))
    d, c = engine.infer(u8[0], u8[1], ll, lr)
    assert np.array_equal(conf, c)
    assert np.array_equal(disp, np.where(c >= 0.5, d, 0))
    assert 0 < (disp == 0).sum() < disp.size
