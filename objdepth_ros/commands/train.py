"""`objdepth train` (self-supervised depth/pose/objects) and `objdepth train-objects` (ObjectNet pretraining).

Both run data-parallel when launched with `torchrun --nproc_per_node N -m objdepth_ros.cli train ...`.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..train.modes import MODES, OBJECT_SOURCES

if TYPE_CHECKING:  # the commands parse arguments without importing torch (objdepth bag info stays fast)
    from ..train.config import TrainConfig


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="training config YAML (config/train_*.yaml); optional with --resume")
    p.add_argument("--data", nargs="+", metavar="BAG", help="training bags (rosbag2 folder or .mcap); required "
                   "except with --print-config")
    p.add_argument("--out", metavar="RUN_DIR", help="run folder (checkpoints/last.pt, best.pt, tb/); required "
                   "except with --print-config")
    p.add_argument("--val", nargs="+", metavar="BAG", help="validation bags: learning curve and best.pt (train: their"
                   " loss; train-objects: BEV AP|R40 moderate at IoU 0.5)")
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR exactly from checkpoints/last.pt")
    p.add_argument("--steps", type=int, help="override the schedule's length in steps (stages scale with it)")
    p.add_argument("--lr", type=float, help="override the learning rate (train: optim.lr; train-objects: "
                   "pretrain.lr); a short schedule may want a higher one")
    p.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda"))
    p.add_argument("--precision", choices=("auto", "fp32", "bf16"),
                   help="override run.precision (auto: bf16 only where the hardware computes it natively, faster)")
    p.add_argument("--imagenet-weights", nargs="+", metavar="PTH",
                   help="torchvision ImageNet files (resnet18/34, densenet121) to initialise the encoders")
    p.add_argument("--from-scratch", action="store_true",
                   help="train encoders from scratch although the config requires ImageNet (model.require_imagenet)")
    p.add_argument("--print-config", action="store_true",
                   help="print the fully resolved configuration (model config included) as YAML and exit")
    p.add_argument("--workers", type=int, help="override run.num_workers (DataLoader processes)")
    p.add_argument("--threads", type=int, help="override run.threads (torch intra-op threads)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train", help="self-supervised training of depth, pose (and objects) on bags",
        description="Train DepthNet + PoseNet with object-aware view synthesis (the paper's schedule and modes).",
    )
    _common(p)
    p.add_argument("--mode", choices=MODES, help="baseline | no-scale | no-joint | full (default: the config's)")
    p.add_argument("--objects-checkpoint", metavar="CKPT", help="pretrained ObjectNet (objdepth train-objects)")
    p.add_argument("--objects-source", choices=OBJECT_SOURCES, help="objectnet detections or gt boxes (oracle)")
    p.add_argument("--init", metavar="CKPT", help="start DepthNet and PoseNet from this checkpoint (e.g. a baseline "
                   "run, fine-tuned here with objects); new runs only")
    p.set_defaults(func=run_train)

    q = subparsers.add_parser(
        "train-objects", help="supervised ObjectNet pretraining on the bags' ground-truth boxes",
        description="Pretrain ObjectNet (M3D-RPN) on /gt/objects; its last.pt feeds `objdepth train`.",
    )
    _common(q)
    q.add_argument("--crop-width", type=int, metavar="PX", help="override pretrain.crop_width: train on random "
                   "horizontal crops this wide (a multiple of 32; 0: whole frames), about width / input width of a "
                   "step's time")
    q.set_defaults(func=run_train_objects)


def _overrides(cfg: TrainConfig, args: argparse.Namespace) -> TrainConfig:
    """Apply --lr, --crop-width (train-objects only), and --mode, --objects-checkpoint, --objects-source and
    --init (train only)."""
    if getattr(args, "lr", None) is not None:
        if args.command == "train-objects":
            cfg = replace(cfg, pretrain=replace(cfg.pretrain, lr=args.lr))
        else:
            cfg = replace(cfg, optim=replace(cfg.optim, lr=args.lr))
    if getattr(args, "crop_width", None) is not None:
        cfg = replace(cfg, pretrain=replace(cfg.pretrain, crop_width=args.crop_width))
    if getattr(args, "mode", None):
        cfg = replace(cfg, mode=args.mode)
    if getattr(args, "objects_checkpoint", None):
        cfg = replace(cfg, objects=replace(cfg.objects, pretrained=args.objects_checkpoint))
    if getattr(args, "init", None):
        cfg = replace(cfg, init=str(Path(args.init).resolve()))
    if getattr(args, "objects_source", None):
        cfg = replace(cfg, objects=replace(cfg.objects, source=args.objects_source))
    if getattr(args, "imagenet_weights", None):
        if getattr(args, "from_scratch", False):
            raise ValueError("--from-scratch and --imagenet-weights contradict each other; give one of them")
        paths = [str(Path(w).resolve()) for w in args.imagenet_weights]
        cfg = replace(cfg, model_overrides={**cfg.model_overrides, "imagenet_weights": paths})
    if getattr(args, "from_scratch", False):
        cfg = replace(cfg, model_overrides={**cfg.model_overrides, "imagenet_weights": [], "require_imagenet": False})
    return cfg


def _config(args: argparse.Namespace) -> TrainConfig:
    """The run's config: from --config (new run) or RUN_DIR/config.yaml (--resume), then the overrides."""
    from ..train.config import TrainConfig

    saved = Path(args.out or ".") / "config.yaml"
    if args.resume and args.out and saved.is_file():
        cfg = TrainConfig.from_yaml(saved)
        if args.config:
            _check_same(_overrides(TrainConfig.from_yaml(args.config), args), cfg, saved)
        elif getattr(args, "mode", None) and args.mode != cfg.mode:
            raise ValueError(f"{args.out} was trained in mode '{cfg.mode}'; it cannot resume as '{args.mode}'")
        elif getattr(args, "lr", None) is not None:
            saved_lr = cfg.pretrain.lr if args.command == "train-objects" else cfg.optim.lr
            if args.lr != saved_lr:
                raise ValueError(f"{args.out} was trained at lr {saved_lr:g}; it cannot resume at --lr {args.lr:g} "
                                 "(resume without --lr, or start a new run folder)")
        if getattr(args, "crop_width", None) is not None and args.crop_width != cfg.pretrain.crop_width:
            raise ValueError(f"{args.out} was trained on crops {cfg.pretrain.crop_width} px wide (0: whole frames); "
                             f"it cannot resume at --crop-width {args.crop_width} (resume without it, or start a "
                             "new run folder)")
    elif args.config:
        cfg = _overrides(TrainConfig.from_yaml(args.config), args)
    else:
        raise ValueError("--config is required (except with --resume of an existing RUN_DIR)")
    run = cfg.run
    if args.precision:
        run = replace(run, precision=args.precision)
    if args.workers is not None:
        run = replace(run, num_workers=args.workers)
    if args.threads is not None:
        run = replace(run, threads=args.threads)
    return replace(cfg, run=run).validate()


