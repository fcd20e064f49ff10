"""What the two training speed-ups buy, side by side in one process: SSIM's 3x3 means as sliced sums
(`losses.box_mean3`) against `avg_pool2d`, and a frozen ObjectNet head's detections from the
`DetectionCache` against decoding them every step (the head on cached backbone features, NMS, rotation
hill-climb), for `baseline` and `full` steps of the demo's recipe.

    .venv/bin/python bench/bench_train_speedups.py --data runs/demo3/data/train_s1{1,2,3,4}_640x192_f100 \
        --objects-checkpoint runs/demo3/objnet/checkpoints/last.pt --json runs/bench_train_speedups.json

The variants run interleaved on the same batches (`timing.interleaved`); before timing, every frame's
backbone features and detections are computed once, as they are after a training run's first epoch.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import torch

import objdepth_ros.selfsup.losses as losses
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer
from objdepth_ros.train.windows import collate_windows

from timing import interleaved

ROOT = Path(__file__).resolve().parents[1]


def trainer(mode: str, args, tmp: Path) -> Trainer:
    raw = TrainConfig.from_yaml(ROOT / "config" / "train_synth_cpu.yaml").to_dict()
    raw.update(mode=mode)
    raw["schedule"].update(length=10**6, lr_drop=10**6, joint_start=10**6)  # the frozen-head stage
    raw["objects"]["pretrained"] = args.objects_checkpoint if mode != "baseline" else None
    tr = Trainer(TrainConfig.from_dict(raw), args.data, tmp / mode, show_progress=False)
    tr.before_step()
    return tr


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="+", required=True, help="training drives (objdepth synth, 640x192)")
    ap.add_argument("--objects-checkpoint", required=True, help="a pretrained ObjectNet (objdepth train-objects)")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    fast_mean, slow_mean = losses.box_mean3, (lambda x: torch.nn.functional.avg_pool2d(x, 3, 1))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {m: trainer(m, args, Path(tmp)) for m in ("baseline", "full")}
        ds = trainers["full"].dataset
        batches = [collate_windows([ds[(i * 4 + k) % len(ds)] for k in range(4)]) for i in range(len(ds) // 4)]
        full = trainers["full"]
        for b in batches:  # every frame's features and detections, as after the first epoch
            full._frozen_detections(b, True)

        def step(mode: str, ssim_fast: bool, cached: bool):
            def run(i: int) -> None:
                losses.box_mean3 = fast_mean if ssim_fast else slow_mean
                tr = trainers[mode]
                if not cached:
                    saved = dict(tr.detection_cache.frames)
                    tr.detection_cache.clear()
                try:
                    tr.train_step(batches[i % len(batches)])
                finally:
                    if not cached:
                        tr.detection_cache.frames.update(saved)
                    losses.box_mean3 = fast_mean
            return run

        variants = {
            "baseline, avg_pool2d": step("baseline", False, True),
            "baseline, sliced means": step("baseline", True, True),
            "full, avg_pool2d, decoded every step": step("full", False, False),
            "full, sliced means, decoded every step": step("full", True, False),
            "full, sliced means, detection cache": step("full", True, True),
        }
        for threads in args.threads:
            torch.set_num_threads(threads)
            t = interleaved(variants, args.steps, warmup=2)
            for name in variants:
                med = statistics.median(t.wall[name])
                rows.append({"variant": name, "threads": threads, "step_s_median": med, "step_s_all": t.wall[name]})
                print(f"{threads} thread(s)  {name:42s} {med:.3f} s/step", flush=True)
    cpu = {"capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__}
    Path(args.json).write_text(json.dumps({"args": vars(args), "cpu": cpu, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
