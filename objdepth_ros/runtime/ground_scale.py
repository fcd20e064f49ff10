"""Metric scale from the camera's known height above the road (`perception.scale_source: ground`).

A camera on a vehicle sees the road below the horizon at a height it knows: the camera mount
(`camera_mount`, KITTI's 1.65 m by default). Back-projecting DepthNet's depth of the pixels just ahead of the
vehicle (a band at the bottom of the image, central columns) gives their height below the optical centre,
Y = (v - cy) z / fy in the optical frame (y down). On a road that is the mount height; DepthNet's depth is
off by the factor `height / median(Y)`. Unlike the cuboid sources this needs no detection, so it still gives
a scale where ObjectNet sees nothing or invents cars (real frames the synthetic model has never met).

It assumes a camera looking roughly along the road (pitch within a few degrees: each degree of pitch moves a
road pixel 20 m ahead by about 6 % in Y) and that the band is road. A vehicle right in front of the camera
(closer than about 5 m for KITTI's band) would pull the median down and the scale up, so `Perception` passes
the detected objects' 2D boxes, whose pixels are left out; an undetected one is bounded only by
`max_scale_step` and the filter. The band is a fraction of the image, so it holds at any input size.
"""

from __future__ import annotations

import numpy as np

BAND_ROWS = (0.85, 1.0)  # fraction of the image height: the rows just in front of the vehicle
BAND_COLS = (0.3, 0.7)  # fraction of the width: the ego lane, away from parked cars and kerbs
MIN_PIXELS = 50  # fewer valid band pixels than this give no estimate


def road_height(depth: np.ndarray, K: np.ndarray, rows: tuple[float, float] = BAND_ROWS,
                cols: tuple[float, float] = BAND_COLS, exclude: np.ndarray | None = None) -> float | None:
    """Median height below the optical centre (metres, as DepthNet's depth scales it) of the road band.

    `depth` is (h, w) camera z, NaN or <= 0 invalid; `K` its intrinsics; `exclude` (n, 4) boxes (left, top,
    right, bottom) in `depth`'s pixels whose pixels are not road: the detected objects, so that a car
    stopped right ahead (its rear filling the band, predicted at a few metres) does not pass for the road
    and pull the scale up to `max_scale_step`. None when the band has fewer than `MIN_PIXELS` valid pixels
    below the principal point (a band above the horizon is not road) outside those boxes.
    """
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (h, w), got shape {depth.shape}")
    h, w = depth.shape
    r0, r1 = int(rows[0] * h), max(int(rows[1] * h), int(rows[0] * h) + 1)
    c0, c1 = int(cols[0] * w), max(int(cols[1] * w), int(cols[0] * w) + 1)
    v = np.arange(r0, r1, dtype=np.float64)[:, None]
    z = depth[r0:r1, c0:c1]
    below = (v - K[1, 2]) > 0.5  # at least half a pixel below the principal point
    valid = np.isfinite(z) & (z > 0) & below
    if exclude is not None and len(exclude):
        u = np.arange(c0, c1, dtype=np.float64)[None, :]
        for left, top, right, bottom in np.asarray(exclude, dtype=np.float64).reshape(-1, 4):
            valid &= ~((u >= left) & (u <= right) & (v >= top) & (v <= bottom))
    if int(valid.sum()) < MIN_PIXELS:
        return None
    y = (v - K[1, 2]) * z / K[1, 1]
    return float(np.median(y[valid]))


def ground_scale(depth: np.ndarray, K: np.ndarray, camera_height: float,
                 exclude: np.ndarray | None = None) -> float | None:
    """The factor that puts the road band (outside the `exclude` boxes, as `road_height`) at `camera_height`
    metres below the camera, or None (no band)."""
    if camera_height <= 0:
        raise ValueError(f"camera height must be positive, got {camera_height}")
    y = road_height(depth, K, exclude=exclude)
    if y is None or y <= 0:
        return None
    return camera_height / y