def _check_same(given: TrainConfig, saved: TrainConfig, path: Path) -> None:
    """Refuse to resume a run with a config that changes anything but the `run` settings."""
    given = replace(given, data=replace(given.data, size=saved.data.size))  # set from the model's input_size
    a, b = given.to_dict(), saved.to_dict()
    diff = []
    for key in a:
        if key in ("run", "base_dir"):
            continue
        va, vb = a[key], b.get(key)
        if key == "model":
            va, vb = given.model_config().to_dict(), saved.model_config().to_dict()
        if va != vb:
            diff.append(key)
    if diff:
        raise ValueError(
            f"--config differs from the run's saved {path} in {', '.join(diff)}; resume without --config, "
            "or start a new run folder"
        )


def print_config(cfg: TrainConfig) -> str:
    """The resolved configuration as YAML: every training key, the model config inlined (as RUN_DIR/config.yaml
    stores it, loadable with --config), and as comments what the object modes' scaling makes of the networks'
    depth range and translation scale."""
    import yaml

    text = yaml.safe_dump(cfg.resolved_dict(), sort_keys=False)
    base, run = cfg.base_model_config(), cfg.model_config()
    if run != base:
        text += (f"# mode {cfg.mode}: objects.scale {cfg.objects.scale} runs the networks at min_depth "
                 f"{run.min_depth:g}, max_depth {run.max_depth:g}, pose.translation_scale "
                 f"{run.pose.translation_scale:g} (metric; TrainConfig.model_config)\n")
    return text


def _run(args: argparse.Namespace, fn) -> int:
    from ..model.backbones import PretrainedLoadError
    from ..model.checkpoint import CheckpointError

    try:
        cfg = _config(args)
        if args.print_config:
            sys.stdout.write(print_config(cfg))
            return 0
        missing = [name for name, value in (("--data", args.data), ("--out", args.out)) if not value]
        if missing:
            raise ValueError(f"the following arguments are required: {', '.join(missing)}")
        kwargs = {"val_bags": args.val, "resume": args.resume, "steps": args.steps, "device": args.device,
                  "show_progress": not args.no_progress}
        return fn(cfg, args.data, args.out, **kwargs)
    except (ValueError, FileNotFoundError, FileExistsError, CheckpointError, FloatingPointError,
            PretrainedLoadError) as exc:
        print(f"objdepth {args.command}: error: {exc}", file=sys.stderr)
        return 1


def run_train(args: argparse.Namespace) -> int:
    from ..train.trainer import train

    return _run(args, train)


def run_train_objects(args: argparse.Namespace) -> int:
    from ..train.pretrain import train_objects

    return _run(args, train_objects)
