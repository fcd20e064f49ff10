"""Where a demo training step's time goes, and what the usual CPU levers buy (docs/demo.md, "Where a training
step's time goes"): a `torch.profiler` table of each stage's step, then the levers side by side in one process.

    .venv/bin/python bench/bench_train_levers.py --data runs/demo/data/train_s1{1,2,3,4}_640x192_f100 \\
        --objects-checkpoint runs/demo/objnet/checkpoints/last.pt --threads 2 --json runs/bench_train_levers.json

Stages: `baseline`, `full` with the frozen head (detections cached, as after the first epoch) and `full` in the
joint stage (the head learns). Levers, each a second trainer of the same stage and initialisation, its steps
interleaved with the plain one's on the same batches (`timing.interleaved`): channels-last DepthNet and
PoseNet, `torch.compile` of both (inductor: needs a C++ compiler; its compilation is in the warm-up rounds,
and its time is reported apart), and Adam's fused kernel.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer
from objdepth_ros.train.windows import collate_windows

from timing import interleaved

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("baseline", "full", "full-joint")


def trainer(stage: str, args, tmp: Path) -> Trainer:
    raw = TrainConfig.from_yaml(ROOT / "config" / "train_synth_cpu.yaml").to_dict()
    mode = stage.split("-")[0]
    raw.update(mode=mode)
    joint_start = 0 if stage.endswith("joint") else 10**6
    raw["schedule"].update(length=10**6, lr_drop=10**6, joint_start=joint_start)
    raw["objects"]["pretrained"] = args.objects_checkpoint if mode != "baseline" else None
    torch.manual_seed(0)
    tr = Trainer(TrainConfig.from_dict(raw), args.data, tmp / f"{stage}_{time.monotonic_ns()}", show_progress=False)
    tr.before_step()
    return tr


def lever(stage: str, name: str, args, tmp: Path) -> Trainer:
    tr = trainer(stage, args, tmp)
    nets = (tr.models.depth, tr.models.pose)
    if name == "channels-last":
        for net in nets:
            net.to(memory_format=torch.channels_last)
    elif name == "torch.compile":
        for net in nets:
            net.compile(dynamic=False)
    elif name == "fused Adam":
        tr.optimizer = torch.optim.Adam(tr.optimizer.param_groups, fused=True)
    return tr


def stepper(tr: Trainer, batches: list[dict]):
    return lambda i: tr.train_step(batches[i % len(batches)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, help="training drives (objdepth synth, 640x192)")
    ap.add_argument("--objects-checkpoint", required=True, help="a pretrained ObjectNet (objdepth train-objects)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=20, help="timed steps per variant")
    ap.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES))
    ap.add_argument("--levers", nargs="*", default=["channels-last", "torch.compile", "fused Adam"],
                    choices=["channels-last", "torch.compile", "fused Adam"])
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    out: dict = {"args": vars(args), "cpu": {"capability": torch.backends.cpu.get_cpu_capability(),
                                            "torch": torch.__version__}, "profiles": {}, "levers": []}
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        for stage in args.stages:
            plain = trainer(stage, args, tmp)
            ds = plain.dataset
            batches = [collate_windows([ds[(i * 4 + k) % len(ds)] for k in range(4)])
                       for i in range(max(8, args.steps + 5))]
            if stage == "full":  # every frame's detections decoded once, as after the first epoch
                for b in batches:
                    plain._frozen_detections(b, True)
            for b in batches[:3]:
                plain.train_step(b)
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                for b in batches[3:8]:
                    plain.train_step(b)
            table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)
            print(f"== {stage}: 5 steps, {args.threads} thread(s)\n{table}", flush=True)
            out["profiles"][stage] = table
            for name in args.levers:
                other = lever(stage, name, args, tmp)
                if stage == "full":
                    for b in batches:
                        other._frozen_detections(b, True)
                t0 = time.perf_counter()
                other.train_step(batches[0])  # torch.compile compiles here
                first = time.perf_counter() - t0
                t = interleaved({"plain": stepper(plain, batches), name: stepper(other, batches)}, args.steps, warmup=2)
                row = {"stage": stage, "lever": name, "threads": args.threads, "first_step_s": first,
                       "plain_s": statistics.median(t.wall["plain"]), "lever_s": statistics.median(t.wall[name])}
                out["levers"].append(row)
                print(f"{stage:10s} {name:14s} plain {row['plain_s']:.3f} s, with it {row['lever_s']:.3f} s "
                      f"(first step {first:.1f} s)", flush=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
