"""Velodyne scans and their projection into a camera as sparse depth (the Eigen / Monodepth2 protocol).

Conventions as `kitti.files` says: rectified camera frames, geometric box centres, proper R_y, integer
nanoseconds; errors are `KittiFormatError` naming the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .files import KittiFormatError


def read_velodyne(path: Path | str) -> np.ndarray:
    """Velodyne scan (N, 4) float32: x, y, z (metres, velodyne frame), reflectance."""
    path = Path(path)
    if not path.is_file():
        raise KittiFormatError(path, "file is missing")
    size = path.stat().st_size  # before reading: np.fromfile drops a trailing partial float silently
    if size % 16:
        raise KittiFormatError(path, f"size {size} bytes is not a whole number of 16-byte points")
    return np.fromfile(path, dtype=np.float32).reshape(-1, 4)


def lidar_depth_map(
    points: np.ndarray,
    P_velo_to_image: np.ndarray,
    size: tuple[int, int],
    velodyne_depth: bool = False,
    eigen_pixel_shift: bool = True,
) -> np.ndarray:
    """Sparse depth (H, W) float32, NaN where no point lands: Monodepth2's `generate_depth_map` protocol.

    Points with velodyne x < 0 are dropped, the rest projected with `P_velo_to_image`; pixel indices are
    `round(u) - 1, round(v) - 1` when `eigen_pixel_shift` (the KITTI MATLAB convention that the Eigen ground
    truth follows), `round(u), round(v)` otherwise; the nearest point wins a pixel. The value is the camera z
    (this project's convention) or, with `velodyne_depth`, the velodyne x that Monodepth2's exported
    `gt_depths.npz` holds (`vel_depth=True`). Deviations from Monodepth2: points behind the camera plane
    (z <= 0) are dropped instead of being projected through the centre, and duplicates are resolved per
    pixel exactly (Monodepth2's `sub2ind` also merges the last column of a row with the first of the next,
    nianticlabs/monodepth2#506).
    """
    w, h = size
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    pts = pts[pts[:, 0] >= 0]
    proj = pts @ P_velo_to_image[:, :3].T + P_velo_to_image[:, 3]
    z = proj[:, 2]
    front = z > 0
    proj, z, pts = proj[front], z[front], pts[front]
    value = pts[:, 0] if velodyne_depth else z
    shift = 1 if eigen_pixel_shift else 0
    col = np.round(proj[:, 0] / z) - shift
    row = np.round(proj[:, 1] / z) - shift
    inside = (col >= 0) & (row >= 0) & (col < w) & (row < h)
    index = row[inside].astype(np.int64) * w + col[inside].astype(np.int64)
    value = value[inside]
    order = np.lexsort((value, index))  # by pixel, nearest first
    index, value = index[order], value[order]
    first = np.ones(len(index), dtype=bool)
    first[1:] = index[1:] != index[:-1]
    depth = np.full(h * w, np.nan, dtype=np.float32)
    depth[index[first]] = value[first]
    return depth.reshape(h, w)
