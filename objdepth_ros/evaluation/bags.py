"""Prediction bags scored against ground-truth bags: what `objdepth eval depth|odom|objects` computes.

Each function pairs the frames (`pairing`), runs the metric, and returns a `BagEvaluation`: the JSON result
(stable keys, docs/evaluation.md), the printed table, a function that writes the plots into a folder, and
warnings for the user.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from . import report
from .depth import DepthEvaluator, motion_masks
from .detection import LOOSE_OVERLAP, Boxes, error_breakdown, evaluate_detection
from .odometry import evaluate_odometry
from .pairing import PredCursor, check_pairs, gt_frames, paired_small, pred_stamps, stamps_list


@dataclass
class BagEvaluation:
    result: dict[str, Any]
    table: str
    plot: Callable[[Path], list[Path]]
    warnings: list[str] = field(default_factory=list)


def evaluate_depth_bags(pred: list[Path], gt: list[Path], split: Path | None = None, *, crop: bool = True,
                        min_depth: float = 1e-3, max_depth: float = 80.0) -> BagEvaluation:
    """Eigen depth metrics of every selected ground-truth frame against the prediction of the same stamp."""
    where = pred_stamps(pred)
    cursor = PredCursor(pred)
    ev = DepthEvaluator(crop=crop, min_depth=min_depth, max_depth=max_depth)
    seen, missing = [], []
    for _, frame in tqdm(gt_frames(gt, split, "depth"), desc="eval depth", unit="frame",
                         total=None if split else len(where)):
        seen.append(frame.stamp_ns)
        if frame.stamp_ns not in where:
            missing.append(frame.stamp_ns)
            continue
        p = cursor.get(where[frame.stamp_ns], frame.stamp_ns)
        moving = static = None
        objs = frame.objects
        if frame.instances is not None and objs is not None and (not objs or any(o.moving is not None for o in objs)):
            moving, static = motion_masks(frame.instances, objs)
        try:
            ev.add(p.depth, frame.depth, moving, static)
        except ValueError as err:
            raise ValueError(f"frame stamp {frame.stamp_ns} ns: {err}") from err
    check_pairs(seen, where, split)
    if not seen:
        raise ValueError("no ground-truth frame was selected")
    result = ev.result()
    return BagEvaluation(result, report.depth_table(result), lambda out: [report.plot_depth_by_distance(result, out)])


def evaluate_odometry_bags(pred: list[Path], gt: list[Path], split: Path | None = None) -> BagEvaluation:
    """Snippet ATE, ATE, RTE and scale of the predicted odometry, per ground-truth sequence (bag)."""
    pairs = paired_small(pred, gt, split, "odom", "eval odom")
    no_odom = [p.stamp_ns for _, _, p in pairs if p.T_odom_camera is None]
    if no_odom:
        raise ValueError(f"{len(no_odom)} predictions have no /objdepth/odom pose: stamps {stamps_list(no_odom)} ns")
    sequences: dict[str, tuple[list, list]] = {}
    for name, frame, p in pairs:
        gt_list, pred_list = sequences.setdefault(name, ([], []))
        gt_list.append(frame.T_odom_camera)
        pred_list.append(p.T_odom_camera)
    short = [n for n, (g, _) in sequences.items() if len(g) < 2]
    if short:
        raise ValueError(f"sequences {short} have fewer than 2 evaluated frames; odometry needs at least 2")
    arrays = {n: (np.array(g), np.array(p)) for n, (g, p) in sequences.items()}
    result = evaluate_odometry(list(arrays.values()), list(arrays))
    return BagEvaluation(result, report.odometry_table(result), lambda out: [report.plot_trajectories(arrays, out)])


def evaluate_object_bags(pred: list[Path], gt: list[Path], split: Path | None = None, *,
                         classes: tuple[str, ...] | list[str] = ("Car", "Pedestrian", "Cyclist")) -> BagEvaluation:
    """KITTI AP (2D, BEV, 3D, AOS), the loose-overlap BEV / 3D AP and the error breakdown by distance."""
    pairs = paired_small(pred, gt, split, "objects", "eval objects")
    gt_boxes = [Boxes.from_objects(f.objects) for _, f, _ in pairs]
    dt = [Boxes.from_objects(p.objects) for _, _, p in pairs]
    warnings = []
    if not any(len(d) for d in dt):
        warnings.append("no prediction holds any object; does the prediction bag have /objdepth/objects?")
    res = evaluate_detection(gt_boxes, dt, classes=classes)
    result = res.to_json()
    # the ports' second overlap set (BEV / 3D at IoU 0.5 for cars), and what limits BEV / 3D by distance
    result["loose"] = evaluate_detection(gt_boxes, dt, classes=classes, metrics=("bev", "3d"),
                                         min_overlaps=LOOSE_OVERLAP, compute_aos=False).to_json()
    result["errors"] = error_breakdown(gt_boxes, dt, classes=classes)
    return BagEvaluation(result, report.detection_table(result), lambda out: report.plot_pr_curves(res, out),
                         warnings)
