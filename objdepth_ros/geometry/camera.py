"""Pinhole cameras: intrinsics and their rescaling, back-projection, projection, sampling grids.

Pixel convention (OpenCV, ROS CameraInfo): pixel (u, v) = (column, row) index, and integer coordinates are
pixel CENTRES; `K` maps camera rays to these coordinates. Sampling grids for `grid_sample`
are built for `align_corners=False` (`GRID_ALIGN_CORNERS`), where -1 and +1 are the outer EDGES of the
image, so the centre of pixel u is at (2u + 1) / W - 1. Sampling a grid made from integer pixel
coordinates therefore returns those pixels exactly.

`scale_intrinsics` takes NumPy arrays or torch tensors and returns the same kind; the batched image
functions (`pixel_grid`, `backproject`, `project`, `pixels_to_grid`, `sample`) are torch only.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.nn import functional

from .intrinsics import scale_intrinsics

Array = np.ndarray | torch.Tensor

GRID_ALIGN_CORNERS = False  # the only value the grids built here are correct for


def intrinsics_at_scale(K: Array, scale: int) -> Array:
    """Intrinsics of decoder scale `scale` (image downsampled by 2^scale in both directions)."""
    if scale < 0:
        raise ValueError(f"scale must be >= 0 (0 = full resolution), got {scale}")
    f = 2.0**-scale
    return scale_intrinsics(K, f, f)


def pixel_grid(height: int, width: int, dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W), row-major: column 0 is (0, 0, 1), column 1 is (1, 0, 1)."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device), torch.arange(width, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(height * width, dtype=dtype, device=device)], 0)


def _batched_K(K: torch.Tensor, batch: int, name: str) -> torch.Tensor:
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must be (3, 3) or (B, 3, 3), got {tuple(K.shape)}")
    return K.expand(batch, 3, 3) if K.dim() == 2 else K


def backproject(depth: torch.Tensor, K_inv: torch.Tensor, flatten: bool = True) -> torch.Tensor:
    """3D points in the camera frame from a depth map: X = D(p) K^-1 [u, v, 1]^T (paper Eq. 0, right part).

    depth (B, 1, H, W) metric z; K_inv (B, 3, 3) or (3, 3). Returns (B, 3, H*W), or (B, 3, H, W) when
    `flatten` is False.
    """
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must be (B, 1, H, W), got {tuple(depth.shape)}")
    B, _, H, W = depth.shape
    rays = _batched_K(K_inv, B, "K_inv").to(depth.dtype) @ pixel_grid(H, W, depth.dtype, depth.device)
    points = rays * depth.reshape(B, 1, H * W)
    return points if flatten else points.reshape(B, 3, H, W)


def project(
    points: torch.Tensor, K: torch.Tensor, T: torch.Tensor | None = None, eps: float = 1e-7
) -> tuple[torch.Tensor, torch.Tensor]:
    """Project camera-frame points (B, 3, N), optionally moved by T (B, 4, 4) first, with K (B, 3, 3).

    Returns pixel coordinates (B, 2, N) and depth z (B, 1, N) of the (transformed) points. Points with
    z <= eps get their z clamped to eps for the division; callers mask them with `z > eps`.
    """
    if points.dim() != 3 or points.shape[1] != 3:
        raise ValueError(f"points must be (B, 3, N), got {tuple(points.shape)}")
    B = points.shape[0]
    if T is not None:
        if T.shape[-2:] != (4, 4):
            raise ValueError(f"T must be (B, 4, 4) or (4, 4), got {tuple(T.shape)}")
        T = T.expand(B, 4, 4) if T.dim() == 2 else T
        points = T[:, :3, :3] @ points + T[:, :3, 3:]
    cam = _batched_K(K, B, "K").to(points.dtype) @ points
    z = cam[:, 2:3]
    uv = cam[:, :2] / z.clamp(min=eps)
    return uv, z


def pixels_to_grid(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """grid_sample grid (B, H, W, 2) for `align_corners=False` from pixel coordinates uv (B, 2, H*W)."""
    B = uv.shape[0]
    scale = torch.tensor([2.0 / width, 2.0 / height], dtype=uv.dtype, device=uv.device).reshape(1, 2, 1)
    grid = (uv + 0.5) * scale - 1.0
    return grid.reshape(B, 2, height, width).permute(0, 2, 3, 1)


def in_view(
    uv: torch.Tensor, z: torch.Tensor, height: int, width: int, eps: float = 1e-7, tol: float = 1e-3
) -> torch.Tensor:
    """Mask (B, 1, N): in front of the camera (z > eps) and inside the centres of the border pixels, where
    bilinear sampling reads real pixels only ([0, W-1] x [0, H-1], widened by `tol` pixels for rounding)."""
    u, v = uv[:, 0:1], uv[:, 1:2]
    return (z > eps) & (u >= -tol) & (u <= width - 1 + tol) & (v >= -tol) & (v <= height - 1 + tol)


def sample(image: torch.Tensor, uv: torch.Tensor, padding_mode: str = "border") -> torch.Tensor:
    """Bilinearly sample image (B, C, H, W) at pixel coordinates uv (B, 2, H*W) of the same image size.

    Differentiable with respect to the image and the coordinates. Border padding (Monodepth2) repeats the
    edge pixels for coordinates outside the image; `in_view` tells which samples those are.
    """
    B, C, H, W = image.shape
    grid = pixels_to_grid(uv, H, W).to(image.dtype)
    return functional.grid_sample(
        image, grid, mode="bilinear", padding_mode=padding_mode, align_corners=GRID_ALIGN_CORNERS
    )
