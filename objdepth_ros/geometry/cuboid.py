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
