"""Angle wrapping, for floats, NumPy arrays and torch tensors alike (no torch import: the KITTI readers use
it without torch)."""

from __future__ import annotations

import math


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi): a float for a float, an array for an array, a tensor for a tensor."""
    return (a + math.pi) % (2 * math.pi) - math.pi
