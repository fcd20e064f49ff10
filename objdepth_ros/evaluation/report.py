"""Turning evaluation results into what users read: text tables, LaTeX rows, JSON files and PNG plots.

Results are the dicts of `DepthEvaluator.result()`, `evaluate_odometry()` and `DetectionResult.to_json()`;
tables print the metrics in the published column order, LaTeX rows are Monodepth2's
`("&{: 8.3f}  " * 7).format(...) + "\\\\"`. Files are written atomically (temporary file + os.replace).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_text
from .depth import METRICS
from .detection import DIFFICULTIES, DetectionResult

DEPTH_HEADER = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _clean(value):
    """JSON-safe copy: NaN/inf -> None, NumPy scalars and arrays -> Python numbers and lists."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_json(path: str | Path, data: dict) -> None:
    """Write `data` as indented JSON, NaN as null, atomically."""
    write_text(path, json.dumps(_clean(data), indent=2, allow_nan=False) + "\n")


def latex_row(values: Sequence[float | None]) -> str:
    """Monodepth2's LaTeX row: `&   0.115  &   0.903 ... \\\\` (missing values as `-`)."""
    return "".join(f"&{v: 8.3f}  " if v is not None else "&       -  " for v in values) + "\\\\"


def _fmt(v: float | None, width: int = 9, digits: int = 3) -> str:
    return f"{v:{width}.{digits}f}" if v is not None else f"{'-':>{width}}"


def depth_table(result: dict) -> str:
    """The depth metrics: overall, median-scaled, moving/static, per distance bin; then LaTeX rows."""
    head = f"{'':<22}{'pixels':>11}" + "".join(f"{m:>9}" for m in DEPTH_HEADER)
    lines = [
        f"depth: {result['frames']} frames, crop {'on' if result['crop'] else 'off'}, "
        f"depth range ({result['min_depth']:g}, {result['max_depth']:g}) m",
        head,
    ]

    def row(label: str, block: dict, pixels: int | None) -> str:
        return f"{label:<22}{pixels if pixels is not None else '':>11}" + "".join(
            _fmt(block[m]) for m in METRICS
        )

    lines.append(row("unscaled", result["unscaled"], result["pixels"]))
    lines.append(row("median scaled", result["median_scaled"], result["pixels"]))
    for name in ("moving", "static"):
        part = result.get(name)
        if part:
            lines.append(row(f"{name} (unscaled)", part["unscaled"], part["pixels"]))
            lines.append(row(f"{name} (median sc.)", part["median_scaled"], part["pixels"]))
    for b in result["by_distance"]:
        if b["pixels"]:
            lines.append(row(f"{b['min']:g}-{b['max']:g} m (unscaled)", b["unscaled"], b["pixels"]))
    r = result["median_ratio"]
    lines.append(f"Scaling ratios | med: {r['median']:0.3f} | std: {r['std']:0.3f}")
    spread = result.get("spread")
    if spread:
        lines.append(f"Spread (std of log depth per image) | prediction: {spread['pred_log_std']:0.3f} | "
                     f"ground truth: {spread['gt_log_std']:0.3f}"
                     + (" | CONSTANT PREDICTION: the depth network has collapsed" if spread["constant"] else ""))
    if result.get("invalid_prediction_pixels"):
        lines.append(f"warning: {result['invalid_prediction_pixels']} evaluated ground-truth pixels had no valid "
                     "prediction (NaN or <= 0) and were left out")
    lines.append("LaTeX (unscaled):      " + latex_row([result["unscaled"][m] for m in METRICS]))
    lines.append("LaTeX (median scaled): " + latex_row([result["median_scaled"][m] for m in METRICS]))
    return "\n".join(lines)


