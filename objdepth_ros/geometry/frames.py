"""Robot frames (REP 103/105): the camera's mount on the robot and odometry of the base in `odom`.

The pipeline works in the camera optical frame (x right, y down, z forward): it accumulates the camera's
motion T_odom_camera with "odom" = the camera's pose at the first frame. A robot's tools expect REP 105
instead: `odom` -> `base_link` (x forward, y left, z up) -> camera. With the mount M = T_base_camera (a
rigid transform from the camera frame to the base frame) and odom = where base_link was at the first
frame, the base's pose is

    T_odom_base = M T_odom_camera M^-1,

and a step T_t->s of the camera (pose of the new camera frame in the previous one) is the step
M T_t->s M^-1 of the base. Both are exact for a rigid mount; `camera_odometry` inverts the first.

The default mount is KITTI's colour camera 2 on its car, with base_link on the ground under the car's
GPS/IMU (OXTS) unit: 1.08 m ahead, 0.26 m right of it, 1.65 m above the ground (from the 2011_09_26
imu->velodyne->cam0 calibration and cam2's 6 cm baseline, rounded to the centimetre), optical axes
rotated by rpy (-pi/2, 0, -pi/2) from the base's (z forward = base x, x right = base -y, y down = base -z).

`TransformTree` is the lookup a node needs for a mount given on /tf and /tf_static: the newest transform
per child frame, chained parent by parent (no interpolation in time: mounts are rigid).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

KITTI_MOUNT_XYZ: tuple[float, float, float] = (1.08, -0.26, 1.65)
KITTI_MOUNT_RPY: tuple[float, float, float] = (-math.pi / 2, 0.0, -math.pi / 2)
QUATERNION_NORM_TOLERANCE = 0.01  # tf2 refuses quaternions whose norm is further than this from 1


class MountError(ValueError):
    """A camera mount that is not a rigid transform (wrong length, non-finite, not a rotation)."""


def _three(values: Sequence[float], name: str) -> np.ndarray:
    v = np.asarray(list(values), dtype=np.float64).reshape(-1)
    if v.size != 3 or not np.isfinite(v).all():
        raise MountError(f"{name} must be 3 finite numbers, got {list(values)}")
    return v


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation Rz(yaw) Ry(pitch) Rx(roll): fixed-axis roll, pitch, yaw as in URDF and tf2."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def mount_transform(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """4x4 T_base_camera of a mount given as translation xyz (m) and rotation rpy (rad); MountError if bad."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*_three(rpy, "camera_mount.rpy"))
    T[:3, 3] = _three(xyz, "camera_mount.xyz")
    return T


def check_rigid(T: np.ndarray, what: str = "transform", atol: float = 1e-6) -> np.ndarray:
    """`T` as a float64 4x4 if it is a finite rigid transform (proper rotation); MountError otherwise."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise MountError(f"{what} must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=atol) or np.linalg.det(R) <= 0 or \
            not np.allclose(T[3], [0, 0, 0, 1]):
        raise MountError(f"{what} is not a rotation plus translation (R R^T != I, det R <= 0 or last row "
                         f"!= [0 0 0 1]): {np.round(T, 4).tolist()}")
    return T


def quaternion_matrix(q: Sequence[float], what: str = "quaternion") -> np.ndarray:
    """3x3 rotation of a quaternion (x, y, z, w) whose norm is 1 within tf2's tolerance; MountError otherwise."""
    q = np.asarray(list(q), dtype=np.float64)
    norm = float(np.linalg.norm(q)) if q.size == 4 and np.isfinite(q).all() else float("nan")
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        raise MountError(f"{what} {q.tolist()} is not a rotation (norm {norm:.4g}, must be 1 within "
                         f"{QUATERNION_NORM_TOLERANCE})")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _inverse(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def base_odometry(T_odom_camera: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """T_odom_base = M T_odom_camera M^-1 (odom = base at the first frame; module docstring)."""
    return T_base_camera @ T_odom_camera @ _inverse(T_base_camera)


def camera_odometry(T_odom_base: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """Inverse of `base_odometry`: the camera's T_odom_camera (odom = the camera at the first frame)."""
    return _inverse(T_base_camera) @ T_odom_base @ T_base_camera


def base_step(T_t_to_s: np.ndarray, T_base_camera: np.ndarray) -> np.ndarray:
    """The base's step (new base frame in the previous one) from the camera's step T_t->s."""
    return T_base_camera @ T_t_to_s @ _inverse(T_base_camera)


class TransformTree:
    """Newest transform per child frame (from /tf and /tf_static), chained to look a frame up in another."""

    def __init__(self) -> None:
        self._parent: dict[str, tuple[str, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self._parent)

    def set(self, parent: str, child: str, translation: Sequence[float], quaternion: Sequence[float]) -> None:
        """Store parent <- child; MountError (nothing stored) when the quaternion is not a rotation."""
        T = np.eye(4)
        T[:3, :3] = quaternion_matrix(quaternion, f"transform {parent} -> {child}: quaternion")
        T[:3, 3] = _three(translation, f"transform {parent} -> {child}: translation")
        self._parent[str(child).lstrip("/")] = (str(parent).lstrip("/"), T)

    def lookup(self, target: str, source: str, max_hops: int = 32) -> np.ndarray | None:
        """T_target_source (maps `source` coordinates into `target`), or None when no chain joins them."""
        target, source = target.lstrip("/"), source.lstrip("/")
        up: dict[str, np.ndarray] = {source: np.eye(4)}  # frame -> T_frame_source, walking up from source
        frame = source
        for _ in range(max_hops):
            if frame == target:
                return up[frame]
            if frame not in self._parent:
                break
            parent, T = self._parent[frame]
            if parent in up:  # a loop
                break
            up[parent] = T @ up[frame]
            frame = parent
        # target below the source's chain: walk up from target to a frame of the source's chain
        down = np.eye(4)  # T_frame_target
        frame = target
        for _ in range(max_hops):
            if frame in up:
                return _inverse(down) @ up[frame]
            if frame not in self._parent:
                return None
            parent, T = self._parent[frame]
            down = T @ down
            frame = parent
        return None
