"""In-memory records that every layer exchanges: one camera frame with its ground truth, one prediction.

These are the Python side of the bag schema (README "Bag schema"): `bag` writes and reads them,
the synthetic world and the KITTI converter produce `Frame`s, inference produces `Prediction`s, and
evaluation compares the two by `stamp_ns`. Units: metres, radians, integer nanoseconds; geometry in the
camera optical frame (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ObjectBox:
    """One 3D object (ground truth or detection) in the KITTI convention.

    `center` is the box's geometric centre (KITTI `location` is the bottom-face centre:
    `center = location - [0, h/2, 0]`); `size` is (l, h, w) along the object's x, y, z axes.
    `box2d` is (left, top, right, bottom) in pixels, 0-based, of the image the object belongs to.
    """

    class_name: str
    track_id: int
    center: np.ndarray  # (3,) float64, metres, camera frame
    size: np.ndarray  # (3,) float64: l, h, w
    rotation_y: float
    box2d: np.ndarray  # (4,) float64: left, top, right, bottom
    score: float = 1.0
    truncation: float = 0.0  # 0 (fully in view) .. 1 (out of view)
    occlusion: int = 0  # KITTI: 0 visible, 1 partly, 2 largely occluded, 3 unknown
    moving: bool | None = None  # known for synthetic ground truth and for the runtime's static test

    def pose(self) -> np.ndarray:
        """Object-to-camera pose L = [R_y(rotation_y) | center] (4x4), R_y as `geometry.cuboid.rotation_y`."""
        c, s = np.cos(self.rotation_y), np.sin(self.rotation_y)
        L = np.eye(4)
        L[:3, :3] = [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
        L[:3, 3] = self.center
        return L

    @property
    def alpha(self) -> float:
        """KITTI observation angle: rotation_y minus the ray angle atan2(x, z), wrapped to [-pi, pi]."""
        a = self.rotation_y - np.arctan2(self.center[0], self.center[2])
        return float((a + np.pi) % (2 * np.pi) - np.pi)

    @property
    def location(self) -> np.ndarray:
        """KITTI label `location` (bottom-face centre)."""
        return self.center + np.array([0.0, self.size[1] / 2.0, 0.0])


@dataclass
class Frame:
    """One camera frame of a drive with whatever ground truth the source has (None = not available)."""

    stamp_ns: int
    frame_id: str
    image: np.ndarray  # (H, W, 3) uint8 RGB, rectified
    K: np.ndarray  # (3, 3) float64 intrinsics of `image`
    depth: np.ndarray | None = None  # (H, W) float32 metric z, NaN unknown
    instances: np.ndarray | None = None  # (H, W) uint16 track id per pixel, 0 background
    objects: list[ObjectBox] | None = None
    T_odom_camera: np.ndarray | None = None  # (4, 4) pose of the camera optical frame in `odom`

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


@dataclass
class Prediction:
    """What the pipeline outputs for one frame: written by `objdepth infer` and by node recordings."""

    stamp_ns: int
    frame_id: str
    depth: np.ndarray  # (h, w) float32 metres at the network resolution, NaN invalid
    K: np.ndarray  # (3, 3) intrinsics scaled to `depth`'s resolution
    objects: list[ObjectBox] = field(default_factory=list)
    T_odom_camera: np.ndarray | None = None  # accumulated scale-corrected odometry
