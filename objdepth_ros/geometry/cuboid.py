"""Cuboids in the KITTI convention and their object-to-camera poses.

Functions take NumPy arrays or torch tensors (batched over leading dimensions) and return the same kind,
so the data layer (NumPy records) and the training losses (differentiable tensors) share one definition.
"""

from __future__ import annotations

import numpy as np
import torch

Array = np.ndarray | torch.Tensor


def _xp(x: Array):
    return torch if isinstance(x, torch.Tensor) else np


def rotation_y(angle: Array | float) -> Array:
    """Proper rotation about y (KITTI rotation_y): [[c, 0, s], [0, 1, 0], [-s, 0, c]], shape (..., 3, 3).

    The paper prints `sin` with a + sign in both places, which is not a rotation (det = cos 2a).
    """
    if not isinstance(angle, torch.Tensor):
        angle = np.asarray(angle, dtype=np.float64)
    xp = _xp(angle)
    c, s = xp.cos(angle), xp.sin(angle)
    one, zero = xp.ones_like(c), xp.zeros_like(c)
    rows = [xp.stack([c, zero, s], -1), xp.stack([zero, one, zero], -1), xp.stack([-s, zero, c], -1)]
    return xp.stack(rows, -2)


def object_pose(center: Array, rotation_y_: Array | float) -> Array:
    """Object-to-camera poses L = [R_y(ry) | c] (..., 4, 4) from geometric centres (..., 3) and ry (...).

    Differentiable in both arguments for torch inputs (the losses optimise ObjectNet through it).
    """
    if not isinstance(center, torch.Tensor) and not isinstance(rotation_y_, torch.Tensor):
        center = np.asarray(center, dtype=np.float64)
    elif not isinstance(center, torch.Tensor):
        center = torch.as_tensor(center, dtype=rotation_y_.dtype, device=rotation_y_.device)
    elif not isinstance(rotation_y_, torch.Tensor):
        rotation_y_ = torch.as_tensor(rotation_y_, dtype=center.dtype, device=center.device)
    if center.shape[-1] != 3:
        raise ValueError(f"center must have shape (..., 3), got {tuple(center.shape)}")
    xp = _xp(center)
    R = rotation_y(rotation_y_)
    lead = np.broadcast_shapes(tuple(R.shape[:-2]), tuple(center.shape[:-1]))
    R = xp.broadcast_to(R, (*lead, 3, 3))
    top = xp.concatenate([R, xp.broadcast_to(center, (*lead, 3))[..., None]], -1)
    bottom = xp.zeros((*lead, 1, 4), dtype=top.dtype)
    if xp is torch:
        bottom = bottom.to(top.device)
    bottom[..., 0, 3] = 1
    return xp.concatenate([top, bottom], -2)


def pose_center_rotation_y(L: Array) -> tuple[Array, Array]:
    """Inverse of `object_pose`: (centre (..., 3), rotation_y (...) in (-pi, pi]) of poses (..., 4, 4).

    Assumes L rotates about y only (as every cuboid pose here does).
    """
    xp = _xp(L)
    return L[..., :3, 3], xp.arctan2(L[..., 0, 2], L[..., 0, 0])


def center_from_kitti_location(location: Array, size: Array) -> Array:
    """Geometric box centre from a KITTI `location` (bottom-face centre); size is (l, h, w) (..., 3)."""
    xp = _xp(location)
    offset = xp.stack([xp.zeros_like(size[..., 1]), size[..., 1] / 2, xp.zeros_like(size[..., 1])], -1)
    return location - offset


def kitti_location_from_center(center: Array, size: Array) -> Array:
    """KITTI `location` (bottom-face centre: y points down, so centre + h/2) from the geometric centre."""
    xp = _xp(center)
    offset = xp.stack([xp.zeros_like(size[..., 1]), size[..., 1] / 2, xp.zeros_like(size[..., 1])], -1)
    return center + offset


def pose_from_kitti_label(location: Array, size: Array, rotation_y_: Array | float) -> Array:
    """Object pose L (..., 4, 4) from KITTI label fields: location (..., 3), size (l, h, w) (..., 3), ry.

    KITTI label files list the dimensions as h, w, l; reorder them to (l, h, w) before calling.
    """
    return object_pose(center_from_kitti_location(location, size), rotation_y_)


def kitti_label_from_pose(L: Array, size: Array) -> tuple[Array, Array]:
    """KITTI (location (..., 3), rotation_y (...)) of an object pose L and its size (l, h, w)."""
    center, ry = pose_center_rotation_y(L)
    return kitti_location_from_center(center, size), ry


# Corner signs in the object frame, in units of half the size (l/2, h/2, w/2). KITTI devkit order:
# 0-3 the bottom face (y = +h/2, y points down), 4-7 the top face (y = -h/2) above 0-3 in the same order;
# around each face the (x, z) signs are (+, +), (+, -), (-, -), (-, +); +x is the object's front (length l).
BOX_CORNER_SIGNS = np.array(
    [[1, 1, 1], [1, 1, -1], [-1, 1, -1], [-1, 1, 1], [1, -1, 1], [1, -1, -1], [-1, -1, -1], [-1, -1, 1]],
    dtype=np.float64,
)

# The 12 edges of a box as corner-index pairs: bottom ring, top ring, then the four verticals.
BOX_EDGES = np.array(
    [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]],
    dtype=np.int64,
)


def box_corners(center: Array, size: Array, rotation_y_: Array | float) -> Array:
    """Camera-frame corners (..., 8, 3) of boxes with geometric centres (..., 3), sizes (l, h, w) (..., 3), ry (...).

    Corner order is `BOX_CORNER_SIGNS` (KITTI devkit order). Differentiable for torch inputs.
    """
    is_torch = any(isinstance(a, torch.Tensor) for a in (center, size, rotation_y_))
    if is_torch:
        ref = next(a for a in (center, size, rotation_y_) if isinstance(a, torch.Tensor))
        center, size, rotation_y_ = (torch.as_tensor(a, dtype=ref.dtype, device=ref.device)
                                     for a in (center, size, rotation_y_))
        signs = torch.as_tensor(BOX_CORNER_SIGNS, dtype=ref.dtype, device=ref.device)
    else:
        center, size, rotation_y_ = (np.asarray(a, dtype=np.float64) for a in (center, size, rotation_y_))
        signs = BOX_CORNER_SIGNS
    if center.shape[-1] != 3 or size.shape[-1] != 3:
        raise ValueError(f"center and size must have shape (..., 3), got {tuple(center.shape)}, {tuple(size.shape)}")
    local = signs * (size[..., None, :] / 2)  # (..., 8, 3)
    R = rotation_y(rotation_y_)
    return local @ R.swapaxes(-1, -2) + center[..., None, :]


def project_points(points: Array, K: Array) -> Array:
    """Pixel coordinates (..., N, 2) of camera-frame points (..., N, 3) under intrinsics K (..., 3, 3).

    No clipping: points with z <= 0 (behind the camera) give meaningless pixels; check `points[..., 2]`.
    """
    if isinstance(points, torch.Tensor):
        K = torch.as_tensor(K, dtype=points.dtype, device=points.device)
    else:
        points, K = np.asarray(points, dtype=np.float64), np.asarray(K, dtype=np.float64)
    if points.shape[-1] != 3 or tuple(K.shape[-2:]) != (3, 3):
        raise ValueError(f"points must be (..., N, 3) and K (..., 3, 3), got {tuple(points.shape)}, {tuple(K.shape)}")
    cam = points @ K.swapaxes(-1, -2)
    return cam[..., :2] / cam[..., 2:3]
