"""Sample images for the run folder: target, disparity, a synthesized view and the per-pixel error."""

from __future__ import annotations

import numpy as np
import torch
from matplotlib import colormaps


def _rgb(x: torch.Tensor) -> np.ndarray:
    return (x.detach().float().clamp(0, 1).permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)


def _colormap(x: torch.Tensor, name: str) -> np.ndarray:
    """(H, W) map -> RGB uint8 with `name`, normalised to its 95th percentile (robust to outliers)."""
    a = x.detach().float().cpu().numpy()
    hi = float(np.percentile(a, 95)) or 1.0
    return (colormaps[name](np.clip(a / hi, 0, 1))[..., :3] * 255).astype(np.uint8)


def sample_panel(visuals: dict, index: int = 0) -> np.ndarray:
    """One window as a 2x2 panel: target | disparity (magma) / synthesized from t+1 | min error (viridis)."""
    target = _rgb(visuals["target"][index])
    disp = _colormap(visuals["disp"][index, 0], "magma")
    if disp.shape[:2] != target.shape[:2]:
        import cv2

        disp = cv2.resize(disp, target.shape[1::-1], interpolation=cv2.INTER_NEAREST)
    synth = _rgb(visuals["synth"][index, -1]) if visuals.get("synth") is not None else np.zeros_like(target)
    err = visuals.get("error")
    err = _colormap(err[index, 0], "viridis") if err is not None else np.zeros_like(target)
    return np.concatenate([np.concatenate([target, disp], 1), np.concatenate([synth, err], 1)], 0)
