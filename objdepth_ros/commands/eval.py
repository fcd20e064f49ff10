"""`objdepth eval depth|odom|objects`: score a prediction bag against a ground-truth bag.

Predictions (`/objdepth/*`, from `objdepth infer` or a node recording) and ground truth (`/gt/*`) pair by
header stamp. Each command prints a table with LaTeX-ready rows and writes JSON with stable keys
(docs/evaluation.md). With `--split`, only the frames of a KITTI split list count: a line
"date/drive_sync N side" selects the N-th frame (0-based, stamp order) of the ground-truth bag named after
the drive (`<drive>` or `<drive>.mcap`; `<drive>_image_03` for side r).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

from tqdm import tqdm

COMMANDS = ("depth", "odom", "objects")
_GT_PART = {"depth": "depth", "odom": "odom", "objects": "objects"}


def register(subparsers: argparse._SubParsersAction) -> None:
    ev = subparsers.add_parser("eval", help="score predictions against ground truth (depth, odometry, 3D objects)",
                               description="Evaluate a prediction bag against a ground-truth bag to the published "
                               "protocols (Monodepth2 Eigen depth, SfMLearner pose snippets, KITTI object AP).")
    actions = ev.add_subparsers(dest="eval_command", metavar="WHAT", required=True)
    helps = {
        "depth": "Eigen depth metrics, unscaled and median-scaled, on moving/static pixels and by distance",
        "odom": "5-frame snippet ATE (scale aligned) and unscaled ATE, RTE and scale ratio",
        "objects": "KITTI AP|R11 and AP|R40 for 2D, BEV and 3D boxes, Easy/Moderate/Hard, AOS, BEV/3D at the "
                   "loose IoU (0.5 for cars), and depth/orientation/size errors of matched boxes by distance",
    }
    for name in COMMANDS:
        p = actions.add_parser(name, help=helps[name], description=helps[name] + ".")
        p.add_argument("--pred", type=Path, nargs="+", required=True, help="prediction bag(s) (/objdepth/* topics)")
        p.add_argument("--gt", type=Path, nargs="+", required=True, help="ground-truth bag(s) (/gt/* topics)")
        p.add_argument("--json", type=Path, required=True, help="where to write the results as JSON")
        p.add_argument("--split", type=Path, help="KITTI split list: evaluate exactly these frames")
        p.add_argument("--plots", type=Path, help="folder for PNG plots")
        if name == "depth":
            p.add_argument("--no-crop", action="store_true", help="do not apply the Garg/Eigen crop")
            p.add_argument("--min-depth", type=float, default=1e-3, help="lower depth bound in metres (1e-3)")
            p.add_argument("--max-depth", type=float, default=80.0, help="depth cap in metres (80)")
        if name == "objects":
            p.add_argument("--classes", nargs="+", default=["Car", "Pedestrian", "Cyclist"],
                           help="classes to evaluate (Car Pedestrian Cyclist)")
        p.set_defaults(func=_run, what=name)


def _run(args: argparse.Namespace) -> int:
    from ..data.bag import BagSchemaError
    from ..evaluation import report

    try:
        result, table, plot = {"depth": _depth, "odom": _odom, "objects": _objects}[args.what](args)
    except (ValueError, FileNotFoundError, BagSchemaError) as err:
        print(f"objdepth eval {args.what}: {err}", file=sys.stderr)
        return 1
    result["inputs"] = {"pred": [str(p) for p in args.pred], "gt": [str(p) for p in args.gt],
                        "split": str(args.split) if args.split else None}
    print(table)
    report.write_json(args.json, result)
    print(f"wrote {args.json}")
    if args.plots:
        for path in plot(args.plots):
            print(f"wrote {path}")
    return 0


# ------------------------------------------------------------------------------------- pairing frames


def _stamps_list(stamps: list[int], limit: int = 8) -> str:
    shown = ", ".join(str(s) for s in stamps[:limit])
    return f"{shown}{f' and {len(stamps) - limit} more' if len(stamps) > limit else ''}"


def _reading(path: Path, role: str, frames: Iterator) -> Iterator:
    """Iterate a bag reader, naming the bag and its role in any schema error."""
    from ..data.bag import BagSchemaError

    try:
        yield from frames
    except BagSchemaError as err:
        raise ValueError(f"{role} {path}: {err}") from err


def _selection(gt_paths: list[Path], split: Path | None) -> list[set[int] | None]:
    """Per ground-truth bag, the frame indices the split selects (None = all frames)."""
    from ..evaluation.depth import bag_drive_name, read_split, same_drive, split_key

    if split is None:
        return [None] * len(gt_paths)
    entries = read_split(split)
    names = [bag_drive_name(p) for p in gt_paths]
    chosen: list[set[int]] = [set() for _ in gt_paths]
    unmatched = []
    for e in entries:
        key = split_key(e.drive, e.side)
        hits = [i for i, n in enumerate(names) if same_drive(n, key)]
        if not hits:
            unmatched.append(f"{key} {e.frame}")
        for i in hits:
            chosen[i].add(e.frame)
    if unmatched:
        raise ValueError(f"{len(unmatched)} split entries name no ground-truth bag given with --gt "
                         f"(bags are matched by name: {', '.join(sorted(set(names)))}): {', '.join(unmatched[:8])}"
                         f"{' ...' if len(unmatched) > 8 else ''}")
    return chosen


def _gt_frames(paths: list[Path], split: Path | None, part: str) -> Iterator[tuple[str, object]]:
    """(bag name, Frame) of every selected ground-truth frame, bags in the given order."""
    from ..data.bag import read_frames
    from ..evaluation.depth import bag_drive_name

    for path, chosen in zip(paths, _selection(paths, split), strict=True):
        if chosen is not None and not chosen:
            continue  # the split names no frame of this bag
        name = bag_drive_name(path)
        n = -1
        frames = read_frames(path, require=("image", "camera_info", part))
        for n, frame in enumerate(_reading(path, "--gt", frames)):
            if chosen is None or n in chosen:
                yield name, frame
        if chosen is not None and chosen and max(chosen) > n:
            missing = sorted(i for i in chosen if i > n)
            raise ValueError(f"the split selects frames {missing[:8]} of {path}, which has only {n + 1} frames")


def _pred_stamps(paths: list[Path]) -> dict[int, int]:
    """Stamp -> index of the prediction bag that holds it (one streaming pass, depth images dropped)."""
    from ..data.bag import read_predictions

    where: dict[int, int] = {}
    dup = []
    for i, path in enumerate(paths):
        for pred in _reading(path, "--pred", read_predictions(path)):
            if pred.stamp_ns in where:
                dup.append(pred.stamp_ns)
            where[pred.stamp_ns] = i
    if dup:
        raise ValueError(f"the prediction bags hold stamps {_stamps_list(dup)} more than once")
    if not where:
        raise ValueError(f"the prediction bag(s) {', '.join(map(str, paths))} hold no prediction")
    return where


class _PredCursor:
    """Forward-reading cursors over sorted prediction bags; reopens a bag if asked for an earlier stamp."""

    def __init__(self, paths: list[Path]) -> None:
        self.paths = paths
        self.iters: dict[int, Iterator] = {}
        self.last: dict[int, object] = {}

    def get(self, bag: int, stamp: int):
        from ..data.bag import read_predictions

        last = self.last.get(bag)
        if last is None or last.stamp_ns > stamp:
            self.iters[bag] = _reading(self.paths[bag], "--pred", read_predictions(self.paths[bag]))
            last = None
        while last is None or last.stamp_ns < stamp:
            last = next(self.iters[bag])
        self.last[bag] = last
        return last


def _check_pairs(gt_stamps: list[int], pred_stamps: dict[int, int], split: Path | None) -> None:
    missing = [s for s in gt_stamps if s not in pred_stamps]
    if missing:
        raise ValueError(f"{len(missing)} ground-truth frames have no prediction with the same stamp: "
                         f"stamps {_stamps_list(missing)} ns")
    if split is None:
        extra = sorted(set(pred_stamps) - set(gt_stamps))
        if extra:
            raise ValueError(f"{len(extra)} predictions have no ground-truth frame with the same stamp: "
                             f"stamps {_stamps_list(extra)} ns (pass --split to evaluate a subset)")


def _paired_small(args: argparse.Namespace, part: str) -> list[tuple[str, object, object]]:
    """(bag name, Frame without images, Prediction without depth) pairs for odometry and objects."""
    from ..data.bag import read_predictions

    preds = {}
    for path in args.pred:
        for p in _reading(path, "--pred", read_predictions(path)):
            if p.stamp_ns in preds:
                raise ValueError(f"the prediction bags hold stamp {p.stamp_ns} more than once")
            p.depth = None  # keep memory small: only objects and odometry are needed
            preds[p.stamp_ns] = p
    gts = []
    for name, frame in tqdm(_gt_frames(args.gt, args.split, part), desc=f"eval {args.what}", unit="frame"):
        frame.image = frame.depth = frame.instances = None
        gts.append((name, frame))
    if not gts:
        raise ValueError("no ground-truth frame was selected")
    _check_pairs([f.stamp_ns for _, f in gts], dict.fromkeys(preds, 0), args.split)
    return [(name, f, preds[f.stamp_ns]) for name, f in gts]


# ------------------------------------------------------------------------------------------- commands


def _depth(args: argparse.Namespace):
    from ..evaluation import report
    from ..evaluation.depth import DepthEvaluator, motion_masks

    where = _pred_stamps(args.pred)
    cursor = _PredCursor(args.pred)
    ev = DepthEvaluator(crop=not args.no_crop, min_depth=args.min_depth, max_depth=args.max_depth)
    seen, missing = [], []
    for _, frame in tqdm(_gt_frames(args.gt, args.split, "depth"), desc="eval depth", unit="frame",
                         total=None if args.split else len(where)):
        seen.append(frame.stamp_ns)
        if frame.stamp_ns not in where:
            missing.append(frame.stamp_ns)
            continue
        pred = cursor.get(where[frame.stamp_ns], frame.stamp_ns)
        moving = static = None
        objs = frame.objects
        if frame.instances is not None and objs is not None and (not objs or any(o.moving is not None for o in objs)):
            moving, static = motion_masks(frame.instances, objs)
        try:
            ev.add(pred.depth, frame.depth, moving, static)
        except ValueError as err:
            raise ValueError(f"frame stamp {frame.stamp_ns} ns: {err}") from err
    _check_pairs(seen, where, args.split)
    if not seen:
        raise ValueError("no ground-truth frame was selected")
    result = ev.result()
    return result, report.depth_table(result), lambda out: [report.plot_depth_by_distance(result, out)]


def _odom(args: argparse.Namespace):
    import numpy as np

    from ..evaluation import report
    from ..evaluation.odometry import evaluate_odometry

    pairs = _paired_small(args, "odom")
    no_odom = [p.stamp_ns for _, _, p in pairs if p.T_odom_camera is None]
    if no_odom:
        raise ValueError(f"{len(no_odom)} predictions have no /objdepth/odom pose: stamps {_stamps_list(no_odom)} ns")
    sequences: dict[str, tuple[list, list]] = {}
    for name, frame, pred in pairs:
        gt_list, pred_list = sequences.setdefault(name, ([], []))
        gt_list.append(frame.T_odom_camera)
        pred_list.append(pred.T_odom_camera)
    short = [n for n, (g, _) in sequences.items() if len(g) < 2]
    if short:
        raise ValueError(f"sequences {short} have fewer than 2 evaluated frames; odometry needs at least 2")
    arrays = {n: (np.array(g), np.array(p)) for n, (g, p) in sequences.items()}
    result = evaluate_odometry(list(arrays.values()), list(arrays))
    return result, report.odometry_table(result), lambda out: [report.plot_trajectories(arrays, out)]


def _objects(args: argparse.Namespace):
    from ..evaluation import report
    from ..evaluation.detection import LOOSE_OVERLAP, Boxes, error_breakdown, evaluate_detection

    pairs = _paired_small(args, "objects")
    gt = [Boxes.from_objects(f.objects) for _, f, _ in pairs]
    dt = [Boxes.from_objects(p.objects) for _, _, p in pairs]
    if not any(len(d) for d in dt):
        print("objdepth eval objects: warning: no prediction holds any object; does the prediction bag have "
              "/objdepth/objects?", file=sys.stderr)
    res = evaluate_detection(gt, dt, classes=args.classes)
    result = res.to_json()
    # the ports' second overlap set (BEV / 3D at IoU 0.5 for cars), and what limits BEV / 3D by distance
    result["loose"] = evaluate_detection(gt, dt, classes=args.classes, metrics=("bev", "3d"),
                                         min_overlaps=LOOSE_OVERLAP, compute_aos=False).to_json()
    result["errors"] = error_breakdown(gt, dt, classes=args.classes)
    return result, report.detection_table(result), lambda out: report.plot_pr_curves(res, out)
