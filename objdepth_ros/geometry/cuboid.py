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
