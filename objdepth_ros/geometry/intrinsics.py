"""Resizing intrinsics, for NumPy arrays and torch tensors alike, without importing torch (bag tools stay light)."""

from __future__ import annotations

from typing import Any

import numpy as np


def scale_intrinsics(K: Any, sx: float, sy: float) -> Any:
    """Intrinsics of an image resized by (sx, sy): fx, cx scale by sx; fy, cy by sy (no half-pixel shift).

    This is ROS image_proc's convention (and Monodepth2's); `K` is (..., 3, 3), a NumPy array (float64 out)
    or a torch tensor (same dtype and device out).
    """
    S = np.diag([sx, sy, 1.0])
    if hasattr(K, "new_tensor"):  # a torch tensor
        return K.new_tensor(S) @ K
    return S @ np.asarray(K, dtype=np.float64)
