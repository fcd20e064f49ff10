"""The bird's-eye view: box footprints, camera paths and the field of view around the current camera
(x right, z up the picture)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..class_colours import class_colour
from ..geometry.cuboid import box_corners
from ..records import ObjectBox
from .cuboids import GT_COLOUR, line, put_text

PRED_PATH_COLOUR = (0, 230, 230)
GT_PATH_COLOUR = (235, 235, 235)


def _relative_path(poses: Sequence[np.ndarray]) -> np.ndarray:
    """(N, 2) positions (x, z) of past camera poses in the newest camera's frame."""
    P = np.asarray(poses, dtype=np.float64)
    rel = np.linalg.inv(P[-1]) @ P
    return rel[:, [0, 2], 3]


@dataclass
class BevView:
    """Extent of the bird's-eye view in the current camera frame: x in [-lateral, lateral], z in [-back, forward]."""

    forward: float = 50.0
    back: float = 25.0
    lateral: float = 20.0
    grid: float = 10.0


def birds_eye_view(height: int, *, pred_objects: Sequence[ObjectBox] = (), gt_objects: Sequence[ObjectBox] = (),
                   pred_path: Sequence[np.ndarray] = (), gt_path: Sequence[np.ndarray] = (),
                   K: np.ndarray | None = None, image_width: int | None = None, view: BevView | None = None,
                   gt_colour: tuple[int, int, int] | None = GT_COLOUR) -> np.ndarray:
    """Top view (x right, z up the picture) around the camera: box footprints (predictions by class, ground
    truth thin in `gt_colour`, or by class when it is None), camera paths so far (T_odom_camera, newest last),
    the field of view when K is given; a dot marks moving objects."""
    view = view or BevView()
    ppm = height / (view.forward + view.back)
    width = max(int(round(2 * view.lateral * ppm)), 8)
    img = np.full((height, width, 3), 18, np.uint8)

    def px(xz: np.ndarray) -> np.ndarray:
        xz = np.asarray(xz, dtype=np.float64).reshape(-1, 2)
        return np.stack([(xz[:, 0] + view.lateral) * ppm, (view.forward - xz[:, 1]) * ppm], 1)

    for z in np.arange(-np.floor(view.back / view.grid) * view.grid, view.forward + 1e-9, view.grid):
        v = int(round(px([[0, z]])[0, 1]))
        cv2.line(img, (0, v), (width - 1, v), (45, 45, 45) if z else (80, 80, 80), 1)
        if z > 0:
            put_text(img, f"{z:g} m", (2, v - 2), (120, 120, 120), 0.3)
    for x in np.arange(-np.floor(view.lateral / view.grid) * view.grid, view.lateral + 1e-9, view.grid):
        u = int(round(px([[x, 0]])[0, 0]))
        cv2.line(img, (u, 0), (u, height - 1), (45, 45, 45) if x else (80, 80, 80), 1)
    if K is not None and image_width is not None:
        for u in (0.0, image_width - 1.0):
            ray = (u - K[0, 2]) / K[0, 0]
            line(img, px([[0, 0]])[0], px([[ray * view.forward, view.forward]])[0], (70, 70, 110), 1)
    for path, colour in ((gt_path, GT_PATH_COLOUR), (pred_path, PRED_PATH_COLOUR)):
        if len(path) >= 2:
            pts = px(_relative_path(path))
            for a, b in zip(pts[:-1], pts[1:]):
                line(img, a, b, colour, 2)
    for objects, gt in ((gt_objects, True), (pred_objects, False)):
        for obj in objects:
            foot = px(box_corners(obj.center, obj.size, obj.rotation_y)[:4, [0, 2]])
            thin = gt and gt_colour is not None
            colour = gt_colour if thin else class_colour(obj.class_name)
            for i in range(4):
                line(img, foot[i], foot[(i + 1) % 4], colour, 1 if thin else 2)
            if not thin and obj.moving:
                centre = foot.mean(0)
                cv2.circle(img, (int(round(centre[0])), int(round(centre[1]))), 2, colour, -1)
    legend = [(name, c) for name, c, path in (("gt path", GT_PATH_COLOUR, gt_path), ("pred path", PRED_PATH_COLOUR,
                                                                                     pred_path)) if len(path) >= 2]
    for k, (name, c) in enumerate(legend):
        put_text(img, name, (3, height - 4 - 11 * k), c, 0.32)
    ego = px([[0, 0]])[0]
    tri = np.array([[ego[0], ego[1] - 6], [ego[0] - 4, ego[1] + 3], [ego[0] + 4, ego[1] + 3]], np.int32)
    cv2.fillPoly(img, [tri], (255, 60, 60))
    return img
