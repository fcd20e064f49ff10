"""`objdepth demo`: train, evaluate, replay and report on the built-in synthetic world in one command."""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "demo",
        help="the whole system on synthetic drives: train, evaluate against the baseline, replay live, report",
        description="Generate synthetic train and held-out test drives, pretrain ObjectNet, train depth + pose "
        "with the object-aware losses (mode full) and the Monodepth2 baseline (config/train_synth_cpu.yaml), "
        "evaluate both on the test drives (depth, ego-motion, 3D objects), replay a test drive through the "
        "ROS 2 node with recording on, and write OUT/report/report.md and report.html with the tables, the "
        "scale curve, figures and the exact commands. About 15 minutes on 2 idle AVX2 cores (measured; docs/demo.md)",
    )
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="demo folder (default: runs/demo)")
    p.add_argument("--reuse", action="store_true",
                   help="keep the drives, checkpoints and predictions of an earlier run in OUT (interrupted "
                   "training resumes); steps downstream of anything that runs again run again")
    p.add_argument("--quick", action="store_true",
                   help="tiny drives, a tiny model and 2 training steps: the whole pipeline in well under a minute "
                   "(what the test suite runs); the numbers mean nothing")
    p.add_argument("--objects-steps", type=int, metavar="N", help="ObjectNet pretraining steps (default 650)")
    p.add_argument("--objects-lr", type=float, metavar="LR",
                   help="ObjectNet pretraining's learning rate (default 0.006, twice the recipe's for 5000 steps)")
    p.add_argument("--objects-crop-width", type=int, metavar="PX",
                   help="ObjectNet pretrains on random crops this wide (a multiple of 32 below 640; default 0: "
                   "whole frames; docs/demo.md)")
    p.add_argument("--depth-steps", type=int, metavar="N",
                   help="training steps of the baseline (default 1300; docs/training.md measures what longer "
                   "schedules give)")
    p.add_argument("--finetune-steps", type=int, metavar="N",
                   help="steps of the full model, the baseline fine-tuned with objects (default 600)")
    p.add_argument("--train-frames", type=int, metavar="N",
                   help="frames per training drive (default 100; 200: a better ObjectNet, docs/demo.md)")
    p.add_argument("--object-drives", type=int, metavar="N",
                   help="more training drives for ObjectNet alone, seeds after the training ones (default 8: "
                   "15-22; 0: ObjectNet pretrains on the depth's drives only; docs/demo.md)")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), help="for training, inference and the node (cpu)")
    p.add_argument("--threads", type=int, metavar="N",
                   help="intra-op threads of the whole demo (default: torch's, the physical cores)")
    p.add_argument("--sequential", action="store_true",
                   help="pretrain ObjectNet before the baseline on all threads, instead of beside it on half of them "
                   "(docs/demo.md, 'Two lanes')")
    # the demo runs the other sub-commands through the parsers `objdepth` registered, exactly as typed
    p.set_defaults(func=lambda args: _run(args, subparsers))


def _runner(subparsers: argparse._SubParsersAction):
    def run(argv: list[str]) -> int:
        parser = subparsers.choices.get(argv[0])
        if parser is None:
            print(f"objdepth demo: this installation has no 'objdepth {argv[0]}' command", file=sys.stderr)
            return 2
        args = parser.parse_args(argv[1:])
        args.command = argv[0]
        return int(args.func(args) or 0)

    return run


def _run(args: argparse.Namespace, subparsers: argparse._SubParsersAction) -> int:
    from dataclasses import replace

    from ..demo.pipeline import QUICK, DemoError, DemoSettings, run_demo

    settings = QUICK if args.quick else DemoSettings()
    for name in ("objects_steps", "depth_steps", "finetune_steps", "train_frames", "threads"):
        value = getattr(args, name)
        if value is not None and value < 1:
            print(f"objdepth demo: --{name.replace('_', '-')} must be at least 1, got {value}", file=sys.stderr)
            return 2
        if value is not None:
            settings = replace(settings, **{name: value})
    if args.objects_lr is not None:
        if not args.objects_lr > 0:
            print(f"objdepth demo: --objects-lr must be > 0, got {args.objects_lr:g}", file=sys.stderr)
            return 2
        settings = replace(settings, objects_lr=args.objects_lr)
    if args.objects_crop_width is not None:
        if args.objects_crop_width < 0:
            print(f"objdepth demo: --objects-crop-width must be 0 or more, got {args.objects_crop_width}",
                  file=sys.stderr)
            return 2
        settings = replace(settings, objects_crop_width=args.objects_crop_width)
    if args.object_drives is not None:
        if args.object_drives < 0:
            print(f"objdepth demo: --object-drives must be 0 or more, got {args.object_drives}", file=sys.stderr)
            return 2
        free = (k for k in itertools.count(max(settings.train_seeds) + 1) if k not in settings.test_seeds)
        settings = replace(settings, object_seeds=tuple(itertools.islice(free, args.object_drives)))
    if args.device:
        settings = replace(settings, device=args.device)
    if args.sequential:
        settings = replace(settings, lanes=False)
    try:
        report = run_demo(args.out, _runner(subparsers), quick=args.quick, reuse=args.reuse, settings=settings)
    except (DemoError, FileNotFoundError, ValueError) as err:
        print(f"objdepth demo: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"objdepth demo: interrupted; run again with --reuse --out {args.out} to continue", file=sys.stderr)
        return 130
    print(f"wrote {report}")
    return 0