def odometry_table(result: dict) -> str:
    """Snippet ATE (published protocol) and the unscaled metric errors, pooled and per sequence."""
    s = result["snippet_ate"]
    lines = [
        f"odometry: {result['frames']} frames, {len(result['sequences'])} sequence(s), "
        f"{result['snippets']} snippets of {result['track_length']} frames",
        f"Trajectory error ({result['track_length']}-frame snippets, scale aligned): {s['mean']:0.4f}, "
        f"std: {s['std']:0.4f}",
        f"{'sequence':<28}{'frames':>7}{'dist m':>9}{'ATE m':>9}{'ATErig m':>10}{'RTE m':>9}{'RTE %':>8}"
        f"{'RRE deg':>9}{'scale':>8}{'scale med':>10}",
    ]
    for name, e in result["sequences"].items():
        lines.append(
            f"{name:<28}{e['frames']:>7}{e['distance']:>9.2f}{e['ate']:>9.3f}{e['ate_rigid']:>10.3f}{e['rte']:>9.4f}"
            f"{_fmt(e['rte_percent'], 8, 2)}{e['rre_deg']:>9.3f}{_fmt(e['scale_ratio'], 8, 3)}"
            f"{_fmt(e['scale_ratio_median'], 10, 3)}"
        )
    lines.append(
        f"{'all (no scale alignment)':<28}{result['frames']:>7}{'':>9}{result['ate']:>9.3f}{'':>10}"
        f"{result['rte']:>9.4f}{_fmt(result['rte_percent'], 8, 2)}{'':>9}{_fmt(result['scale_ratio'], 8, 3)}"
        f"{_fmt(result['scale_ratio_median'], 10, 3)}"
    )
    lines.append("LaTeX (snippet ATE mean, std, unscaled ATE, RTE %, scale): "
                 + latex_row([s["mean"], s["std"], result["ate"], result["rte_percent"], result["scale_ratio"]]))
    return "\n".join(lines)


def detection_table(result: dict) -> str:
    """AP|R11 and AP|R40 (easy / moderate / hard) per class and metric at the strict and (when present) loose
    overlaps, the errors of matched boxes by distance (when present), then LaTeX rows per class."""
    lines = [
        f"objects: {result['frames']} frames",
        f"{'class':<12}{'metric':<7}{'IoU':>5}  {'AP|R11 easy   mod   hard':>24}  {'AP|R40 easy   mod   hard':>24}",
    ]
    loose = result.get("loose", {}).get("classes", {})
    for cls, entry in result["classes"].items():
        lines += _ap_rows(cls, entry)
        lines += _ap_rows(cls, loose.get(cls, {}))
        n = entry["num_gt"]
        lines.append(f"{'':<12}ground truth easy / moderate / hard: {n['easy']} / {n['moderate']} / {n['hard']}")
    errors = result.get("errors")
    if errors:
        for cls, entry in errors["classes"].items():
            lines += _error_rows(cls, entry, errors["match_iou_2d"])
    for name, block in (("", result["classes"]), (" loose", loose)):
        for cls, entry in block.items():
            iou = entry["min_overlap"]["bev"]
            vals = [entry[m]["AP40"][d] for m in ("3d", "bev") if m in entry for d in DIFFICULTIES]
            lines.append(f"LaTeX {cls} AP|R40{name} IoU {iou:.2f} (3D e/m/h, BEV e/m/h): " + _latex_ap(vals))
    return "\n".join(lines)


def _ap_rows(cls: str, entry: dict) -> list[str]:
    """One table row per metric of a class entry of `DetectionResult.to_json()`."""
    rows = []
    for metric in ("bbox", "bev", "3d", "aos"):
        if metric not in entry:
            continue
        iou = entry["min_overlap"]["bbox" if metric == "aos" else metric]
        r11 = "".join(_fmt(entry[metric]["AP11"][d], 8, 2) for d in DIFFICULTIES)
        r40 = "".join(_fmt(entry[metric]["AP40"][d], 8, 2) for d in DIFFICULTIES)
        rows.append(f"{cls:<12}{metric:<7}{iou:>5.2f}  {r11}  {r40}")
    return rows


