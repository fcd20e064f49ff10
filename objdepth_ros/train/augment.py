"""The paper's augmentation (Sec. IV-A): horizontal flip with intrinsics, boxes and poses mirrored to match,
and colour jitter with the same parameters for every frame of a window (see `train.windows`).

Beyond the paper, for a model trained on rendered drives that must work on a real camera (sim-to-real),
`AugmentConfig` has camera-appearance keys, all off by default (the paper's form): gamma, white balance,
vignetting, Gaussian blur and sensor noise. Like the jitter they change only what the networks see
(`color_aug`); the photometric loss compares the un-augmented frames, so the geometry the networks must
explain is the same and only the appearance is randomised.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import torch

from ..config_io import dataclass_from_dict
from ..geometry.angles import wrap_angle
from ..records import ObjectBox

GREY = np.array([0.299, 0.587, 0.114], dtype=np.float32)  # ITU-R 601 luma, as torchvision's grayscale


@dataclass
class AugmentConfig:
    """Paper Sec. IV-A augmentation (config key `augment`); `enabled: false` for validation."""

    enabled: bool = True
    flip_p: float = 0.5
    color_p: float = 0.5
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.1  # fraction of the hue circle
    # camera appearance beyond the paper (0 = off): drawn once per window, applied after the jitter
    gamma: float = 0.0  # log-uniform gamma in [exp(-g), exp(g)]
    white_balance: float = 0.0  # per-channel gains in [1 - wb, 1 + wb]
    vignetting: float = 0.0  # corner darkening up to this fraction (radial, cos^4-like)
    blur_sigma: float = 0.0  # Gaussian blur with sigma uniform in [0, blur_sigma] pixels
    noise_std: float = 0.0  # additive Gaussian noise with std uniform in [0, noise_std] (image in [0, 1])

    @classmethod
    def from_dict(cls, d: dict | None) -> AugmentConfig:
        return dataclass_from_dict(cls, d, where="augment")


# Flip conventions. Pixel index i has its centre at coordinate i (the convention of K in OpenCV and ROS), so
# mirroring maps u -> W - 1 - u. A point (X, Y, Z) seen in the mirrored image is (-X, Y, Z), hence
# fx (-X)/Z + cx' = W - 1 - (fx X/Z + cx) gives cx' = W - 1 - cx.


def flip_intrinsics(K: np.ndarray | torch.Tensor, width: int):
    """Intrinsics of the horizontally mirrored image: cx -> W - 1 - cx (pixel centres at integers)."""
    K2 = K.clone() if isinstance(K, torch.Tensor) else np.array(K, dtype=np.float64)
    K2[..., 0, 2] = (width - 1) - K[..., 0, 2]
    return K2


def flip_boxes2d(box2d: np.ndarray | torch.Tensor, width: int):
    """(left, top, right, bottom) boxes (..., 4) of the mirrored image: left' = W-1-right, right' = W-1-left."""
    if isinstance(box2d, torch.Tensor):
        return torch.stack([(width - 1) - box2d[..., 2], box2d[..., 1], (width - 1) - box2d[..., 0], box2d[..., 3]], -1)
    b = np.asarray(box2d, dtype=np.float64)
    return np.stack([(width - 1) - b[..., 2], b[..., 1], (width - 1) - b[..., 0], b[..., 3]], -1)


def mirror_pose(L: np.ndarray | torch.Tensor):
    """Object pose (..., 4, 4) in the mirrored camera: M L N with M = diag(-1,1,1,1), N = diag(1,1,-1,1).

    For L = [R_y(ry) | c] this is [R_y(pi - ry) | (-cx, cy, cz)]: heading mirrored, same box (a cuboid is
    symmetric under N). Because N is the same for every frame, pose changes mirror exactly:
    mirror(L_s) mirror(L_t)^-1 = M L_s L_t^-1 M, which is what warping the mirrored images needs.
    Differentiable on tensors (used on ObjectNet detections).
    """
    if isinstance(L, torch.Tensor):
        m = torch.tensor([-1.0, 1.0, 1.0, 1.0], dtype=L.dtype, device=L.device)
        n = torch.tensor([1.0, 1.0, -1.0, 1.0], dtype=L.dtype, device=L.device)
    else:
        L = np.asarray(L, dtype=np.float64)
        m, n = np.array([-1.0, 1.0, 1.0, 1.0]), np.array([1.0, 1.0, -1.0, 1.0])
    return m[:, None] * L * n[None, :]


def flip_box(box: ObjectBox, width: int) -> ObjectBox:
    """ObjectBox in the mirrored image: x -> -x, rotation_y -> pi - rotation_y (wrapped), 2D box mirrored."""
    center = np.array(box.center, dtype=np.float64) * [-1.0, 1.0, 1.0]
    return replace(
        box,
        center=center,
        rotation_y=float(wrap_angle(np.pi - box.rotation_y)),
        box2d=flip_boxes2d(box.box2d, width),
    )


def crop_box(box: ObjectBox, left: int, width: int) -> ObjectBox | None:
    """ObjectBox in the crop of columns [left, left + width) of its image, or None when its 2D box is not in
    the crop. The 3D box stays (the camera is the same; K's principal point moves). The 2D box is cut to the
    crop, and the truncation grows by the share of the box the crop cuts off: 1 - (1 - t) * kept / whole."""
    b = np.asarray(box.box2d, dtype=np.float64)
    x1, x2 = max(b[0] - left, 0.0), min(b[2] - left, width - 1.0)
    if x2 <= x1:
        return None
    kept = (x2 - x1) / (b[2] - b[0])  # > 0: the box is wider than what the crop keeps of it
    truncation = 1.0 - (1.0 - box.truncation) * kept
    return replace(box, box2d=np.array([x1, b[1], x2, b[3]]), truncation=float(truncation))


# Colour jitter (torchvision's definitions, applied in the fixed order brightness, contrast, saturation, hue).


@dataclass
class JitterParams:
    """Factors drawn once per window: brightness/contrast/saturation multipliers, hue shift (turns)."""

    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0
    gamma: float = 1.0
    gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    vignetting: float = 0.0
    blur_sigma: float = 0.0
    noise_std: float = 0.0
    noise_seed: int = 0

    @classmethod
    def sample(cls, rng: np.random.Generator, cfg: AugmentConfig) -> JitterParams:
        u = rng.uniform(-1.0, 1.0, size=4)
        p = cls(1 + cfg.brightness * u[0], 1 + cfg.contrast * u[1], 1 + cfg.saturation * u[2], cfg.hue * u[3])
        if cfg.gamma or cfg.white_balance or cfg.vignetting or cfg.blur_sigma or cfg.noise_std:
            # drawn only when on, so that the paper's form draws exactly the numbers it always drew
            v = rng.uniform(-1.0, 1.0, size=4)
            w = rng.uniform(0.0, 1.0, size=3)
            p = replace(p, gamma=float(np.exp(cfg.gamma * v[0])),
                        gains=tuple(float(1 + cfg.white_balance * x) for x in v[1:]),
                        vignetting=float(cfg.vignetting * w[0]), blur_sigma=float(cfg.blur_sigma * w[1]),
                        noise_std=float(cfg.noise_std * w[2]), noise_seed=int(rng.integers(2**31)))
        return p


def color_jitter(image: np.ndarray, p: JitterParams, frame: int = 0) -> np.ndarray:
    """Jitter an (H, W, 3) float32 RGB image in [0, 1]; each step clips to [0, 1] like torchvision.

    Then the camera-appearance steps (`camera_appearance`; `frame` picks the window frame's own noise)."""
    img = np.clip(image * p.brightness, 0.0, 1.0)
    mean = float((img @ GREY).mean())
    img = np.clip(p.contrast * img + (1 - p.contrast) * mean, 0.0, 1.0)
    grey = (img @ GREY)[..., None]
    img = np.clip(p.saturation * img + (1 - p.saturation) * grey, 0.0, 1.0).astype(np.float32)
    if p.hue != 0.0:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)  # float32: H in degrees [0, 360)
        hsv[..., 0] = (hsv[..., 0] + 360.0 * p.hue) % 360.0
        img = np.clip(cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB), 0.0, 1.0)
    return camera_appearance(img.astype(np.float32), p, frame)


