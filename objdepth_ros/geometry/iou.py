"""Box overlaps as the KITTI object benchmark computes them: 2D, bird's-eye view (rotated) and 3D.

Conventions (camera optical frame, x right, y down, z forward):

- 2D boxes are (left, top, right, bottom) in pixels; areas are continuous, `(right - left) * (bottom - top)`,
  with no +1, as in the devkit's `boxoverlap` and the Python port's `image_box_overlap`.
- BEV boxes are (x, z, l, w, ry): the centre in the x-z plane, length along the object's x axis, width along
  its z axis, and KITTI rotation_y. A corner (dx, dz) = (+-l/2, +-w/2) lies at
  (x, z) + [[cos ry, sin ry], [-sin ry, cos ry]] (dx, dz), the devkit's `toPolygon`. This is exactly the
  x and z rows of `geometry.cuboid.rotation_y(ry)` applied to the object point (dx, 0, dz), so a BEV box is
  the top view of the cuboid `ObjectBox.pose()` describes.
- 3D boxes are (x, y, z, l, h, w, ry) with (x, y, z) the GEOMETRIC centre (`ObjectBox.center`, not KITTI's
  bottom-face `location`): the box spans y in [y - h/2, y + h/2]. The 3D overlap is the BEV intersection area
  times the y overlap, over `vol_a + vol_b - intersection`, as in the devkit.

The BEV intersection is exact: the intersection of two convex quadrilaterals is the convex polygon whose
vertices are the corners of each box inside the other plus the edge-edge crossings; its area follows from
ordering those points by angle around their mean (which lies inside the polygon) and the shoelace formula.
Everything is vectorised in NumPy over box pairs.
"""

from __future__ import annotations

import numpy as np
import torch

Array = np.ndarray | torch.Tensor

# Tolerance (m^2 for cross products, unitless for edge parameters) for points on an edge: boundary points
# count as inside, so identical and touching boxes give their exact areas.
_EPS = 1e-9
# Pairs per vectorised chunk: bounds temporary memory to about 40 MB.
_CHUNK = 50_000


def _check(boxes: Array, cols: int, name: str) -> Array:
    if boxes.ndim != 2 or boxes.shape[1] != cols:
        raise ValueError(f"{name}: expected boxes of shape (N, {cols}), got {tuple(boxes.shape)}")
    return boxes


def box_intersection_2d(a: Array, b: Array) -> Array:
    """Intersection areas (N, M) of axis-aligned boxes a (N, 4) and b (M, 4), NumPy or torch."""
    _check(a, 4, "box_intersection_2d a")
    _check(b, 4, "box_intersection_2d b")
    if isinstance(a, torch.Tensor):
        b = torch.as_tensor(b, dtype=a.dtype, device=a.device)
        iw = (torch.minimum(a[:, None, 2], b[None, :, 2]) - torch.maximum(a[:, None, 0], b[None, :, 0])).clamp(min=0)
        ih = (torch.minimum(a[:, None, 3], b[None, :, 3]) - torch.maximum(a[:, None, 1], b[None, :, 1])).clamp(min=0)
        return iw * ih
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    return iw * ih


def iou_2d(a: Array, b: Array) -> Array:
    """IoU (N, M) of axis-aligned boxes a (N, 4) and b (M, 4) (left, top, right, bottom), NumPy or torch."""
    inter = box_intersection_2d(a, b)
    if isinstance(a, torch.Tensor):
        b = torch.as_tensor(b, dtype=a.dtype, device=a.device)
    else:
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    if isinstance(inter, torch.Tensor):
        return torch.where(inter > 0, inter / union.clamp(min=1e-12), torch.zeros_like(inter))
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=inter > 0)
    return out


def iou_2d_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (P,) of aligned pairs a[i], b[i] of axis-aligned (left, top, right, bottom) boxes."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    _check(a, 4, "iou_2d_pairs a")
    _check(b, 4, "iou_2d_pairs b")
    iw = np.clip(np.minimum(a[:, 2], b[:, 2]) - np.maximum(a[:, 0], b[:, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, 3], b[:, 3]) - np.maximum(a[:, 1], b[:, 1]), 0, None)
    inter = iw * ih
    union = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]) + (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) - inter
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=inter > 0)
    return out


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners (N, 4, 2) in the x-z plane of BEV boxes (N, 5) = (x, z, l, w, ry), devkit `toPolygon` order."""
    boxes = np.asarray(boxes, dtype=np.float64)
    _check(boxes, 5, "bev_corners")
    half_l, half_w = boxes[:, 2:3] / 2.0, boxes[:, 3:4] / 2.0
    dx = np.concatenate([half_l, half_l, -half_l, -half_l], 1)
    dz = np.concatenate([half_w, -half_w, -half_w, half_w], 1)
    c, s = np.cos(boxes[:, 4:5]), np.sin(boxes[:, 4:5])
    x = boxes[:, 0:1] + c * dx + s * dz
    z = boxes[:, 1:2] - s * dx + c * dz
    return np.stack([x, z], -1)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _inside(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Whether points (P, K, 2) lie in (or on) the convex quadrilaterals poly (P, 4, 2)."""
    edges = np.roll(poly, -1, axis=1) - poly  # (P, 4, 2)
    orient = np.sign(_cross(edges[:, 0], edges[:, 1]))[:, None, None]  # +1 counter-clockwise, -1 clockwise
    side = _cross(edges[:, None, :, :], points[:, :, None, :] - poly[:, None, :, :])  # (P, K, 4)
    return np.all(orient * side >= -_EPS, axis=-1)


