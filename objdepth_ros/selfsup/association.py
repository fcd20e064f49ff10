"""Data association of 3D cuboids between a target and a source frame (paper Sec. III-C).

score(i, j) = IoU2D(box2d_i, box2d_j) + exp(-|c_i - c_j|) + 0.5 * sum_{l,h,w} exp(-|dim_i - dim_j|)
with |c_i - c_j| the Euclidean distance of the geometric centres (metres) in camera coordinates, and the
box sizes compared per dimension. The maximum is 1 + 1 + 1.5 = 3.5 for identical boxes.

Each target object takes the best-scoring source object, one-to-one: pairs are accepted greedily in order
of descending score, each accepted pair removing its target and its source. A pair scoring below
`min_score` is never accepted, so an object with no good partner stays unmatched (-1).

`min_score` default 1.75: the shape term alone reaches 1.5 for any two cars of similar size, so a match
must also show some 2D overlap or centre proximity (IoU + exp(-dist) >= 0.25 with identical sizes).

Both are deviations from the paper, which associates "each object that appeared in the target view ...
with the object with the highest score in the source view": `best_match` is that rule (per target the
argmax, two targets may share a source; `min_score` 0 accepts every pair, as the paper), selected in
training with `objects.association: best` and `objects.association_min_score: 0`. Without the threshold
a car that just entered the view takes the nearest other car of similar size as its partner and is
warped with that car's pose change; one-to-one keeps two detections of one car from both claiming it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..geometry.iou import iou_2d
from ..records import ObjectBox

Array = np.ndarray | torch.Tensor

MIN_SCORE = 1.75
SHAPE_WEIGHT = 0.5  # alpha of the paper's score
ASSOCIATIONS = ("one_to_one", "best")  # greedy one-to-one by descending score | per-target best (the paper)


def association_scores(
    box2d_t: Array, center_t: Array, size_t: Array, box2d_s: Array, center_s: Array, size_s: Array
) -> Array:
    """Score matrix (N, M) between N target and M source cuboids; NumPy or torch (not differentiated).

    box2d (K, 4) (left, top, right, bottom) pixels, center (K, 3) metres, size (K, 3) (l, h, w) metres.
    """
    for name, x, cols in (
        ("box2d_t", box2d_t, 4), ("center_t", center_t, 3), ("size_t", size_t, 3),
        ("box2d_s", box2d_s, 4), ("center_s", center_s, 3), ("size_s", size_s, 3),
    ):
        if x.ndim != 2 or x.shape[1] != cols:
            raise ValueError(f"{name} must have shape (K, {cols}), got {tuple(x.shape)}")
    if isinstance(box2d_t, torch.Tensor):
        dist = torch.cdist(center_t[None].double(), center_s[None].double())[0].to(center_t.dtype)
        shape = torch.exp(-(size_t[:, None] - size_s[None]).abs()).sum(-1)
        return iou_2d(box2d_t, box2d_s) + torch.exp(-dist) + SHAPE_WEIGHT * shape
    dist = np.linalg.norm(np.asarray(center_t)[:, None] - np.asarray(center_s)[None], axis=-1)
    shape = np.exp(-np.abs(np.asarray(size_t)[:, None] - np.asarray(size_s)[None])).sum(-1)
    iou = iou_2d(np.asarray(box2d_t, np.float64), np.asarray(box2d_s, np.float64))
    return iou + np.exp(-dist) + SHAPE_WEIGHT * shape


def greedy_match(scores: Array, min_score: float = MIN_SCORE) -> np.ndarray:
    """For each target row, the index of its source column, or -1: one-to-one, by descending score.

    Ties are broken by the lower target index, then the lower source index (deterministic).
    """
    s = scores.detach().cpu().numpy() if isinstance(scores, torch.Tensor) else np.asarray(scores)
    if s.ndim != 2:
        raise ValueError(f"scores must be (N, M), got shape {s.shape}")
    N, M = s.shape
    match = np.full(N, -1, dtype=np.int64)
    if N == 0 or M == 0:
        return match
    flat = s.reshape(-1)
    order = np.lexsort((np.arange(N * M), -flat))  # by descending score, then by flat index
    used_t = np.zeros(N, dtype=bool)
    used_s = np.zeros(M, dtype=bool)
    for k in order:
        if flat[k] < min_score or not np.isfinite(flat[k]):
            break
        i, j = divmod(int(k), M)
        if used_t[i] or used_s[j]:
            continue
        match[i], used_t[i], used_s[j] = j, True, True
        if used_t.all() or used_s.all():
            break
    return match


def best_match(scores: Array, min_score: float = MIN_SCORE) -> np.ndarray:
    """For each target row, the index of its best-scoring source column (the paper's rule), or -1 when that
    score is below `min_score`; several targets may take one source. Ties go to the lower source index."""
    s = scores.detach().cpu().numpy() if isinstance(scores, torch.Tensor) else np.asarray(scores)
    if s.ndim != 2:
        raise ValueError(f"scores must be (N, M), got shape {s.shape}")
    N, M = s.shape
    if N == 0 or M == 0:
        return np.full(N, -1, dtype=np.int64)
    filled = np.where(np.isfinite(s), s, -np.inf)
    best = filled.argmax(1).astype(np.int64)
    ok = filled[np.arange(N), best] >= min_score
    return np.where(ok, best, -1)


def match(scores: Array, association: str = "one_to_one", min_score: float = MIN_SCORE) -> np.ndarray:
    """`greedy_match` (association "one_to_one") or `best_match` ("best", the paper's rule)."""
    if association == "one_to_one":
        return greedy_match(scores, min_score)
    if association == "best":
        return best_match(scores, min_score)
    raise ValueError(f"association must be one of {ASSOCIATIONS}, got {association!r}")


def _stack(objects: Sequence[ObjectBox]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not objects:
        return np.zeros((0, 4)), np.zeros((0, 3)), np.zeros((0, 3))
    return (
        np.stack([np.asarray(o.box2d, np.float64) for o in objects]),
        np.stack([np.asarray(o.center, np.float64) for o in objects]),
        np.stack([np.asarray(o.size, np.float64) for o in objects]),
    )


def associate(
    target: Sequence[ObjectBox], source: Sequence[ObjectBox], min_score: float = MIN_SCORE
) -> np.ndarray:
    """For each target object, the index of its associated source object, or -1 (see `greedy_match`)."""
    return greedy_match(association_scores(*_stack(target), *_stack(source)), min_score)
