"""Depth metrics to the KITTI Eigen protocol as Monodepth2's `evaluate_depth.py` computes them.

Per image: the predicted depth is turned into disparity (1 / depth), resized to the ground-truth size with
`cv2.resize` (bilinear) and inverted again, as Monodepth2 resizes its disparity output; pixels count where
`min_depth < gt < max_depth` inside the Garg/Eigen crop (switchable); the prediction is clamped to
[min_depth, max_depth] after optional per-image median scaling (`median(gt) / median(pred)`); the seven
metrics are computed per image and averaged over images. Beyond the published protocol the same metrics are
reported on moving-object pixels, on static pixels and per ground-truth distance bin, and without any
scaling, since metric scale is what this project claims to recover; and the spread of the prediction
(per-image std of log depth, next to the ground truth's), because a collapsed network that predicts one
depth everywhere still scores plausible-looking median-scaled numbers (about 0.55 abs rel on KITTI-like
drives): `spread.constant` flags it.

Frames of a KITTI split list ("date/drive_sync frame side") are identified by the bag's name (the drive
folder name, e.g. `2011_09_26_drive_0002_sync`, with or without `.mcap`) and the frame's 0-based position
in the bag's stamp order (the KITTI frame number); see docs/evaluation.md.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from ..records import ObjectBox

CONSTANT_LOG_STD = 0.05  # a prediction whose log depth varies less than this per image is "constant"
MIN_DEPTH = 1e-3
MAX_DEPTH = 80.0
# Garg/Eigen crop as fractions of (height, height, width, width): rows [top, bottom), cols [left, right).
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
DISTANCE_BINS = (0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)

# per-pixel terms whose per-image means give the metrics: |e|/g, e^2/g, e^2, (log g - log p)^2, three deltas
_N_TERMS = 7


def garg_crop(height: int, width: int) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) of the Garg/Eigen crop, truncated to int as Monodepth2 does.

    For a 375x1242 KITTI frame this is rows 153:371 and columns 44:1197.
    """
    f = GARG_CROP
    return int(f[0] * height), int(f[1] * height), int(f[2] * width), int(f[3] * width)


def evaluation_mask(
    gt: np.ndarray, crop: bool = True, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH
) -> np.ndarray:
    """Pixels that count: `min_depth < gt < max_depth` (NaN never counts), inside the Garg crop if `crop`."""
    with np.errstate(invalid="ignore"):
        mask = (gt > min_depth) & (gt < max_depth)
    if crop:
        top, bottom, left, right = garg_crop(*gt.shape[:2])
        inside = np.zeros_like(mask)
        inside[top:bottom, left:right] = True
        mask &= inside
    return mask


def resize_depth(depth: np.ndarray, height: int, width: int) -> np.ndarray:
    """Depth at (height, width) by bilinear resizing of the disparity 1/depth (Monodepth2's order).

    Invalid input depths (NaN, <= 0) come out NaN wherever they influence the interpolation.
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"predicted depth must be a 2D (H, W) array, got shape {depth.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = np.where(np.isfinite(depth) & (depth > 0), 1.0 / depth, np.nan).astype(np.float32)
    if disp.shape != (height, width):
        disp = cv2.resize(disp, (width, height), interpolation=cv2.INTER_LINEAR)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(disp > 0, 1.0 / disp, np.nan).astype(np.float32)


def compute_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """Monodepth2's `compute_errors` on matching 1D arrays of valid pixels (metres, pred > 0)."""
    gt, pred = np.asarray(gt, dtype=np.float64), np.asarray(pred, dtype=np.float64)
    if gt.shape != pred.shape or gt.size == 0:
        raise ValueError(f"compute_errors needs two equal, non-empty arrays; got {gt.shape} and {pred.shape}")
    return dict(zip(METRICS, _metrics_from_means(_terms(gt, pred).mean(axis=1)), strict=True))


def median_ratio(gt: np.ndarray, pred: np.ndarray) -> float:
    """Per-image median scaling factor median(gt) / median(pred) (Monodepth2, monocular models)."""
    return float(np.median(gt) / np.median(pred))


