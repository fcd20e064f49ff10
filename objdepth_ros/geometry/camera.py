"""Pinhole cameras: intrinsics and their rescaling.

Functions take NumPy arrays or torch tensors (batched over leading dimensions) and return the same kind.
"""

from __future__ import annotations

import numpy as np
import torch

Array = np.ndarray | torch.Tensor


def scale_intrinsics(K: Array, sx: float, sy: float) -> Array:
    """Intrinsics of an image resized by (sx, sy): fx, cx scale by sx; fy, cy by sy (no half-pixel shift).

    This is ROS image_proc's convention (and Monodepth2's); `K` is (..., 3, 3).
    """
    S = np.diag([sx, sy, 1.0])
    if isinstance(K, torch.Tensor):
        return torch.as_tensor(S, dtype=K.dtype, device=K.device) @ K
    return S @ np.asarray(K, dtype=np.float64)
