"""View synthesis with static and object-aware warping (paper Eq. 0, 7 and 8).

A target pixel p_t with depth D(p_t) is back-projected to P_t = D(p_t) K^-1 p_t and projected into the
source image with

- the camera motion, p_s ~ K T_t->s P_t, for background (static) pixels (Eq. 0), or
- object i's pose change, p_s ~ K L_s^i (L_t^i)^-1 P_t, for the pixels of object i (Eq. 7);

the source is sampled there bilinearly, which composites the synthesized view of Eq. 8.

Masks: the paper takes the object masks "in the source image". With backward warping each TARGET pixel
needs to know which transform applies to it, so the masks used here are the TARGET frame's instance
masks: a target pixel of associated object i is warped with L_s^i (L_t^i)^-1, every other pixel with
T_t->s. The masks are disjoint by construction (one slot index per pixel), as Eq. 8 requires.

Compositing per pixel before sampling gives exactly Eq. 8's sum of masked warps, at the cost of a single
projection and a single grid_sample: the 4x4 transform of each pixel is gathered from the table
[T_t->s, L_s^1 (L_t^1)^-1, ..., L_s^N (L_t^N)^-1] by the pixel's slot index. Objects are batched with a
padded dimension (B, N, 4, 4) and a validity flag (B, N); invalid slots (padding, unassociated objects)
fall back to the camera motion. Everything is differentiable in depth, T and the object poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..geometry.camera import backproject, in_view, project, sample
from ..geometry.se3 import invert_transform


@dataclass
class WarpResult:
    """A synthesized target view and where it came from."""

    image: torch.Tensor  # (B, C, H, W) source sampled at the projected target pixels
    valid: torch.Tensor  # (B, 1, H, W) bool: projection in front of the source camera and inside the image
    uv: torch.Tensor  # (B, 2, H*W) source pixel coordinates of every target pixel


def slot_map_from_instances(
    instances: torch.Tensor, object_ids: torch.Tensor, object_valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Per-pixel slot index (B, H, W): 0 for background, i + 1 where `instances` equals `object_ids[:, i]`.

    instances (B, H, W) integer instance id per target pixel (0 = background); object_ids (B, N) the
    instance id of each object slot; object_valid (B, N) bool, False slots are ignored. An id that occurs
    in two valid slots of one sample is an error (the masks must not overlap).
    """
    if instances.dim() != 3:
        raise ValueError(f"instances must be (B, H, W), got {tuple(instances.shape)}")
    if object_ids.dim() != 2 or object_ids.shape[0] != instances.shape[0]:
        raise ValueError(f"object_ids must be (B, N) with B = {instances.shape[0]}, got {tuple(object_ids.shape)}")
    valid = torch.ones_like(object_ids, dtype=torch.bool) if object_valid is None else object_valid.bool()
    valid = valid & (object_ids > 0)
    ids = torch.where(valid, object_ids, torch.full_like(object_ids, -1))
    sorted_ids = ids.sort(1).values
    if bool(((sorted_ids[:, 1:] == sorted_ids[:, :-1]) & (sorted_ids[:, 1:] >= 0)).any()):
        raise ValueError("object_ids repeats an instance id among the valid slots of a sample; masks must be disjoint")
    match = instances.long()[:, None] == ids.long()[:, :, None, None]  # (B, N, H, W)
    slot = torch.arange(1, ids.shape[1] + 1, device=instances.device).reshape(1, -1, 1, 1)
    return (match.long() * slot).sum(1)


def relative_object_transforms(L_t: torch.Tensor, L_s: torch.Tensor) -> torch.Tensor:
    """Object pose changes L_s (L_t)^-1 (..., 4, 4): they map target camera points of an object to source."""
    return L_s @ invert_transform(L_t)


def _check(name: str, x: torch.Tensor, shape: tuple) -> None:
    if tuple(x.shape) != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(x.shape)}")


def synthesize_view(
    source: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    T: torch.Tensor,
    L_t: torch.Tensor | None = None,
    L_s: torch.Tensor | None = None,
    object_valid: torch.Tensor | None = None,
    slot_map: torch.Tensor | None = None,
    padding_mode: str = "border",
) -> WarpResult:
    """Synthesize the target view from `source` (Eq. 8); camera-only warp (Eq. 0) when no objects are given.

    source (B, C, H, W); depth (B, 1, H, W) target depth at the source's resolution; K (B, 3, 3) of that
    resolution; T (B, 4, 4) = T_t->s. Objects: L_t, L_s (B, N, 4, 4) poses of associated objects in the
    target and the source frame, object_valid (B, N) bool, slot_map (B, H, W) long from
    `slot_map_from_instances` (target-frame masks). Sampling is bilinear, border padding (Monodepth2);
    `valid` marks the projections that land inside the source image.
    """
    B, _, H, W = source.shape
    _check("depth", depth, (B, 1, H, W))
    _check("T", T, (B, 4, 4))
    points = backproject(depth, torch.linalg.inv(K.to(depth.dtype)))  # (B, 3, H*W)
    use_objects = L_t is not None and L_t.shape[1] > 0
    if use_objects:
        if L_s is None or slot_map is None:
            raise ValueError("object-aware warping needs L_s and slot_map together with L_t")
        N = L_t.shape[1]
        _check("L_t", L_t, (B, N, 4, 4))
        _check("L_s", L_s, (B, N, 4, 4))
        _check("slot_map", slot_map, (B, H, W))
        M = relative_object_transforms(L_t, L_s)
        if object_valid is not None:
            _check("object_valid", object_valid, (B, N))
            M = torch.where(object_valid.bool()[..., None, None], M, T[:, None])
        table = torch.cat([T[:, None], M], 1)[:, :, :3, :].reshape(B, N + 1, 12)  # slot 0 = background
        index = slot_map.reshape(B, H * W, 1).long().expand(B, H * W, 12)
        per_pixel = torch.gather(table, 1, index).reshape(B, H * W, 3, 4)
        moved = torch.einsum("bnij,bjn->bin", per_pixel[..., :3], points) + per_pixel[..., 3].transpose(1, 2)
        uv, z = project(moved, K)
    else:
        uv, z = project(points, K, T)
    valid = in_view(uv, z, H, W).reshape(B, 1, H, W)
    return WarpResult(image=sample(source, uv, padding_mode), valid=valid, uv=uv)