def _terms(gt: np.ndarray, pred: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """(7, N) per-pixel terms whose means are abs rel, sq rel, MSE, MSE of logs and the three deltas."""
    out = np.empty((_N_TERMS, gt.size)) if out is None else out
    err = gt - pred
    np.abs(err, out=out[0])
    out[0] /= gt
    np.square(err, out=out[2])
    np.divide(out[2], gt, out=out[1])
    np.subtract(np.log(gt), np.log(pred), out=out[3])
    np.square(out[3], out=out[3])
    thresh = np.maximum(gt / pred, pred / gt)
    for k in range(3):
        out[4 + k] = thresh < 1.25 ** (k + 1)
    return out


def _metrics_from_means(means: np.ndarray) -> np.ndarray:
    """(…, 7) term means -> (…, 7) metrics: RMSEs are square roots of the mean squares."""
    out = np.array(means, dtype=np.float64, copy=True)
    out[..., 2] = np.sqrt(out[..., 2])
    out[..., 3] = np.sqrt(out[..., 3])
    return out


def motion_masks(instances: np.ndarray, objects: list[ObjectBox]) -> tuple[np.ndarray, np.ndarray]:
    """(moving, static) pixel masks from an instance image and the objects' `moving` flags.

    Moving: pixels of objects with `moving=True`. Static: background (id 0) and objects with `moving=False`.
    Pixels of objects whose motion is unknown (`moving=None`, or an id with no object) are in neither.
    """
    moving_ids = [o.track_id for o in objects if o.moving is True]
    static_ids = [0] + [o.track_id for o in objects if o.moving is False]
    return np.isin(instances, moving_ids), np.isin(instances, static_ids)


class DepthEvaluator:
    """Accumulates per-image depth errors; `result()` gives the protocol's averages as a JSON-ready dict.

    Streaming (one image at a time) keeps memory flat however many frames a bag holds.
    """

    def __init__(
        self,
        crop: bool = True,
        min_depth: float = MIN_DEPTH,
        max_depth: float = MAX_DEPTH,
        bins: tuple[float, ...] = DISTANCE_BINS,
    ) -> None:
        if not 0 <= min_depth < max_depth:
            raise ValueError(f"need 0 <= min_depth < max_depth, got {min_depth}, {max_depth}")
        if len(bins) < 2 or any(b1 <= b0 for b0, b1 in zip(bins, bins[1:])):
            raise ValueError(f"distance bins must be increasing edges, got {bins}")
        self.crop, self.min_depth, self.max_depth = crop, min_depth, max_depth
        self.bins = np.asarray(bins, dtype=np.float64)
        self.ratios: list[float] = []
        # per image, per scaling (0 unscaled, 1 median-scaled): (groups, 7) metric rows, NaN where empty
        self._rows: list[np.ndarray] = []
        self._pixels: list[np.ndarray] = []
        self.invalid_prediction_pixels = 0
        self.motion_known = 0
        self.log_std: list[tuple[float, float]] = []  # per image: std of log depth, (prediction, ground truth)

    @property
    def frames(self) -> int:
        return len(self._rows)

    def add(
        self,
        pred_depth: np.ndarray,
        gt_depth: np.ndarray,
        moving: np.ndarray | None = None,
        static: np.ndarray | None = None,
    ) -> None:
        """Score one image: prediction at any size, ground truth (H, W) NaN-unknown, optional (H, W) masks."""
        gt = np.asarray(gt_depth, dtype=np.float32)
        if gt.ndim != 2:
            raise ValueError(f"ground-truth depth must be (H, W), got shape {gt.shape}")
        for name, m in (("moving", moving), ("static", static)):
            if m is not None and m.shape != gt.shape:
                raise ValueError(f"{name} mask has shape {m.shape}, ground truth {gt.shape}")
        pred = resize_depth(pred_depth, *gt.shape)
        mask = evaluation_mask(gt, self.crop, self.min_depth, self.max_depth)
        bad = mask & ~(np.isfinite(pred) & (pred > 0))
        self.invalid_prediction_pixels += int(bad.sum())
        mask &= ~bad
        if not mask.any():
            raise ValueError(
                "no pixel of this frame has valid ground truth and prediction inside the evaluation mask"
            )
        idx = np.flatnonzero(mask)  # integer indexing: several times faster than boolean masks here
        g, p = gt.ravel()[idx].astype(np.float64), pred.ravel()[idx].astype(np.float64)
        ratio = median_ratio(g, p)
        self.ratios.append(ratio)
        self.log_std.append((float(np.log(p).std()), float(np.log(g).std())))
        # group label per pixel: motion class (0 moving, 1 static, 2 unknown) x distance bin (last = outside)
        n_bins = len(self.bins) - 1
        bin_idx = np.searchsorted(self.bins, g, side="right") - 1
        bin_idx[(bin_idx < 0) | (bin_idx >= n_bins)] = n_bins
        motion = np.full(g.shape, 2, dtype=np.int64)
        if moving is not None and static is not None:
            self.motion_known += 1
            motion[np.asarray(static).ravel()[idx]] = 1
            motion[np.asarray(moving).ravel()[idx]] = 0
        labels = motion * (n_bins + 1) + bin_idx
        n_cells = 3 * (n_bins + 1)
        counts = np.bincount(labels, minlength=n_cells).reshape(3, n_bins + 1)
        group_counts = self._group(counts[..., None])[:, 0]
        # terms of both scalings (unscaled, median-scaled) summed per cell in one bincount
        terms = np.empty((2, _N_TERMS, g.size))
        for s, scale in enumerate((1.0, ratio)):
            _terms(g, np.clip(p * scale, self.min_depth, self.max_depth), terms[s])
        slots = (np.arange(2 * _N_TERMS) * n_cells)[:, None] + labels[None, :]
        sums = np.bincount(slots.ravel(), terms.ravel(), minlength=2 * _N_TERMS * n_cells)
        sums = sums.reshape(2, _N_TERMS, 3, n_bins + 1).transpose(0, 2, 3, 1)  # (scaling, motion, bin, term)
        rows = []
        for s in range(2):
            with np.errstate(invalid="ignore", divide="ignore"):
                means = self._group(sums[s]) / group_counts[:, None]
            rows.append(_metrics_from_means(np.where(group_counts[:, None] > 0, means, np.nan)))
        self._rows.append(np.stack(rows))
        self._pixels.append(group_counts)

    @staticmethod
    def _group(cells: np.ndarray) -> np.ndarray:
        """(3, bins+1, k) motion x bin cells -> (3 + bins, k): all, moving, static, then each in-range bin."""
        return np.concatenate([cells.sum((0, 1))[None], cells[0].sum(0)[None], cells[1].sum(0)[None],
                               cells[:, :-1].sum(0)], 0)

    def result(self) -> dict:
        """Averages over images (each image weighs the same, as in Monodepth2), JSON-ready."""
        if not self._rows:
            raise ValueError("no frame was evaluated")
        rows = np.stack(self._rows)  # (frames, 2, groups, 7)
        pixels = np.stack(self._pixels)  # (frames, groups)

        def block(g: int) -> dict:
            present = pixels[:, g] > 0
            out = {"frames": int(present.sum()), "pixels": int(pixels[:, g].sum())}
            for s, key in enumerate(("unscaled", "median_scaled")):
                vals = rows[present, s, g].mean(0) if present.any() else np.full(_N_TERMS, np.nan)
                out[key] = {m: _num(v) for m, v in zip(METRICS, vals, strict=True)}
            return out

        ratios = np.asarray(self.ratios)
        med = float(np.median(ratios))
        overall = block(0)
        pred_std, gt_std = np.mean(self.log_std, axis=0)
        known = self.motion_known > 0
        return {
            "frames": self.frames,
            "pixels": overall["pixels"],
            "crop": self.crop,
            "min_depth": self.min_depth,
            "max_depth": self.max_depth,
            "unscaled": overall["unscaled"],
            "median_scaled": overall["median_scaled"],
            "median_ratio": {"median": med, "std": float(np.std(ratios / med)), "mean": float(ratios.mean())},
            "spread": {"pred_log_std": float(pred_std), "gt_log_std": float(gt_std),
                       "constant": bool(pred_std < CONSTANT_LOG_STD)},
            "moving": block(1) if known else None,
            "static": block(2) if known else None,
            "motion_frames": self.motion_known,
            "by_distance": [
                {"min": float(self.bins[i]), "max": float(self.bins[i + 1]), **block(3 + i)}
                for i in range(len(self.bins) - 1)
            ],
            "invalid_prediction_pixels": self.invalid_prediction_pixels,
        }


def _num(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)