def _error_rows(cls: str, entry: dict, match_iou: float) -> list[str]:
    """The error breakdown of one class (`evaluation.detection.error_breakdown`): overall, then by depth."""
    rows = [
        f"{cls} errors of matched boxes (2D IoU >= {match_iou:g}), medians unless said:",
        f"{'depth m':<10}{'GT':>7}{'matched':>8}{'dz m':>8}{'dz %':>7}{'bias m':>8}{'BEV m':>8}{'ry deg':>8}"
        f"{'flip %':>8}{'l m':>7}{'h m':>7}{'w m':>7}",
    ]

    def pct(v: float | None) -> float | None:
        return None if v is None else 100 * v

    bins = [(f"{b['min']:g}+" if b["max"] in (None, math.inf) else f"{b['min']:g}-{b['max']:g}", b)
            for b in entry["by_distance"]]
    for label, b in [("all", entry["all"]), *bins]:
        size = b["size_error_m"]
        rows.append(
            f"{label:<10}{b['gt']:>7}{b['matched']:>8}{_fmt(b['depth_error_m'], 8, 2)}"
            f"{_fmt(pct(b['depth_error_rel']), 7, 1)}{_fmt(b['depth_bias_m'], 8, 2)}"
            f"{_fmt(b['center_error_bev_m'], 8, 2)}"
            f"{_fmt(b['orientation_error_deg'], 8, 1)}{_fmt(pct(b['orientation_flipped']), 8, 1)}"
            f"{_fmt(size['l'], 7, 2)}{_fmt(size['h'], 7, 2)}{_fmt(size['w'], 7, 2)}"
        )
    return rows


def _latex_ap(values: Sequence[float | None]) -> str:
    return " & ".join(f"{v:.2f}" if v is not None else "-" for v in values) + " \\\\"


# ----------------------------------------------------------------------------------------------- plots


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")


def plot_pr_curves(result: DetectionResult, out_dir: str | Path) -> list[Path]:
    """One PNG per class: interpolated precision over the 41 recall positions, per metric and difficulty."""
    plt = _figure()
    recall = np.linspace(0, 1, 41)
    paths = []
    for cls, by_metric in result.curves.items():
        fig, axes = plt.subplots(1, len(by_metric), figsize=(4.2 * len(by_metric), 3.4), squeeze=False)
        for ax, (metric, by_diff) in zip(axes[0], by_metric.items(), strict=True):
            for diff, curve in by_diff.items():
                label = f"{diff} (R40 {curve.ap40:.1f})" if curve.ap40 is not None else f"{diff} (no GT)"
                ax.plot(recall, curve.precision, label=label)
            ax.set_title(f"{cls} {metric}, IoU {result.min_overlaps[cls][metric]:.2f}")
            ax.set_xlabel("recall")
            ax.set_ylabel("precision")
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        path = Path(out_dir) / f"pr_{cls.lower()}.png"
        _save(fig, path)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_depth_by_distance(result: dict, out_dir: str | Path) -> Path:
    """abs rel and RMSE per ground-truth distance bin, unscaled and median-scaled."""
    plt = _figure()
    bins = [b for b in result["by_distance"] if b["pixels"]]
    centres = [(b["min"] + b["max"]) / 2 for b in bins]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, metric in zip(axes, ("abs_rel", "rmse"), strict=True):
        for key, style in (("unscaled", "o-"), ("median_scaled", "s--")):
            ax.plot(centres, [b[key][metric] for b in bins], style, label=key.replace("_", " "))
        ax.set_xlabel("ground-truth depth (m), bin centre")
        ax.set_ylabel(metric + (" (m)" if metric == "rmse" else ""))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"depth error by distance ({result['frames']} frames)")
    path = Path(out_dir) / "depth_by_distance.png"
    _save(fig, path)
    plt.close(fig)
    return path


def top_view(poses: np.ndarray) -> np.ndarray:
    """(N, 2) camera positions (x right, z forward) in the first camera's frame: a top view for plots."""
    poses = np.asarray(poses, dtype=np.float64)
    rel = np.linalg.inv(poses[0]) @ poses
    return rel[:, [0, 2], 3]


def plot_trajectories(sequences: dict[str, tuple[np.ndarray, np.ndarray]], out_dir: str | Path) -> Path:
    """Top view of true and predicted camera paths (no scale alignment), one panel per sequence."""
    plt = _figure()
    n = len(sequences)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 4.2), squeeze=False)
    for ax, (name, (gt, pred)) in zip(axes[0], sequences.items(), strict=True):
        g, p = top_view(gt), top_view(pred)
        ax.plot(g[:, 0], g[:, 1], "k-", label="ground truth")
        ax.plot(p[:, 0], p[:, 1], "r--", label="predicted")
        ax.plot(g[0, 0], g[0, 1], "ko")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m, right)")
        ax.set_ylabel("z (m, forward)")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    path = Path(out_dir) / "trajectory_top_view.png"
    _save(fig, path)
    plt.close(fig)
    return path
