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

Several drives are pooled (the k-th prediction bag with the k-th ground-truth bag).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from objdepth_ros.bag.readers import read_frames, read_predictions
from objdepth_ros.evaluation.detection import objects_meet_difficulty
from objdepth_ros.geometry.iou import iou_2d

CAR_LIKE = ("Car", "Van", "Truck")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pred", type=Path, nargs="+", required=True)
    parser.add_argument("--gt", type=Path, nargs="+", required=True)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    if len(args.pred) != len(args.gt):
        parser.error(f"{len(args.pred)} prediction bags but {len(args.gt)} ground-truth bags: give one of each a drive")
    published = correct = localised = labelled = found = moderate = moderate_found = 0
    for pred_bag, gt_bag in zip(args.pred, args.gt):
        gts = {f.stamp_ns: (f.objects or [], f.image.shape[0])
               for f in read_frames(gt_bag, require=("image", "camera_info", "objects"))}
        for pred in read_predictions(pred_bag):
            labels, height = gts.get(pred.stamp_ns, ([], 0))
            gt = [o for o in labels if o.class_name in CAR_LIKE]
            mod = objects_meet_difficulty(gt, "moderate", height) & np.array([o.class_name == "Car" for o in gt], bool)
            moderate += int(mod.sum())
            cars = [o for o in pred.objects if o.class_name == "Car"]
            published += len(cars)
            labelled += sum(o.class_name == "Car" for o in gt)
            c, loc, f, mf = match(cars, gt, mod)
            correct, localised, found, moderate_found = correct + c, localised + loc, found + f, moderate_found + mf
    summary = {"published_cars": published, "correct_2d": correct, "localised_bev": localised,
               "labelled_cars": labelled, "labelled_cars_found": found,
               "precision_2d": correct / published if published else None,
               "precision_bev": localised / published if published else None,
               "recall_2d": found / labelled if labelled else None,
               "moderate_cars": moderate, "moderate_cars_localised": moderate_found,
               "recall_bev_moderate": moderate_found / moderate if moderate else None}
    print(json.dumps(summary))
    if args.json:
        args.json.write_text(json.dumps(summary, indent=1))


def match(cars: list, gt: list, moderate: np.ndarray) -> tuple[int, int, int, int]:
    """Greedy 2D matching of one frame (highest IoU first, >= 0.5): (correct, localised, labelled cars found,
    moderate labelled cars found and localised)."""
    correct = localised = found = moderate_found = 0
    if cars and gt:
        iou = np.asarray(iou_2d(np.stack([o.box2d for o in cars]), np.stack([o.box2d for o in gt])))
        used_pred: set[int] = set()
        used_gt: set[int] = set()
        for i, j in sorted(np.ndindex(iou.shape), key=lambda ij: -iou[ij]):  # greedy, highest IoU first
            if iou[i, j] < 0.5 or i in used_pred or j in used_gt:
                continue
            used_pred.add(i)
            used_gt.add(j)
            correct += 1
            d = np.linalg.norm(gt[j].center[[0, 2]])
            near = np.linalg.norm(cars[i].center[[0, 2]] - gt[j].center[[0, 2]]) <= max(1.0, 0.05 * d)
            localised += int(near)
            found += int(gt[j].class_name == "Car")
            moderate_found += int(near and moderate[j])
    return correct, localised, found, moderate_found


if __name__ == "__main__":
    main()
