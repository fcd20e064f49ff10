"""OXTS packets (GPS/IMU) and the poses they give: the KITTI devkit's Mercator projection, and back.

Conventions as `kitti.files` says: rectified camera frames, geometric box centres, proper R_y, integer
nanoseconds; errors are `KittiFormatError` naming the file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .files import KittiFormatError, read_text

EARTH_RADIUS = 6378137.0  # metres; the value pykitti and the KITTI devkit use for the Mercator projection
OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az", "af", "al", "au",
    "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode",
    "orimode",
)




def read_oxts(path: Path | str) -> np.ndarray:
    """The 30 values of one `oxts/data/*.txt` packet (float64; see `OXTS_FIELDS` for their order)."""
    path = Path(path)
    fields = read_text(path).split()
    if len(fields) != len(OXTS_FIELDS):
        raise KittiFormatError(path, f"an OXTS packet has {len(OXTS_FIELDS)} values, found {len(fields)}")
    try:
        values = np.array([float(v) for v in fields], dtype=np.float64)
    except ValueError as exc:
        raise KittiFormatError(path, f"non-numeric OXTS value ({exc})") from None
    if not np.all(np.isfinite(values[:6])):
        raise KittiFormatError(path, "lat/lon/alt/roll/pitch/yaw must be finite")
    return values


def rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _mercator(lat: float, lon: float, scale: float) -> tuple[float, float]:
    x = scale * lon * math.pi * EARTH_RADIUS / 180.0
    y = scale * EARTH_RADIUS * math.log(math.tan((90.0 + lat) * math.pi / 360.0))
    return x, y


def oxts_poses(packets: np.ndarray) -> np.ndarray:
    """IMU poses T_w_imu (N, 4, 4) from OXTS packets (N, >=6), pykitti's method.

    Mercator projection with scale cos(lat of the first packet); w is East-North-Up with its origin at the
    first packet's position; R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    packets = np.atleast_2d(np.asarray(packets, dtype=np.float64))
    scale = math.cos(packets[0, 0] * math.pi / 180.0)
    origin = None
    poses = np.tile(np.eye(4), (len(packets), 1, 1))
    for i, (lat, lon, alt, roll, pitch, yaw) in enumerate(packets[:, :6]):
        t = np.array([*_mercator(lat, lon, scale), alt])
        if origin is None:
            origin = t
        poses[i, :3, :3] = rotation_rpy(roll, pitch, yaw)
        poses[i, :3, 3] = t - origin
    return poses


def oxts_from_poses(T_w_imu: np.ndarray, lat0: float, lon0: float, alt0: float) -> np.ndarray:
    """Inverse of `oxts_poses`: (N, 6) lat, lon, alt, roll, pitch, yaw of poses in an ENU frame whose origin
    is at (lat0, lon0, alt0). The first pose should sit at that origin for an exact round trip, because
    `oxts_poses` measures from the first packet."""
    scale = math.cos(lat0 * math.pi / 180.0)
    ox, oy = _mercator(lat0, lon0, scale)
    out = np.zeros((len(T_w_imu), 6))
    for i, T in enumerate(np.asarray(T_w_imu, dtype=np.float64)):
        x, y, z = T[:3, 3] + np.array([ox, oy, alt0])
        lon = x * 180.0 / (scale * math.pi * EARTH_RADIUS)
        lat = 360.0 / math.pi * math.atan(math.exp(y / (scale * EARTH_RADIUS))) - 90.0
        R = T[:3, :3]
        pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
        out[i] = lat, lon, z, roll, pitch, yaw
    return out


def camera_odometry(T_w_imu: np.ndarray, T_cam_imu: np.ndarray) -> np.ndarray:
    """Camera poses T_odom_camera (N, 4, 4) with `odom` = the camera frame at the first pose given.

    T_w_cam = T_w_imu T_cam_imu^-1, then T_odom_cam(i) = T_w_cam(0)^-1 T_w_cam(i).
    """
    T_imu_cam = np.linalg.inv(T_cam_imu)
    T_w_cam = np.asarray(T_w_imu) @ T_imu_cam
    return np.linalg.inv(T_w_cam[0]) @ T_w_cam
