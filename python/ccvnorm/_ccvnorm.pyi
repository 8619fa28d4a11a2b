"""Type stubs of the native module (python/src/lib.rs)."""

from os import PathLike
from typing import Optional, Tuple, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike]
_F32 = npt.NDArray[np.float32]
_Image = Union[npt.NDArray[np.uint8], npt.NDArray[np.float32]]

CONFIDENCE_RADIUS: int
"""Levels (px of disparity) either side of the mode whose probability mass is the confidence."""

class CcvnormError(RuntimeError):
    """An error of the device, the weights or the engine; the message is the engine's."""

class Ticket:
    """A frame submitted with Engine.submit; pass it to Engine.collect (once)."""

    @property
    def shape(self) -> Tuple[int, int]:
        """(height, width) of the submitted frame."""
    @property
    def pending(self) -> bool:
        """False once collected."""

class Engine:
    """A loaded model on a device.

    weights: a safetensors file of the authors' state_dict names. device: "auto" (a real GPU if there is
    one, else lavapipe), "gpu" or "cpu". storage: "f32" (exact) or "f16" (half the activation memory).
    """

    def __init__(self, weights: _Path, device: str = "auto", storage: str = "f32") -> None: ...
    @property
    def variant(self) -> str:
        """"categorical_hier", "categorical", "continuous" or "gcnet"."""
    @property
    def uses_lidar(self) -> bool:
        """Whether the model needs lidar_left/lidar_right."""
    @property
    def device(self) -> str:
        """The adapter the engine runs on."""
    @property
    def storage(self) -> str:
        """"f32" or "f16"."""
    def infer(
        self,
        left: _Image,
        right: _Image,
        lidar_left: Optional[_F32] = None,
        lidar_right: Optional[_F32] = None,
        scale: float = 1.0,
    ) -> Tuple[_F32, _F32]:
        """Runs one frame; returns (disparity px, confidence in [0, 1]), both (H, W) float32.

        left, right: (H, W, 3) uint8 or float32 in [0, 1]. lidar_left, lidar_right: (H, W) float32
        disparity in px, 0 = no point (the right map in right-image pixels); needed by every model but
        GC-Net. scale in (0, 4]: the model runs at that multiple of the size, as the CLI's --scale S (the
        model sees at most 192 px of disparity; 0.5 doubles that); the outputs keep the frame's size
        and pixels. Raises ValueError naming the argument for a wrong shape, dtype, NaN, size mismatch
        or scale.
        """
    def submit(
        self,
        left: _Image,
        right: _Image,
        lidar_left: Optional[_F32] = None,
        lidar_right: Optional[_F32] = None,
        scale: float = 1.0,
    ) -> Ticket:
        """Uploads a frame and queues its work; returns at once (up to two frames of a size in flight)."""
    def collect(self, ticket: Ticket) -> Tuple[_F32, _F32]:
        """Waits for a submitted frame; returns (disparity, confidence)."""

class Calib:
    """A KITTI stereo calibration (from read_calib)."""

    @property
    def p2(self) -> list[list[float]]: ...
    @property
    def p3(self) -> list[list[float]]: ...
    @property
    def focal(self) -> float:
        """fx = P2[0][0], px."""
    @property
    def baseline(self) -> float:
        """Metres."""
    @property
    def fb(self) -> float:
        """focal * baseline, px*m (depth = fb / disparity)."""

def read_calib(path: _Path) -> Calib:
    """A KITTI object-format calibration file, a raw calib_cam_to_cam.txt, or the folder holding the pair."""

def project_velodyne(
    points: _F32, calib: Calib, size: Tuple[int, int]
) -> Tuple[_F32, _F32]:
    """(N, 4) float32 Velodyne points -> (lidar_left, lidar_right) disparity maps of size (H, W), exactly as
    `ccvnorm infer --velodyne --calib` projects them (P2 / P3, f*B from the calibration, 0 = no point)."""

def auto_scale(lidar_left: _F32, maxdisp: int = 192, max_scale: float = 2.0) -> float:
    """The scale `ccvnorm infer --scale auto` picks from a left LiDAR map (pass it as `scale=`): the 99th
    percentile of its points filling at most 3/4 of `maxdisp`, in steps of 0.25, from 1 to `max_scale`;
    where that percentile lies beyond `maxdisp`, the largest multiple of 0.05 (at least 0.25) that brings
    it within; 1 when the map has no point."""

def read_kitti_png(path: _Path) -> _F32:
    """A KITTI 16-bit PNG map (value / 256; 0 = none) as (H, W) float32."""

def write_kitti_png(path: _Path, array: _F32) -> None:
    """Writes an (H, W) float32 map as a KITTI 16-bit PNG (value * 256; <= 0 or NaN -> 0), atomically."""

def read_rgb(path: _Path) -> _F32:
    """An RGB PNG or JPEG as (H, W, 3) float32 in [0, 1], exactly as the CLI reads it."""

def read_velodyne(path: _Path) -> _F32:
    """A Velodyne .bin sweep as (N, 4) float32 (x, y, z, reflectance)."""
