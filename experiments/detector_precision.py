"""Precision and recall of published cuboids against labelled frames, at the node's score threshold.

`objdepth eval objects` gives the KITTI APs, which rank detections by score over the whole curve; a robot
sees only what the node publishes (ObjectNet's boxes above `perception.score_threshold`). This counts those:
a published Car is correct when it matches a labelled Car (or Van / Truck, KITTI's neighbouring classes, so
that a car-like truck is not called a phantom) with 2D IoU >= 0.5, and localised when its bird's-eye centre
is also within max(1 m, 5 % of the distance) of that object's (issue 28's check). Each label is matched
once, highest IoU first. DontCare regions are not counted either way. Recall is also given over the
moderate labelled cars alone (KITTI's moderate: `evaluation.detection.objects_meet_difficulty`): the share
found and localised, issue 28's "cars within max(1 m, 5 %)".

    python experiments/detector_precision.py --pred PRED_BAG [PRED_BAG ...] --gt GT_BAG [GT_BAG ...] [--json OUT.json]
        [--thresholds T [T ...]] [--by-distance]

Several drives are pooled (the k-th prediction bag with the k-th ground-truth bag). `--thresholds` counts
only the published cars scoring at least each T, one summary line per T: record the predictions once at a
low `perception.score_threshold` and read off what each higher one would publish (NMS keeps the same boxes
above a threshold). `--by-distance` adds, per bird's-eye distance band of the moderate cars, the share found
in 2D and the share found and localised: where the misses are.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from objdepth_ros.bag.readers import read_frames, read_predictions
from objdepth_ros.evaluation.detection import objects_meet_difficulty
from objdepth_ros.geometry.iou import iou_2d

CAR_LIKE = ("Car", "Van", "Truck")


DISTANCE_BANDS = ((0, 10), (10, 20), (20, 30), (30, 40), (40, math.inf))  # metres, bird's-eye


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pred", type=Path, nargs="+", required=True)
    parser.add_argument("--gt", type=Path, nargs="+", required=True)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--thresholds", type=float, nargs="+", metavar="T",
                        help="count the published cars scoring >= each T (default: every recorded car)")
    parser.add_argument("--by-distance", action="store_true", help="moderate cars found / localised per distance band")
    args = parser.parse_args(argv)
    if len(args.pred) != len(args.gt):
        parser.error(f"{len(args.pred)} prediction bags but {len(args.gt)} ground-truth bags: give one of each a drive")
    thresholds = args.thresholds or [-math.inf]
    counts = {t: Counts() for t in thresholds}
    for pred_bag, gt_bag in zip(args.pred, args.gt):
        gts = {f.stamp_ns: (f.objects or [], f.image.shape[0])
               for f in read_frames(gt_bag, require=("image", "camera_info", "objects"))}
        for pred in read_predictions(pred_bag):
            labels, height = gts.get(pred.stamp_ns, ([], 0))
            gt = [o for o in labels if o.class_name in CAR_LIKE]
            mod = objects_meet_difficulty(gt, "moderate", height) & np.array([o.class_name == "Car" for o in gt], bool)
            for t in thresholds:
                cars = [o for o in pred.objects if o.class_name == "Car" and o.score >= t]
                counts[t].add(cars, gt, mod)
    summaries = [counts[t].summary(None if t == -math.inf else t, args.by_distance) for t in thresholds]
    for summary in summaries:
        print(json.dumps(summary))
    if args.json:
        args.json.write_text(json.dumps(summaries[0] if len(summaries) == 1 else summaries, indent=1))


class Counts:
    """Running counts of one threshold over the frames."""

    def __init__(self) -> None:
        self.published = self.correct = self.localised = self.labelled = self.found = 0
        self.moderate = np.zeros(len(DISTANCE_BANDS), int)
        self.moderate_found_2d = np.zeros(len(DISTANCE_BANDS), int)
        self.moderate_found = np.zeros(len(DISTANCE_BANDS), int)

    def add(self, cars: list, gt: list, moderate: np.ndarray) -> None:
        self.published += len(cars)
        self.labelled += sum(o.class_name == "Car" for o in gt)
        pairs = matches(cars, gt)
        for i, j in pairs.items():
            self.correct += 1
            self.found += int(gt[j].class_name == "Car")
            self.localised += int(localised(cars[i], gt[j]))
        matched = {j: i for i, j in pairs.items()}
        for j in np.flatnonzero(moderate):
            band = band_of(float(np.linalg.norm(gt[j].center[[0, 2]])))
            self.moderate[band] += 1
            if j in matched:
                self.moderate_found_2d[band] += 1
                self.moderate_found[band] += int(localised(cars[matched[j]], gt[j]))

    def summary(self, threshold: float | None, by_distance: bool) -> dict:
        n = self.published
        moderate, found = int(self.moderate.sum()), int(self.moderate_found.sum())
        out = {"published_cars": n, "correct_2d": self.correct, "localised_bev": self.localised,
               "labelled_cars": self.labelled, "labelled_cars_found": self.found,
               "precision_2d": self.correct / n if n else None, "precision_bev": self.localised / n if n else None,
               "recall_2d": self.found / self.labelled if self.labelled else None,
               "moderate_cars": moderate, "moderate_cars_localised": found,
               "recall_bev_moderate": found / moderate if moderate else None}
        if threshold is not None:
            out = {"threshold": threshold, **out}
        if by_distance:
            out["moderate_by_distance"] = [
                {"band_m": [lo, None if hi == math.inf else hi], "cars": int(m),
                 "found_2d": int(f2) / m if m else None, "found_localised": int(f) / m if m else None}
                for (lo, hi), m, f2, f in zip(DISTANCE_BANDS, self.moderate, self.moderate_found_2d,
                                              self.moderate_found)]
        return out


def band_of(distance: float) -> int:
    return next(k for k, (lo, hi) in enumerate(DISTANCE_BANDS) if lo <= distance < hi)


def localised(pred, gt) -> bool:
    """Issue 28's check: the bird's-eye centre within max(1 m, 5 % of the object's distance)."""
    d = np.linalg.norm(gt.center[[0, 2]])
    return bool(np.linalg.norm(pred.center[[0, 2]] - gt.center[[0, 2]]) <= max(1.0, 0.05 * d))


def matches(cars: list, gt: list) -> dict[int, int]:
    """Greedy 2D matching of one frame, highest IoU first, IoU >= 0.5: {published index: label index}."""
    out: dict[int, int] = {}
    if cars and gt:
        iou = np.asarray(iou_2d(np.stack([o.box2d for o in cars]), np.stack([o.box2d for o in gt])))
        used_gt: set[int] = set()
        for i, j in sorted(np.ndindex(iou.shape), key=lambda ij: -iou[ij]):
            if iou[i, j] < 0.5 or i in out or j in used_gt:
                continue
            out[i] = j
            used_gt.add(j)
    return out


if __name__ == "__main__":
    main()
