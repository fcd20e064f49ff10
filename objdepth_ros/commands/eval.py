"""`objdepth eval depth|odom|objects`: score a prediction bag against a ground-truth bag.

Predictions (`/objdepth/*`, from `objdepth infer` or a node recording) and ground truth (`/gt/*`) pair by
header stamp. Each command prints a table with LaTeX-ready rows and writes JSON with stable keys
(docs/evaluation.md). With `--split`, only the frames of a KITTI split list count. Argument parsing only:
pairing and split selection are `evaluation.pairing`, the evaluations `evaluation.bags`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

COMMANDS = ("depth", "odom", "objects")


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
    from ..bag.schema import BagSchemaError
    from ..evaluation import bags, report

    try:
        if args.what == "depth":
            ev = bags.evaluate_depth_bags(args.pred, args.gt, args.split, crop=not args.no_crop,
                                          min_depth=args.min_depth, max_depth=args.max_depth)
        elif args.what == "odom":
            ev = bags.evaluate_odometry_bags(args.pred, args.gt, args.split)
        else:
            ev = bags.evaluate_object_bags(args.pred, args.gt, args.split, classes=args.classes)
    except (ValueError, FileNotFoundError, BagSchemaError) as err:
        print(f"objdepth eval {args.what}: {err}", file=sys.stderr)
        return 1
    for warning in ev.warnings:
        print(f"objdepth eval {args.what}: warning: {warning}", file=sys.stderr)
    result = ev.result
    result["inputs"] = {"pred": [str(p) for p in args.pred], "gt": [str(p) for p in args.gt],
                        "split": str(args.split) if args.split else None}
    print(ev.table)
    report.write_json(args.json, result)
    print(f"wrote {args.json}")
    if args.plots:
        for path in ev.plot(args.plots):
            print(f"wrote {path}")
    return 0