def _polygon_intersection_area(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Exact intersection areas (P,) of convex quadrilaterals pa, pb (P, 4, 2)."""
    origin = pa.mean(axis=1, keepdims=True)  # work near zero for precision
    pa, pb = pa - origin, pb - origin
    # edge-edge crossings: a_i + t (a_{i+1} - a_i) = b_j + u (b_{j+1} - b_j), 0 <= t, u <= 1
    ra = (np.roll(pa, -1, axis=1) - pa)[:, :, None, :]  # (P, 4, 1, 2)
    rb = (np.roll(pb, -1, axis=1) - pb)[:, None, :, :]  # (P, 1, 4, 2)
    d = pb[:, None, :, :] - pa[:, :, None, :]  # (P, 4, 4, 2)
    denom = _cross(ra, rb)
    parallel = np.abs(denom) < _EPS
    safe = np.where(parallel, 1.0, denom)
    t = _cross(d, rb) / safe
    u = _cross(d, ra) / safe
    hit = ~parallel & (t >= -_EPS) & (t <= 1 + _EPS) & (u >= -_EPS) & (u <= 1 + _EPS)
    crossings = (pa[:, :, None, :] + t[..., None] * ra).reshape(len(pa), 16, 2)
    pts = np.concatenate([pa, pb, crossings], axis=1)  # (P, 24, 2)
    valid = np.concatenate([_inside(pa, pb), _inside(pb, pa), hit.reshape(len(pa), 16)], axis=1)
    count = valid.sum(axis=1)
    centre = (pts * valid[..., None]).sum(axis=1) / np.maximum(count, 1)[:, None]
    rel = pts - centre[:, None, :]
    angle = np.where(valid, np.arctan2(rel[..., 1], rel[..., 0]), np.inf)
    order = np.argsort(angle, axis=1, kind="stable")
    rel = np.take_along_axis(rel, order[..., None], axis=1)
    valid = np.take_along_axis(valid, order, axis=1)
    rel = np.where(valid[..., None], rel, rel[:, :1, :])  # pad with the first point: closes the polygon
    area = 0.5 * np.abs(_cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1))
    return np.where(count >= 3, area, 0.0)


def bev_intersection_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Exact BEV intersection areas (P,) of aligned pairs of boxes a[i], b[i], each (P, 5)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    _check(a, 5, "bev_intersection_pairs a")
    _check(b, 5, "bev_intersection_pairs b")
    if len(a) != len(b):
        raise ValueError(f"bev_intersection_pairs: {len(a)} boxes in a but {len(b)} in b; pairs must align")
    out = np.zeros(len(a))
    # boxes whose circumscribed circles are apart cannot overlap: skip the polygon work for them
    radius_a = 0.5 * np.hypot(a[:, 2], a[:, 3])
    radius_b = 0.5 * np.hypot(b[:, 2], b[:, 3])
    near = np.flatnonzero(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]) < radius_a + radius_b)
    for start in range(0, len(near), _CHUNK):
        idx = near[start : start + _CHUNK]
        out[idx] = _polygon_intersection_area(bev_corners(a[idx]), bev_corners(b[idx]))
    return out


def _pairs(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    ia, ib = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
    return ia.ravel(), ib.ravel()


def iou_bev_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """BEV IoU (P,) of aligned pairs a[i], b[i] of (x, z, l, w, ry) boxes."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    inter = bev_intersection_pairs(a, b)
    union = np.abs(a[:, 2] * a[:, 3]) + np.abs(b[:, 2] * b[:, 3]) - inter
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=inter > 0)
    return out


def iou_bev(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """BEV IoU (N, M) of rotated boxes a (N, 5) and b (M, 5) = (x, z, l, w, ry) in the x-z plane."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    _check(a, 5, "iou_bev a")
    _check(b, 5, "iou_bev b")
    ia, ib = _pairs(len(a), len(b))
    return iou_bev_pairs(a[ia], b[ib]).reshape(len(a), len(b))


def iou_3d_pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3D IoU (P,) of aligned pairs of (x, y, z, l, h, w, ry) boxes, (x, y, z) the geometric centre."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    _check(a, 7, "iou_3d_pairs a")
    _check(b, 7, "iou_3d_pairs b")
    bev = [0, 2, 3, 5, 6]
    inter_bev = bev_intersection_pairs(a[:, bev], b[:, bev])
    y_overlap = np.minimum(a[:, 1] + a[:, 4] / 2, b[:, 1] + b[:, 4] / 2) - np.maximum(
        a[:, 1] - a[:, 4] / 2, b[:, 1] - b[:, 4] / 2
    )
    inter = inter_bev * np.clip(y_overlap, 0, None)
    union = np.abs(np.prod(a[:, 3:6], axis=1)) + np.abs(np.prod(b[:, 3:6], axis=1)) - inter
    out = np.zeros_like(inter)
    np.divide(inter, union, out=out, where=inter > 0)
    return out


def iou_3d(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3D IoU (N, M) of boxes a (N, 7) and b (M, 7) = (x, y, z, l, h, w, ry), y down, geometric centres."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    _check(a, 7, "iou_3d a")
    _check(b, 7, "iou_3d b")
    ia, ib = _pairs(len(a), len(b))
    return iou_3d_pairs(a[ia], b[ib]).reshape(len(a), len(b))
