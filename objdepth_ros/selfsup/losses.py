"""Photometric self-supervision: SSIM, the appearance loss with per-pixel minimum and automasking, and
edge-aware smoothness, at 4 scales (Monodepth2's scheme, with the paper's object-aware view synthesis).

pe(I_t, I~) = alpha/2 (1 - SSIM) + (1 - alpha) |I_t - I~|, alpha = 0.85 (paper Sec. III-B). In Monodepth2's
form this is 0.85 * clamp((1 - SSIM) / 2, 0, 1) + 0.15 * L1, with both terms averaged over the colour
channels; that is what `photometric_error` computes.

Per scale s (Monodepth2 "full-res multiscale"): the scale's inverse depth is bilinearly upsampled to the
full resolution (inverse depth is affine in the decoder's sigmoid output, so this equals upsampling the
disparity), every source is warped into the target, and per pixel the minimum is taken over the
reprojection errors of all sources and the identity errors of the unwarped sources (automasking; the
identity errors get a tiny noise so ties go to neither). The mean of that minimum is the scale's
appearance loss; the smoothness term is evaluated at the scale's native resolution with weight
1e-3 / 2^s, on the mean-normalised disparity (the decoder's sigmoid output, as Monodepth2; the paper
writes "mean value normalized depth"; without `disps` the inverse depth is used). The total is the mean
over scales (Monodepth2's code, on which the paper builds; the paper writes a sum, which differs by the
constant factor 4, so its beta = 0.05 for the scale loss is taken relative to this mean).

One addition to Monodepth2: reprojections that leave the source image (the `valid` mask of the warp)
never win the minimum; a pixel with no valid reprojection and no automasking is left out of the mean.
With `camera_candidates` the camera-only reprojections of the sources join the minimum next to the
object-aware ones (an option for noisy detections; off by default).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from torch.nn import functional

from .warp import synthesize_view

_INVALID = 10.0  # stands in for the error of a reprojection outside the image; any pe is <= 1 for [0, 1] images


def box_mean3(x: torch.Tensor) -> torch.Tensor:
    """Mean over every 3x3 window, no padding (= avg_pool2d(x, 3, 1)), as two separable sums of shifted slices.

    On CPUs this is about 5x faster than avg_pool2d at the photometric loss's sizes, forward + backward
    (docs/training.md, "Two speed-ups of the training step"), and SSIM calls it five times per error image.
    """
    rows = x[..., :-2] + x[..., 1:-1] + x[..., 2:]
    return (rows[..., :-2, :] + rows[..., 1:-1, :] + rows[..., 2:, :]) / 9


def ssim(x: torch.Tensor, y: torch.Tensor, c1: float = 0.01**2, c2: float = 0.03**2) -> torch.Tensor:
    """SSIM dissimilarity clamp((1 - SSIM) / 2, 0, 1) per pixel and channel (B, C, H, W).

    Statistics over 3x3 windows (mean pooling) after reflection padding by 1, as Monodepth2.
    """
    if x.shape != y.shape or x.dim() != 4:
        raise ValueError(f"ssim needs two (B, C, H, W) tensors of one shape, got {tuple(x.shape)}, {tuple(y.shape)}")
    x = functional.pad(x, (1, 1, 1, 1), mode="reflect")
    y = functional.pad(y, (1, 1, 1, 1), mode="reflect")
    mu_x = box_mean3(x)
    mu_y = box_mean3(y)
    sigma_x = box_mean3(x * x) - mu_x**2
    sigma_y = box_mean3(y * y) - mu_y**2
    sigma_xy = box_mean3(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    den = (mu_x**2 + mu_y**2 + c1) * (sigma_x + sigma_y + c2)
    return torch.clamp((1 - num / den) / 2, 0, 1)


def photometric_error(pred: torch.Tensor, target: torch.Tensor, ssim_weight: float = 0.85) -> torch.Tensor:
    """pe (B, 1, H, W) = ssim_weight * mean_c ssim + (1 - ssim_weight) * mean_c |pred - target|."""
    l1 = (pred - target).abs().mean(1, keepdim=True)
    return ssim_weight * ssim(pred, target).mean(1, keepdim=True) + (1 - ssim_weight) * l1


def smoothness_loss(inv_depth: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness: mean |d_x d*| exp(-|d_x I|) + mean |d_y d*| exp(-|d_y I|), d* = d / mean(d).

    inv_depth (B, 1, h, w) and image (B, 3, h, w) of the same resolution; colour gradients averaged over RGB.
    """
    d = inv_depth / (inv_depth.mean((2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, :-1] - d[..., :, 1:]).abs()
    dy = (d[..., :-1, :] - d[..., 1:, :]).abs()
    ix = (image[..., :, :-1] - image[..., :, 1:]).abs().mean(1, keepdim=True)
    iy = (image[..., :-1, :] - image[..., 1:, :]).abs().mean(1, keepdim=True)
    def mean(x: torch.Tensor) -> torch.Tensor:  # an image one pixel wide or high has no gradient there
        return x.sum() / max(x.numel(), 1)

    return mean(dx * torch.exp(-ix)) + mean(dy * torch.exp(-iy))


@dataclass
class PhotometricConfig:
    """Switches and weights of the photometric loss (defaults: the paper / Monodepth2)."""

    ssim_weight: float = 0.85  # alpha: pe = alpha/2 (1 - SSIM) + (1 - alpha) L1
    smoothness_weight: float = 1e-3  # lambda; scale s uses lambda / 2^s
    automask: bool = True  # identity-reprojection automasking (Monodepth2)
    identity_noise: float = 1e-5  # std of the tie-break noise added to the identity errors
    use_objects: bool = True  # object-aware warping (False: the Monodepth2 baseline)
    # with objects, each source's camera-only reprojection also competes in the per-pixel minimum, so a pixel
    # whose detected object motion is wrong is no worse off than without objects (docs/self-supervision.md)
    camera_candidates: bool = False
    mask_out_of_view: bool = True  # reprojections outside the source image never win the minimum
    padding_mode: str = "border"


@dataclass
class PhotometricOutput:
    """Loss and what it was made of (for logging and visualisation; maps at scale 0)."""

    total: torch.Tensor  # scalar: appearance + smoothness, mean over scales
    parts: dict[str, torch.Tensor] = field(default_factory=dict)  # "appearance", "smoothness" (weighted)
    min_loss: torch.Tensor | None = None  # (B, 1, H, W) per-pixel minimum error, scale 0
    automask: torch.Tensor | None = None  # (B, 1, H, W) bool: an identity error won (pixel masked), scale 0
    synthesized: torch.Tensor | None = None  # (B, S, 3, H, W) warped sources, scale 0


def _check_inputs(target, sources, depths, K, T, L_t, L_s, object_valid, slot_map) -> None:
    if target.dim() != 4 or target.shape[1] != 3:
        raise ValueError(f"target must be (B, 3, H, W), got {tuple(target.shape)}")
    B, _, H, W = target.shape
    if sources.dim() != 5 or sources.shape[0] != B or sources.shape[2:] != target.shape[1:]:
        raise ValueError(f"sources must be (B, S, 3, H, W) = ({B}, S, 3, {H}, {W}), got {tuple(sources.shape)}")
    S = sources.shape[1]
    if len(depths) == 0:
        raise ValueError("depths must hold at least one scale (B, 1, H / 2^s, W / 2^s)")
    for s, d in enumerate(depths):
        if d.dim() != 4 or d.shape[:2] != (B, 1):
            raise ValueError(f"depths[{s}] must be (B, 1, h, w) with B = {B}, got {tuple(d.shape)}")
    if tuple(K.shape) != (B, 3, 3):
        raise ValueError(f"K must be the full-resolution intrinsics (B, 3, 3), got {tuple(K.shape)}")
    if tuple(T.shape) != (B, S, 4, 4):
        raise ValueError(f"T must be (B, S, 4, 4) = T_t->s per source, got {tuple(T.shape)}")
    if L_t is not None:
        N = L_t.shape[1]
        if L_s is None or object_valid is None or slot_map is None:
            raise ValueError("object-aware loss needs L_t, L_s, object_valid and slot_map together")
        expect = {"L_t": (B, N, 4, 4), "L_s": (B, S, N, 4, 4), "object_valid": (B, S, N), "slot_map": (B, H, W)}
        for name, x in zip(("L_t", "L_s", "object_valid", "slot_map"), (L_t, L_s, object_valid, slot_map)):
            if tuple(x.shape) != expect[name]:
                raise ValueError(f"{name} must have shape {expect[name]}, got {tuple(x.shape)}")


def photometric_loss(
    target: torch.Tensor,
    sources: torch.Tensor,
    depths: Sequence[torch.Tensor],
    K: torch.Tensor,
    T: torch.Tensor,
    L_t: torch.Tensor | None = None,
    L_s: torch.Tensor | None = None,
    object_valid: torch.Tensor | None = None,
    slot_map: torch.Tensor | None = None,
    config: PhotometricConfig | None = None,
    disps: Sequence[torch.Tensor] | None = None,
) -> PhotometricOutput:
    """The paper's L_photo (Eq. 11): min-over-sources appearance loss on the object-aware view, plus smoothness.

    target (B, 3, H, W) and sources (B, S, 3, H, W) in [0, 1]; depths: target depth per scale, scale s of
    shape (B, 1, H / 2^s, W / 2^s); K (B, 3, 3) full-resolution intrinsics; T (B, S, 4, 4) = T_t->s per
    source. Objects (optional): L_t (B, N, 4, 4) target poses, L_s (B, S, N, 4, 4) the associated source
    poses, object_valid (B, S, N) bool (associated in that source), slot_map (B, H, W) target-frame slot
    index from `slot_map_from_instances`. `disps` (optional, per scale like `depths`): the decoder's
    sigmoid disparities, which the smoothness term regularises (Monodepth2). Returns total, parts, and
    scale-0 maps for visualisation.
    """
    cfg = config or PhotometricConfig()
    _check_inputs(target, sources, depths, K, T, L_t, L_s, object_valid, slot_map)
    B, S, _, H, W = sources.shape
    objects = cfg.use_objects and L_t is not None and L_t.shape[1] > 0

    identity = None
    if cfg.automask:
        identity = torch.cat([photometric_error(sources[:, j], target, cfg.ssim_weight) for j in range(S)], 1)
        if cfg.identity_noise > 0:
            identity = identity + torch.randn_like(identity) * cfg.identity_noise

    appearance, smoothness = [], []
    out = PhotometricOutput(total=target.new_zeros(()))
    for s, depth in enumerate(depths):
        inv_depth = 1.0 / depth
        full = inv_depth
        if inv_depth.shape[-2:] != (H, W):
            full = functional.interpolate(inv_depth, size=(H, W), mode="bilinear", align_corners=False)
        full_depth = 1.0 / full
        errors, warped = [], []
        for j in range(S):
            if objects:
                res = synthesize_view(
                    sources[:, j], full_depth, K, T[:, j], L_t, L_s[:, j], object_valid[:, j], slot_map,
                    padding_mode=cfg.padding_mode,
                )
            else:
                res = synthesize_view(sources[:, j], full_depth, K, T[:, j], padding_mode=cfg.padding_mode)
            views = [res]
            if objects and cfg.camera_candidates and (object_valid is None or object_valid[:, j].any()):
                # (with no object warped from this source, the object-aware view is the camera's already)
                views.append(synthesize_view(sources[:, j], full_depth, K, T[:, j], padding_mode=cfg.padding_mode))
            for view in views:
                pe = photometric_error(view.image, target, cfg.ssim_weight)
                if cfg.mask_out_of_view:
                    pe = torch.where(view.valid, pe, torch.full_like(pe, _INVALID))
                errors.append(pe)
            warped.append(res.image)
        candidates = torch.cat(errors if identity is None else [identity, *errors], 1)
        min_loss, argmin = candidates.min(1, keepdim=True)
        counted = min_loss < _INVALID
        appearance.append((min_loss * counted).sum() / counted.sum().clamp(min=1))

        image_s = target if inv_depth.shape[-2:] == (H, W) else functional.interpolate(
            target, size=inv_depth.shape[-2:], mode="area"
        )
        smooth = inv_depth if disps is None else disps[s]
        smoothness.append(cfg.smoothness_weight / 2**s * smoothness_loss(smooth, image_s))
        if s == 0:
            out.min_loss = min_loss.detach()
            out.automask = (argmin < S) if identity is not None else torch.zeros_like(counted)
            out.synthesized = torch.stack(warped, 1).detach()

    out.parts = {"appearance": torch.stack(appearance).mean(), "smoothness": torch.stack(smoothness).mean()}
    out.total = out.parts["appearance"] + out.parts["smoothness"]
    return out


def init_anchor_loss(depth: torch.Tensor, reference: torch.Tensor, mask: torch.Tensor, margin: float,
                     weight: float) -> torch.Tensor:
    """weight * mean over `mask` of max(0, |log D - log D_ref| - margin): a hinge that lets a fine-tuning move
    each pixel's depth freely within a factor exp(margin) of where the run it started from put it, and pulls
    back only beyond that.

    depth (B, 1, H, W) predicted, reference (B, 1, H, W) the frozen starting DepthNet's on the same input, mask
    (B, 1, H, W) bool, the pixels it holds (0 where there is none). Why: where the photometric loss has no grip
    (the sky, and facades near infinity, where the warp equals the identity and automasking drops them), a
    pull elsewhere (the box depth on the movers) moves the shared weights and the depth drifts to the
    sigmoid's far end, where no gradient brings it back (docs/training.md "The box-depth run-away").
    """
    if not bool(mask.any()):
        return (depth * 0.0).sum()
    deviation = (torch.log(depth[mask]) - torch.log(reference[mask]).to(depth.dtype)).abs()
    return weight * torch.relu(deviation - margin).mean()