def camera_appearance(image: np.ndarray, p: JitterParams, frame: int = 0) -> np.ndarray:
    """Gamma, white balance, vignetting, blur and noise of `p` on an (H, W, 3) float32 image in [0, 1].

    Identity (the same array) when all are off. The noise of frame `frame` of a window is its own draw.
    """
    if p.gamma == 1.0 and p.gains == (1.0, 1.0, 1.0) and not (p.vignetting or p.blur_sigma or p.noise_std):
        return image
    img = image
    if p.gamma != 1.0:
        img = np.power(img, np.float32(p.gamma))
    if p.gains != (1.0, 1.0, 1.0):
        img = img * np.asarray(p.gains, dtype=np.float32)
    if p.vignetting:
        h, w = img.shape[:2]
        y, x = np.ogrid[:h, :w]
        r2 = ((x - (w - 1) / 2) / (w / 2)) ** 2 + ((y - (h - 1) / 2) / (w / 2)) ** 2  # 1 at the side edges
        img = img * (1.0 - p.vignetting * np.clip(r2, 0.0, 2.0) / 2.0).astype(np.float32)[..., None]
    if p.blur_sigma >= 0.3:
        img = cv2.GaussianBlur(img, (0, 0), p.blur_sigma)
    if p.noise_std:
        noise = np.random.default_rng([p.noise_seed, frame]).normal(0.0, p.noise_std, img.shape)
        img = img + noise.astype(np.float32)
    return np.clip(img, 0.0, 1.0).astype(np.float32)
