"""Cuboids drawn into a camera image: the 12 edges projected by K (clipped at the near plane), a cross on
the front face, a label with the track id and motion; plus the small drawing primitives the other
pictures share (sub-pixel clipped lines, text on a background)."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from ..class_colours import class_colour
from ..geometry.cuboid import BOX_EDGES, box_corners
from ..records import ObjectBox

GT_COLOUR = (255, 255, 255)  # ground-truth boxes when predictions are drawn too
FONT = cv2.FONT_HERSHEY_SIMPLEX
NEAR_PLANE = 0.1  # metres: cuboid edges are clipped to z >= this before projection
MIN_LABEL_HEIGHT = 14  # pixels: boxes drawn smaller than this get no label


def object_label(obj: ObjectBox) -> str:
    """Label text: track id, then moving/static where the motion is known."""
    motion = {True: " moving", False: " static"}.get(obj.moving, "")
    return f"{obj.track_id}{motion}"


def put_text(img: np.ndarray, text: str, org: tuple[int, int], colour=(255, 255, 255), scale: float = 0.38,
             background: tuple[int, int, int] | None = None) -> None:
    """Text with its baseline at `org`, on a filled background box when `background` is given."""
    (tw, th), base = cv2.getTextSize(text, FONT, scale, 1)
    x, y = int(org[0]), int(org[1])
    if background is not None:
        cv2.rectangle(img, (x - 1, y - th - 2), (x + tw + 1, y + base - 1), background, -1)
    cv2.putText(img, text, (x, y), FONT, scale, colour, 1, cv2.LINE_AA)


def line(img: np.ndarray, a: np.ndarray, b: np.ndarray, colour, thickness: int) -> None:
    """Sub-pixel line between pixel positions a and b, clipped to the image (no int overflow far away)."""
    h, w = img.shape[:2]
    pad = 4 * thickness
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return
    a = np.clip(a, -1e5, 1e5)
    b = np.clip(b, -1e5, 1e5)
    ok, p, q = cv2.clipLine((-pad, -pad, w + 2 * pad, h + 2 * pad),
                            (int(round(a[0])), int(round(a[1]))), (int(round(b[0])), int(round(b[1]))))
    if not ok:
        return
    if abs(a[0]) < 4 * w and abs(a[1]) < 4 * h and abs(b[0]) < 4 * w and abs(b[1]) < 4 * h:
        s = 16  # 4 fractional bits keep the corners where they project
        cv2.line(img, (int(round(a[0] * s)), int(round(a[1] * s))), (int(round(b[0] * s)), int(round(b[1] * s))),
                 colour, thickness, cv2.LINE_8, shift=4)
    else:
        cv2.line(img, p, q, colour, thickness, cv2.LINE_8)


def _clip_edge(p: np.ndarray, q: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of the 3D segment p-q in front of the plane z = near, or None."""
    if p[2] < near and q[2] < near:
        return None
    if p[2] < near or q[2] < near:
        t = (near - p[2]) / (q[2] - p[2])
        cut = p + t * (q - p)
        return (cut, q) if p[2] < near else (p, cut)
    return p, q


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    cam = points @ np.asarray(K, dtype=np.float64).T
    return cam[..., :2] / cam[..., 2:3]


def draw_cuboids(image: np.ndarray, objects: Sequence[ObjectBox], K: np.ndarray, *,
                 colour: tuple[int, int, int] | None = None, thickness: int = 2, labels: bool = True) -> np.ndarray:
    """A copy of `image` (H, W, 3) uint8 RGB with the 12 edges of each cuboid projected by K.

    Colour by class unless `colour` is given; the front face (+x, the length axis) carries a cross; the label
    (track id, moving/static) sits above the box. Edges behind the camera are clipped at z = 0.1 m.
    """
    out = np.ascontiguousarray(np.array(image, dtype=np.uint8, copy=True))
    for obj in objects:
        corners = box_corners(obj.center, obj.size, obj.rotation_y)
        c = colour or class_colour(obj.class_name)
        drawn = []
        front = [(0, 5), (1, 4)]
        for k, (i, j) in enumerate([*BOX_EDGES.tolist(), *front]):
            seg = _clip_edge(corners[i], corners[j], NEAR_PLANE)
            if seg is None:
                continue
            uv = _project(np.stack(seg), K)
            line(out, uv[0], uv[1], c, thickness if k < len(BOX_EDGES) else 1)
            drawn.append(uv)
        if labels and drawn:
            uv = np.concatenate(drawn)
            left, top = float(uv[:, 0].min()), float(uv[:, 1].min())
            h, w = out.shape[:2]
            tall = uv[:, 1].max() - top >= MIN_LABEL_HEIGHT  # far-away boxes stay unlabelled (clutter)
            if tall and -w < left < w and 0 < top < h + 8:
                put_text(out, object_label(obj), (max(left, 0), top - 3), c, background=(0, 0, 0))
    return out
