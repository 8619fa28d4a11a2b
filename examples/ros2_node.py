#!/usr/bin/env python3
"""A ROS 2 (rclpy) node around ccvnorm: stereo images + a LiDAR sweep in, disparity + confidence out.

Subscribes to  left/image_rect_color, right/image_rect_color  (sensor_msgs/Image, rgb8/bgr8/rgba8/bgra8)
               points                                         (sensor_msgs/PointCloud2, x y z [intensity] float32,
                                                              in the Velodyne frame of the KITTI calibration)
Publishes      disparity, confidence                          (sensor_msgs/Image, 32FC1, the left image's header)

The LiDAR is projected with a KITTI calibration file (parameter `calib`), as `ccvnorm infer --velodyne`
does; the three inputs are paired with message_filters' ApproximateTimeSynchronizer. Run with

    python3 examples/ros2_node.py --ros-args -p weights:=weights/ccvnorm_full.safetensors \
        -p calib:=data/kitti/calib.txt [-p min_confidence:=0.5] [-p device:=gpu]

The conversion helpers at the top need only numpy (tests/python/test_ros2_helpers.py tests them with
stand-in messages); rclpy, sensor_msgs and message_filters are imported only by `main`.
"""

import sys

import numpy as np

# sensor_msgs/PointField datatypes
_POINTFIELD_DTYPES = {
    1: "i1",  # INT8
    2: "u1",  # UINT8
    3: "i2",  # INT16
    4: "u2",  # UINT16
    5: "i4",  # INT32
    6: "u4",  # UINT32
    7: "f4",  # FLOAT32
    8: "f8",  # FLOAT64
}

_COLOUR_ORDER = {"rgb8": (0, 1, 2), "bgr8": (2, 1, 0), "rgba8": (0, 1, 2), "bgra8": (2, 1, 0)}
_CHANNELS = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}


