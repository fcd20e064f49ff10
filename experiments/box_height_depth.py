"""Does the depth implied by a cuboid's 2D box height help ObjectNet's own depth? Issue 28 item 4's check
(`detector_precision.py`) on cuboids moved along their rays.

For each published Car, the depth scale s at which the predicted cuboid (its size and yaw kept) projects
exactly as tall as its predicted 2D box is found by bisection; the centre becomes centre * s^w, so the depth is
z_net^(1-w) z_box^w. Boxes cut by the image's top or bottom keep ObjectNet's depth (their height says
nothing). Monocular detectors such as MonoFlex combine such geometric depths with the regressed one; this
measures whether a fixed weight would. w = 0 reproduces `detector_precision.py` exactly.

    python experiments/box_height_depth.py --pred PRED_BAG [...] --gt GT_BAG [...] [--weights 0 0.25 0.5 0.75 1]

Results (docs/demo.md, "ObjectNet: missed"): +1.8 / +1.3 points at w = 0.5 on eight validation drives, -0.8 /
-0.4 on the demo's test drives; not adopted.
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import numpy as np

from objdepth_ros.bag.readers import read_frames, read_predictions
from objdepth_ros.evaluation.detection import objects_meet_difficulty
from objdepth_ros.geometry.cuboid import box_corners, project_points

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detector_precision import CAR_LIKE, Counts  # noqa: E402


def box_height_scale(obj, K: np.ndarray, lo: float = 0.3, hi: float = 3.0, steps: int = 30) -> float:
    """The factor s in [lo, hi] by which the cuboid's centre moves along its ray until its projection's
    height in pixels equals its 2D box's (the projection shrinks as s grows, so bisection finds it)."""
    target = float(obj.box2d[3] - obj.box2d[1])
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        corners = box_corners((np.asarray(obj.center) * mid)[None], np.asarray(obj.size)[None],
                              np.array([obj.rotation_y]))
        v = project_points(corners, K)[0][:, 1]
        lo, hi = (mid, hi) if v.max() - v.min() > target else (lo, mid)
    return 0.5 * (lo + hi)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pred", type=Path, nargs="+", required=True)
    parser.add_argument("--gt", type=Path, nargs="+", required=True)
    parser.add_argument("--weights", type=float, nargs="+", default=[0.0, 0.25, 0.5, 0.75, 1.0])
    args = parser.parse_args(argv)
    if len(args.pred) != len(args.gt):
        parser.error(f"{len(args.pred)} prediction bags but {len(args.gt)} ground-truth bags: give one of each a drive")
    totals = {w: Counts() for w in args.weights}
    for pred_bag, gt_bag in zip(args.pred, args.gt):
        frames = {f.stamp_ns: (f.objects or [], f.image.shape[0], np.asarray(f.K))
                  for f in read_frames(gt_bag, require=("image", "camera_info", "objects"))}
        for pred in read_predictions(pred_bag):
            labels, height, K = frames[pred.stamp_ns]
            gt = [o for o in labels if o.class_name in CAR_LIKE]
            mod = objects_meet_difficulty(gt, "moderate", height) & np.array([o.class_name == "Car" for o in gt], bool)
            cars = [o for o in pred.objects if o.class_name == "Car"]
            scales = [1.0 if (c.box2d[1] <= 1 or c.box2d[3] >= height - 2) else box_height_scale(c, K) for c in cars]
            for w in args.weights:
                moved = []
                for c, s in zip(cars, scales):
                    o = copy.copy(c)
                    o.center = np.asarray(c.center) * s**w
                    moved.append(o)
                totals[w].add(moved, gt, mod)
    for w in args.weights:
        s = totals[w].summary(None, by_distance=False)
        found, right = 100 * (s["recall_bev_moderate"] or 0), 100 * (s["precision_bev"] or 0)
        print(f"w = {w:.2f}: {s['published_cars']} published cars, {s['moderate_cars']} moderate: cars found within "
              f"max(1 m, 5 %) {found:.1f} %, cuboids right {right:.1f} %")


if __name__ == "__main__":
    main()
