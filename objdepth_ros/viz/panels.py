"""One frame as a panel (image + cuboids, depth, error vs ground truth, top view), contact sheets of
panels, and PNG writing (atomic)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from ..atomic import write_bytes
from ..evaluation.depth import MAX_DEPTH, MIN_DEPTH, evaluation_mask, resize_depth
from ..geometry.camera import scale_intrinsics
from ..records import Frame, Prediction
from .colormaps import colorize_depth, colorize_error, colour_bar, depth_lut, error_lut
from .cuboids import FONT, GT_COLOUR, draw_cuboids, put_text
from .topview import BevView, birds_eye_view

BAND = 16  # caption strip above each tile, pixels
MAX_TILE_WIDTH = 960  # larger images are shrunk for the panels


def depth_error(pred: np.ndarray, gt: np.ndarray, min_depth: float = MIN_DEPTH,
                max_depth: float = MAX_DEPTH) -> tuple[np.ndarray, float | None]:
    """Signed relative error (pred - gt) / gt at the ground truth's resolution (NaN where gt is invalid)
    and its mean absolute value (the per-image abs rel, no crop, no scaling; None without valid pixels).

    The prediction is resized and clamped as the depth evaluation does (evaluation.depth).
    """
    gt = np.asarray(gt, dtype=np.float32)
    pred = np.clip(resize_depth(pred, *gt.shape[:2]), min_depth, max_depth)
    valid = evaluation_mask(gt, crop=False, min_depth=min_depth, max_depth=max_depth) & np.isfinite(pred)
    rel = np.full(gt.shape, np.nan, np.float32)
    rel[valid] = (pred[valid] - gt[valid]) / gt[valid]
    return rel, (float(np.abs(rel[valid]).mean()) if valid.any() else None)


def _band(width: int, title: str, legend: tuple[np.ndarray, str, str] | None = None) -> np.ndarray:
    """Caption strip: title on the left, an optional colour bar (lut, low label, high label) on the right."""
    band = np.full((BAND, width, 3), 28, np.uint8)
    put_text(band, title, (3, BAND - 4))
    if legend is not None:
        lut, lo, hi = legend
        (lw, _), _ = cv2.getTextSize(lo, FONT, 0.33, 1)
        (hw, _), _ = cv2.getTextSize(hi, FONT, 0.33, 1)
        bar_w = max(min(110, width // 4), 8)
        x1 = width - hw - 6
        x0 = x1 - bar_w - 4
        if x0 - lw - 4 > width // 3:
            band[3:BAND - 3, x0:x0 + bar_w] = colour_bar(bar_w, BAND - 6, lut)
            put_text(band, lo, (x0 - lw - 3, BAND - 4), scale=0.33)
            put_text(band, hi, (x1, BAND - 4), scale=0.33)
    return band


def _tile(img: np.ndarray, title: str, legend=None) -> np.ndarray:
    return np.concatenate([_band(img.shape[1], title, legend), img], 0)


def _fit(img: np.ndarray, width: int, height: int) -> np.ndarray:
    if img.shape[:2] == (height, width):
        return img
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_NEAREST)


def render_panel(frame: Frame | None, pred: Prediction | None, *, pred_path: Sequence[np.ndarray] = (),
                 gt_path: Sequence[np.ndarray] = (), max_depth: float = MAX_DEPTH, max_rel: float = 0.5,
                 title: str = "", max_tile_width: int = MAX_TILE_WIDTH, view: BevView | None = None) -> np.ndarray:
    """One frame as a panel: image + cuboids, depth, error vs ground truth (when both depths exist) stacked on
    the left; the bird's-eye view on the right. Works with ground truth only, prediction only, or both.

    Ground-truth cuboids are drawn white when predictions are drawn too, in class colours otherwise.
    """
    if frame is None and pred is None:
        raise ValueError("render_panel needs a frame, a prediction or both")
    if frame is not None:
        base, K = frame.image, frame.K
    else:  # no camera image: draw the cuboids over the predicted depth
        base, K = colorize_depth(pred.depth, max_depth), pred.K
    h0, w0 = base.shape[:2]
    s = min(1.0, max_tile_width / w0)
    w, h = max(int(round(w0 * s)), 1), max(int(round(h0 * s)), 1)
    K = scale_intrinsics(K, w / w0, h / h0)
    base = np.asarray(base, np.uint8)
    if (w, h) != (w0, h0):
        base = cv2.resize(base, (w, h), interpolation=cv2.INTER_AREA)
    gt_objects = (frame.objects or []) if frame is not None else []
    pred_objects = pred.objects if pred is not None else []
    img = draw_cuboids(base, gt_objects, K, colour=GT_COLOUR if pred is not None else None,
                       thickness=1 if pred is not None else 2, labels=pred is None)
    img = draw_cuboids(img, pred_objects, K)
    what = "prediction" if pred is not None else "ground truth"
    tiles = [_tile(img, f"{title} image + cuboids ({what}{' + gt' if pred is not None and gt_objects else ''})")]
    gt_depth = frame.depth if frame is not None else None
    depth = pred.depth if pred is not None else gt_depth
    legend = (depth_lut(MAX_DEPTH), "far", "near")
    if depth is not None:
        tiles.append(_tile(_fit(colorize_depth(depth, max_depth), w, h), f"depth ({what})", legend))
    if pred is not None and gt_depth is not None:
        rel, abs_rel = depth_error(pred.depth, gt_depth, max_depth=max_depth)
        label = f"abs rel {abs_rel:.3f}" if abs_rel is not None else "abs rel: no valid gt"
        pct = f"{max_rel * 100:.0f}%"
        tiles.append(_tile(_fit(colorize_error(rel, max_rel), w, h), f"error vs gt, {label}",
                           (error_lut(), f"-{pct}", f"+{pct}")))
    left = np.concatenate(tiles, 0)
    pred_odom = [] if pred is None or pred.T_odom_camera is None else list(pred_path)
    gt_odom = [] if frame is None or frame.T_odom_camera is None else list(gt_path)
    bev = birds_eye_view(left.shape[0] - BAND, pred_objects=pred_objects, gt_objects=gt_objects, pred_path=pred_odom,
                         gt_path=gt_odom, K=K, image_width=w, view=view,
                         gt_colour=GT_COLOUR if pred is not None else None)
    return np.concatenate([left, _tile(bev, "top view")], 1)


def contact_sheet(images: Sequence[np.ndarray], columns: int = 4, tile_width: int = 480,
                  labels: Sequence[str] | None = None, gap: int = 4) -> np.ndarray:
    """A grid of `images` (RGB uint8), each shrunk to `tile_width` (aspect of the first image), labelled."""
    if not images:
        raise ValueError("contact_sheet needs at least one image")
    h0, w0 = images[0].shape[:2]
    tw = min(tile_width, w0)
    th = max(int(round(h0 * tw / w0)), 1)
    columns = max(1, min(columns, len(images)))
    rows = -(-len(images) // columns)
    sheet = np.full((rows * (th + gap) + gap, columns * (tw + gap) + gap, 3), 255, np.uint8)
    for n, img in enumerate(images):
        r, c = divmod(n, columns)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y:y + th, x:x + tw] = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA)
        if labels is not None:
            put_text(sheet, labels[n], (x + 3, y + th - 4), background=(0, 0, 0))
    return sheet


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG atomically (temporary file + os.replace)."""
    path = Path(path)
    ok, data = cv2.imencode(".png", np.ascontiguousarray(rgb[..., ::-1]))
    if not ok:
        raise ValueError(f"could not encode an image of shape {rgb.shape} as PNG")
    write_bytes(path, data.tobytes())
    return path
