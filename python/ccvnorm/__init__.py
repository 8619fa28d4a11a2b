"""ccvnorm: the CCVNorm LiDAR + stereo network (Wang et al., IROS 2019) on a wgpu compute-shader engine.

numpy in, numpy out::

    import ccvnorm
    engine = ccvnorm.Engine("weights/ccvnorm_full.safetensors")      # device="auto", storage="f32"
    left, right = ccvnorm.read_rgb("left.png"), ccvnorm.read_rgb("right.png")
    calib = ccvnorm.read_calib("calib.txt")
    lidar_l, lidar_r = ccvnorm.project_velodyne(ccvnorm.read_velodyne("v.bin"), calib, left.shape[:2])
    disparity, confidence = engine.infer(left, right, lidar_l, lidar_r)

Images are (H, W, 3) uint8 or float32 in [0, 1]; LiDAR maps (H, W) float32 disparity in pixels (0 = no
point); the results are (H, W) float32: disparity in pixels and its confidence in [0, 1] (the probability
mass of the soft-argmin's own softmax within ±2 px of its mode). The GIL is released while the device
works; bad arguments raise ValueError naming the argument, device and weight errors CcvnormError.
"""

from ._ccvnorm import (
    CONFIDENCE_RADIUS,
    Calib,
    CcvnormError,
    Engine,
    Ticket,
    auto_scale,
    project_velodyne,
    read_calib,
    read_kitti_png,
    read_rgb,
    read_velodyne,
    write_kitti_png,
)

__all__ = [
    "CONFIDENCE_RADIUS",
    "Calib",
    "CcvnormError",
    "Engine",
    "Ticket",
    "auto_scale",
    "project_velodyne",
    "read_calib",
    "read_kitti_png",
    "read_rgb",
    "read_velodyne",
    "write_kitti_png",
]
