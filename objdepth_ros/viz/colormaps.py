"""Colour maps: metric depth (inverse depth on magma, near = warm), signed relative error (diverging), and
colour bars for legends. `colorize_depth` is the image the node publishes on ~/depth_colormap."""

from __future__ import annotations

from functools import cache

import cv2
import numpy as np


def colorize_depth(depth: np.ndarray, max_depth: float = 80.0) -> np.ndarray:
    """(h, w, 3) uint8 RGB rendering of metric depth: inverse depth on the magma colormap (near = warm).

    The inverse depth runs from 1 / max_depth (black end) to its 95th percentile in the frame (interpolated
    between the two neighbouring ranks, as `np.percentile` does by default). NaN, infinite and non-positive
    depth render black. The node publishes this every frame someone views it, so it is kept to a few passes
    over the image: one partition for the percentile (np.percentile's own overhead was 0.1 ms at 192x64) and a
    cached lookup table for the colours (cv2.applyColorMap rebuilds its table on every call, 0.4 ms).
    """
    depth = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    inv = np.zeros_like(depth)
    np.divide(1.0, np.maximum(depth, 1e-3), out=inv, where=valid)
    lo = 1.0 / max_depth
    hi = 1.0
    if valid.any():
        values = inv[valid]
        rank = 0.95 * (values.size - 1)
        below = int(rank)
        above = min(below + 1, values.size - 1)
        ordered = np.partition(values, (below, above))
        hi = float(ordered[below] + (rank - below) * (ordered[above] - ordered[below]))
    scaled = np.clip((inv - lo) * (255.0 / max(hi - lo, 1e-6)), 0.0, 255.0).astype(np.uint8)
    rgb = np.take(_magma_rgb(), scaled, axis=0)
    rgb[~valid] = 0
    return rgb


@cache
def _magma_rgb() -> np.ndarray:
    """(256, 3) uint8 RGB of OpenCV's magma colormap, entry i for the 8-bit value i."""
    return np.ascontiguousarray(cv2.applyColorMap(np.arange(256, dtype=np.uint8)[None], cv2.COLORMAP_MAGMA)[0, :, ::-1])


@cache
def depth_lut(max_depth: float = 80.0) -> np.ndarray:
    """(256, 3) RGB of `colorize_depth` from far (max_depth, left) to near (1 m, right), for colour bars."""
    inv = np.linspace(1.0 / max_depth, 1.0, 256, dtype=np.float32)
    return colorize_depth(1.0 / inv[None], max_depth)[0]


@cache
def error_lut() -> np.ndarray:
    """(256, 3) RGB of the diverging map of `colorize_error` (matplotlib's RdBu_r)."""
    from matplotlib import colormaps  # imported on use: the node imports this module for colorize_depth

    return (colormaps["RdBu_r"](np.linspace(0, 1, 256))[:, :3] * 255).astype(np.uint8)


def colorize_error(rel: np.ndarray, max_rel: float = 0.5) -> np.ndarray:
    """(H, W, 3) RGB of a signed relative error on a diverging map: blue = predicted too near, white = right,
    red = too far, saturating at +-max_rel; NaN (no ground truth) is black."""
    rel = np.asarray(rel, dtype=np.float32)
    valid = np.isfinite(rel)
    idx = np.clip((np.nan_to_num(rel) / max_rel + 1) / 2 * 255, 0, 255).round().astype(np.uint8)
    rgb = error_lut()[idx]
    rgb[~valid] = 0
    return rgb


def colour_bar(width: int, height: int, lut: np.ndarray) -> np.ndarray:
    """A horizontal (height, width, 3) strip of a 256-entry RGB lookup table, low values on the left."""
    idx = np.linspace(0, 255, max(width, 1)).round().astype(int)
    return np.repeat(lut[idx][None], max(height, 1), axis=0)
