"""KITTI calibration files (raw drives: cam_to_cam, velo_to_cam, imu_to_velo) and timestamp files.

Conventions as `kitti.files` says: rectified camera frames, geometric box centres, proper R_y, integer
nanoseconds; errors are `KittiFormatError` naming the file.
"""

from __future__ import annotations

import calendar
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from .files import KittiFormatError, read_text


def read_calib_file(path: Path | str) -> dict[str, np.ndarray | str]:
    """`key: values` lines of a KITTI calibration file; numeric values as float64 arrays, others as text."""
    path = Path(path)
    text = read_text(path)
    data: dict[str, np.ndarray | str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise KittiFormatError(path, f"line {number} is not 'key: values': {line[:60]!r}")
        try:
            data[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            data[key.strip()] = value.strip()  # calib_time and other dates
    return data


def calib_matrix(data: dict, key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    if key not in data:
        raise KittiFormatError(path, f"missing key {key!r}")
    value = data[key]
    if not isinstance(value, np.ndarray) or value.size != shape[0] * shape[1]:
        got = value.size if isinstance(value, np.ndarray) else repr(value)
        raise KittiFormatError(path, f"{key} needs {shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), got {got}")
    if not np.all(np.isfinite(value)):
        raise KittiFormatError(path, f"{key} has non-finite values")
    return value.reshape(shape)


def read_rigid_calib(path: Path | str) -> np.ndarray:
    """4x4 transform [R | T] of `calib_velo_to_cam.txt` / `calib_imu_to_velo.txt` (maps source to target)."""
    path = Path(path)
    data = read_calib_file(path)
    T = np.eye(4)
    T[:3, :3] = calib_matrix(data, "R", (3, 3), path)
    T[:3, 3] = calib_matrix(data, "T", (3, 1), path)[:, 0]
    return T


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """The rigid transform closest to T (rotation projected onto SO(3) by SVD), for pose chains.

    KITTI prints rotations with 7 digits, so they are orthonormal only to ~1e-6; camera poses built through
    them must stay proper SE(3).
    """
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1.0, 1.0, -1.0]) @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


@dataclass
class RawCalibration:
    """The calibration of one KITTI raw recording day (the three `calib_*.txt` of `YYYY_MM_DD/`)."""

    P_rect: dict[int, np.ndarray]  # camera -> (3, 4) P_rect_0N
    S_rect: dict[int, tuple[int, int]]  # camera -> rectified image (width, height)
    R_rect_00: np.ndarray  # (3, 3)
    T_cam0_velo: np.ndarray  # (4, 4) velodyne -> unrectified camera 0, as printed
    T_velo_imu: np.ndarray  # (4, 4) IMU -> velodyne, as printed

    def K(self, camera: int) -> np.ndarray:
        """Intrinsics (3, 3) of camera N's rectified image."""
        return self._P(camera)[:, :3].copy()

    def rect_to_camera(self, camera: int) -> np.ndarray:
        """4x4 translation from the rectified reference frame to camera N's frame: t_N = K^-1 P_rect[:, 3]."""
        P = self._P(camera)
        T = np.eye(4)
        T[:3, 3] = np.linalg.solve(P[:, :3], P[:, 3])
        return T

    def T_cam_velo(self, camera: int) -> np.ndarray:
        """4x4 velodyne -> camera N, from the printed matrices (used for lidar points and boxes)."""
        R = np.eye(4)
        R[:3, :3] = self.R_rect_00
        return self.rect_to_camera(camera) @ R @ self.T_cam0_velo

    def P_velo_to_image(self, camera: int) -> np.ndarray:
        """3x4 projection of velodyne points into camera N's image, as Monodepth2's generate_depth_map."""
        R = np.eye(4)
        R[:3, :3] = self.R_rect_00
        return self._P(camera) @ R @ self.T_cam0_velo

    def T_cam_imu(self, camera: int) -> np.ndarray:
        """Rigid 4x4 IMU -> camera N (imu -> velo -> cam chain, rotation made exactly orthonormal)."""
        return nearest_rigid(self.T_cam_velo(camera) @ self.T_velo_imu)

    def _P(self, camera: int) -> np.ndarray:
        if camera not in self.P_rect:
            raise KeyError(f"calibration has no P_rect_0{camera}; cameras present: {sorted(self.P_rect)}")
        return self.P_rect[camera]


def read_raw_calibration(date_dir: Path | str) -> RawCalibration:
    """Read `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt` and `calib_imu_to_velo.txt` of a recording day."""
    date_dir = Path(date_dir)
    cam_path = date_dir / "calib_cam_to_cam.txt"
    cam = read_calib_file(cam_path)
    P_rect, S_rect = {}, {}
    for n in range(4):
        if f"P_rect_0{n}" not in cam:
            continue
        P_rect[n] = calib_matrix(cam, f"P_rect_0{n}", (3, 4), cam_path)
        w, h = calib_matrix(cam, f"S_rect_0{n}", (1, 2), cam_path)[0]
        if w <= 0 or h <= 0 or w != int(w) or h != int(h):
            raise KittiFormatError(cam_path, f"S_rect_0{n} must be two positive integers, got {w} {h}")
        S_rect[n] = (int(w), int(h))
        if abs(np.linalg.det(P_rect[n][:, :3])) < 1e-9:
            raise KittiFormatError(cam_path, f"P_rect_0{n} has a singular 3x3 part")
    if not P_rect:
        raise KittiFormatError(cam_path, "no P_rect_0N entries")
    return RawCalibration(
        P_rect=P_rect,
        S_rect=S_rect,
        R_rect_00=calib_matrix(cam, "R_rect_00", (3, 3), cam_path),
        T_cam0_velo=read_rigid_calib(date_dir / "calib_velo_to_cam.txt"),
        T_velo_imu=read_rigid_calib(date_dir / "calib_imu_to_velo.txt"),
    )



_STAMP = re.compile(r"^(\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2})(?:\.(\d{1,9}))?$")


def parse_timestamp(text: str) -> int:
    """Nanoseconds since the Unix epoch of a KITTI stamp `2011-09-26 13:02:25.961661696` (treated as UTC).

    Exact integer arithmetic: the 9 fractional digits are kept (float seconds would lose the last ones).
    """
    m = _STAMP.match(text.strip())
    if not m:
        raise ValueError(f"not a KITTI timestamp 'YYYY-MM-DD HH:MM:SS.fffffffff': {text.strip()[:40]!r}")
    seconds = calendar.timegm(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S").timetuple())
    fraction = int((m.group(2) or "0").ljust(9, "0"))
    return seconds * 1_000_000_000 + fraction


def format_timestamp(stamp_ns: int) -> str:
    """KITTI stamp text (UTC, 9 fractional digits) of integer nanoseconds; inverse of `parse_timestamp`."""
    seconds, fraction = divmod(int(stamp_ns), 1_000_000_000)
    return datetime.fromtimestamp(seconds, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S") + f".{fraction:09d}"


def read_timestamps(path: Path | str) -> np.ndarray:
    """Integer nanosecond stamps (int64) of a `timestamps.txt`, one per non-empty line."""
    path = Path(path)
    stamps = []
    for number, line in enumerate(read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        try:
            stamps.append(parse_timestamp(line))
        except ValueError as exc:
            raise KittiFormatError(path, f"line {number}: {exc}") from None
    return np.array(stamps, dtype=np.int64)