def image_to_array(msg) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, rgba8 or bgra8) -> (H, W, 3) uint8 RGB, honouring `step` (row
    padding). Raises ValueError naming the encoding or the size fault."""
    enc = msg.encoding.lower()
    if enc not in _COLOUR_ORDER:
        raise ValueError(
            f"image encoding {msg.encoding!r}: expected one of rgb8, bgr8, rgba8, bgra8 (the network needs colour)"
        )
    c = _CHANNELS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < w * c or data.size < h * step:
        raise ValueError(
            f"image {w}x{h} {enc}: step {step} and {data.size} bytes of data are too small"
        )
    rows = data[: h * step].reshape(h, step)[:, : w * c].reshape(h, w, c)
    return np.ascontiguousarray(rows[:, :, list(_COLOUR_ORDER[enc])])


def pointcloud2_to_xyzi(msg) -> np.ndarray:
    """sensor_msgs/PointCloud2 -> (N, 4) float32 (x, y, z, intensity) as in a Velodyne .bin; intensity 0
    when the cloud has none; points with a non-finite coordinate are dropped."""
    fields = {f.name: f for f in msg.fields}
    for n in ("x", "y", "z"):
        if n not in fields:
            raise ValueError(f"PointCloud2 has no field {n!r} (fields: {sorted(fields)})")
    endian = ">" if msg.is_bigendian else "<"
    n_pts = int(msg.width) * int(msg.height)
    step, row_step = int(msg.point_step), int(msg.row_step)
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if raw.size < int(msg.height) * row_step or row_step < int(msg.width) * step:
        raise ValueError(
            f"PointCloud2 {msg.width}x{msg.height}: row_step {row_step}, point_step {step} and "
            f"{raw.size} bytes of data do not fit"
        )
    # one record per point (rows may be padded beyond width * point_step)
    rows = raw[: int(msg.height) * row_step].reshape(int(msg.height), row_step)
    recs = np.ascontiguousarray(rows[:, : int(msg.width) * step]).reshape(n_pts, step)
    out = np.zeros((n_pts, 4), np.float32)
    for i, n in enumerate(("x", "y", "z", "intensity")):
        f = fields.get(n)
        if f is None:
            continue
        if f.datatype not in _POINTFIELD_DTYPES:
            raise ValueError(f"PointCloud2 field {n!r}: unknown datatype {f.datatype}")
        dt = np.dtype(endian + _POINTFIELD_DTYPES[f.datatype])
        if f.offset + dt.itemsize > step:
            raise ValueError(f"PointCloud2 field {n!r}: offset {f.offset} beyond point_step {step}")
        col = recs[:, f.offset : f.offset + dt.itemsize].copy().view(dt)[:, 0]
        out[:, i] = col.astype(np.float32)
    return out[np.isfinite(out[:, :3]).all(axis=1)]


def camera_info_size(msg):
    """sensor_msgs/CameraInfo -> (height, width), the size project_velodyne needs."""
    return int(msg.height), int(msg.width)


def array_to_image_fields(a: np.ndarray) -> dict:
    """An (H, W) float32 array -> the fields of a 32FC1 sensor_msgs/Image (little-endian)."""
    a = np.ascontiguousarray(a, dtype="<f4")
    if a.ndim != 2:
        raise ValueError(f"expected an (H, W) array, got shape {a.shape}")
    h, w = a.shape
    return {
        "height": h,
        "width": w,
        "encoding": "32FC1",
        "is_bigendian": 0,
        "step": 4 * w,
        "data": a.tobytes(),
    }


def image_fields_to_array(msg) -> np.ndarray:
    """A 32FC1 sensor_msgs/Image -> (H, W) float32 (the inverse of array_to_image_fields)."""
    if msg.encoding != "32FC1":
        raise ValueError(f"image encoding {msg.encoding!r}: expected 32FC1")
    dt = np.dtype(">f4" if msg.is_bigendian else "<f4")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    rows = np.frombuffer(bytes(msg.data), dtype=np.uint8)[: h * step].reshape(h, step)
    return rows[:, : 4 * w].copy().view(dt).reshape(h, w).astype(np.float32)


def run_frame(engine, calib, left_msg, right_msg, cloud_msg, min_confidence=None):
    """The node's work for one synchronised triple: (disparity, confidence) as (H, W) float32, with the
    disparity set to 0 (invalid) where the confidence is below `min_confidence`."""
    import ccvnorm

    left, right = image_to_array(left_msg), image_to_array(right_msg)
    if left.shape != right.shape:
        raise ValueError(f"left image {left.shape[:2]} and right image {right.shape[:2]} differ")
    lidar_l, lidar_r = ccvnorm.project_velodyne(pointcloud2_to_xyzi(cloud_msg), calib, left.shape[:2])
    disp, conf = engine.infer(left, right, lidar_l, lidar_r)
    if min_confidence is not None:
        disp = np.where(conf >= min_confidence, disp, np.float32(0))
    return disp, conf


def main(argv=None):
    import ccvnorm
    import message_filters
    import rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import Image, PointCloud2

    class CcvnormNode(Node):
        def __init__(self):
            super().__init__("ccvnorm")
            weights = self.declare_parameter("weights", "weights/ccvnorm_full.safetensors").value
            calib = self.declare_parameter("calib", "data/kitti/calib.txt").value
            device = self.declare_parameter("device", "auto").value
            mc = self.declare_parameter("min_confidence", -1.0).value
            self.min_confidence = mc if mc >= 0 else None
            self.engine = ccvnorm.Engine(weights, device=device)
            self.calib = ccvnorm.read_calib(calib)
            self.get_logger().info(f"{self.engine!r}, {self.calib!r}")
            subs = [
                message_filters.Subscriber(self, Image, "left/image_rect_color"),
                message_filters.Subscriber(self, Image, "right/image_rect_color"),
                message_filters.Subscriber(self, PointCloud2, "points"),
            ]
            self.sync = message_filters.ApproximateTimeSynchronizer(subs, 5, 0.05)
            self.sync.registerCallback(self.on_frame)
            self.pub_disp = self.create_publisher(Image, "disparity", 2)
            self.pub_conf = self.create_publisher(Image, "confidence", 2)

        def on_frame(self, left, right, cloud):
            try:
                disp, conf = run_frame(self.engine, self.calib, left, right, cloud, self.min_confidence)
            except (ValueError, ccvnorm.CcvnormError) as e:
                self.get_logger().error(f"frame skipped: {e}")
                return
            for pub, a in ((self.pub_disp, disp), (self.pub_conf, conf)):
                msg = Image(**array_to_image_fields(a))
                msg.header = left.header
                pub.publish(msg)

    rclpy.init(args=argv)
    node = CcvnormNode()
    try:
        rclpy.spin(node)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main(sys.argv)
