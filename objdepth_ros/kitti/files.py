"""Readers for the published KITTI file formats (raw drives and the object benchmark), written from the devkits:
`kitti.calib`, `kitti.oxts`, `kitti.lidar`, `kitti.tracklets`, `kitti.labels`.

Everything returns plain NumPy arrays or the shared `ObjectBox` records, in this project's conventions: the
camera frame of camera N is its *rectified* frame (x right, y down, z forward, origin at camera N's centre),
boxes have geometric centres and the proper R_y, timestamps are integer nanoseconds. Each reader raises
`KittiFormatError` naming the file and what is wrong in it, so a converter can report a broken drive by
name and move on.

Frames used below (KITTI devkit): velodyne x forward, y left, z up; IMU/GPS (OXTS) x forward, y left, z up;
camera 0 (unrectified) is the reference of `calib_velo_to_cam.txt`; `R_rect_00` rotates it into the rectified
reference frame; `P_rect_0N = K_N [I | t_N]` projects rectified-reference points into camera N's image, so
camera N's frame is the rectified reference shifted by `t_N = K_N^-1 P_rect_0N[:, 3]` (exact; pykitti keeps
only the x part).

This module: the error every reader raises and the text-file reading they share.
"""

from __future__ import annotations

from pathlib import Path


class KittiFormatError(ValueError):
    """A KITTI file is missing or malformed; the message names the file and the problem."""

    def __init__(self, path: Path | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


def read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise KittiFormatError(path, "file is missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KittiFormatError(path, f"cannot be read as text ({exc})") from None
