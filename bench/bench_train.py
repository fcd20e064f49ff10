"""Training speed (samples/s) and peak memory per step, fp32 vs bf16 autocast, at two input sizes; and
whether bf16 trains as well as fp32 (the same batches from the same initialisation, side by side).

    .venv/bin/python bench/bench_train.py --bag bags/table2/drive_1 --json runs/bench_train.json

Speed: the variants run interleaved in one process (step i of every variant, then step i+1), so machine
load hits them alike; the figures to compare are the ratios within one run. Memory: each variant runs
alone in a child process (`--memory-child`), which reports its RSS after setup (networks, optimizer, the
decoded bag) and its peak RSS over the training steps (`ru_maxrss`).
`full` uses ObjectNet detections (anchors fitted to the bag's labels, untrained weights) and joint
fine-tuning of its head, i.e. the most expensive step of the method.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.runtime.backends import resident_mb
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer
from objdepth_ros.train.windows import collate_windows

from timing import interleaved

ROOT = Path(__file__).resolve().parents[1]


def make_trainer(model: str, mode: str, precision: str, batch: int, bag: str, tmp: Path, seed: int) -> Trainer:
    mcfg = ModelConfig.from_yaml(model if Path(model).is_file() else ROOT / "config" / model)
    ckpt = tmp / f"objects_{Path(model).stem}.pt"
    if mode == "full" and not ckpt.exists():
        models = build_models(mcfg)
        from objdepth_ros.train.frame_cache import load_bag_store
        from objdepth_ros.train.windows import FrameDataset

        store = load_bag_store(bag, tuple(mcfg.input_size))
        models.objects.anchors.fit_anchors(FrameDataset([store]).samples())
        save_checkpoint(ckpt, models)
    cfg = TrainConfig.from_dict({
        "model": mcfg.to_dict(), "mode": mode,
        "schedule": {"unit": "step", "length": 10**6, "lr_drop": 10**6, "joint_start": 0},
        "optim": {"batch_size": batch},
        "run": {"precision": precision, "num_workers": 0, "seed": seed},
        "objects": {"pretrained": str(ckpt) if mode == "full" else None},
    })
    tr = Trainer(cfg, [bag], tmp / f"run_{Path(model).stem}_{mode}_{precision}_{time.time_ns()}", show_progress=False)
    tr.before_step()
    return tr


def speed(args, tmp: Path) -> list[dict]:
    variants = []
    for model in args.models:
        for mode in args.modes:
            for precision in ("fp32", "bf16"):
                tr = make_trainer(model, mode, precision, args.batch, args.bag, tmp, 0)
                variants.append({"model": model, "mode": mode, "precision": precision, "trainer": tr, "times": []})
    ds = variants[0]["trainer"].dataset

    def batch_for(name: str, i: int) -> dict:  # built outside the timed part
        tr = by_name[name]["trainer"]
        return collate_windows([tr.dataset[(i * args.batch + k) % len(ds)] for k in range(args.batch)])

    by_name = {f"{v['model']}/{v['mode']}/{v['precision']}": v for v in variants}
    timings = interleaved({n: v["trainer"].train_step for n, v in by_name.items()}, args.steps, warmup=args.warmup,
                          prepare=batch_for,
                          after_round=lambda i: print(f"step {i + 1}/{args.warmup + args.steps}", flush=True))
    for n, v in by_name.items():
        v["times"] = timings.wall[n]
    rows = []
    for v in variants:
        med = statistics.median(v["times"])
        rows.append({
            "model": v["model"], "input_size": list(v["trainer"].model_cfg.input_size), "mode": v["mode"],
            "precision": v["precision"], "batch": args.batch, "step_s_median": med,
            "samples_per_s": args.batch / med, "step_s_all": v["times"],
        })
    return rows


def memory_child(args, tmp: Path) -> dict:
    """One variant alone: RSS after setup and peak RSS over `args.steps` training steps (MB)."""
    model, mode, precision = args.memory_child
    tr = make_trainer(model, mode, precision, args.batch, args.bag, tmp, 0)
    batch = collate_windows([tr.dataset[k] for k in range(args.batch)])
    setup = resident_mb()
    for _ in range(max(1, args.steps)):
        tr.train_step(batch)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"model": model, "mode": mode, "precision": precision, "batch": args.batch,
            "rss_after_setup_mb": setup, "peak_rss_mb": peak}


def memory(args) -> list[dict]:
    rows = []
    for model in args.models:
        for mode in args.modes:
            for precision in ("fp32", "bf16"):
                with tempfile.NamedTemporaryFile(suffix=".json") as out:
                    cmd = [sys.executable, __file__, "--bag", args.bag, "--batch", str(args.batch), "--steps", "2",
                           "--threads", str(args.threads), "--json", out.name, "--memory-child", model, mode, precision]
                    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                    rows.append(json.loads(Path(out.name).read_text())["memory_child"])
                print(f"memory {model} {mode} {precision}: peak {rows[-1]['peak_rss_mb']:.0f} MB", flush=True)
    return rows


def quality(args, tmp: Path) -> dict:
    """fp32 and bf16 from the same initialisation on the same batches: loss curves side by side."""
    trs = {p: make_trainer(args.quality_model, "baseline", p, args.batch, args.bag, tmp, 0) for p in ("fp32", "bf16")}
    trs["bf16"].models.load_state_dict(trs["fp32"].models.state_dict())
    curves: dict[str, list[float]] = {"fp32": [], "bf16": []}
    spread: dict[str, list[tuple[float, float]]] = {"fp32": [], "bf16": []}  # (std log depth, saturated share)
    ds = trs["fp32"].dataset
    for i in range(args.quality_steps):
        items = [ds[(i * args.batch + k) % len(ds)] for k in range(args.batch)]
        for p, tr in trs.items():
            torch.manual_seed(i)  # the same automasking noise for both
            logs = tr.train_step(collate_windows(items))
            curves[p].append(logs["loss/total"])
            spread[p].append((logs["depth/log_std"], logs["depth/saturated"]))
        if (i + 1) % 10 == 0:
            print(f"quality step {i + 1}/{args.quality_steps}", flush=True)
    k = max(1, args.quality_steps // 5)
    return {
        "model": args.quality_model, "steps": args.quality_steps, "batch": args.batch,
        "fp32_first": curves["fp32"][0], "bf16_first": curves["bf16"][0],
        "fp32_last_mean": statistics.mean(curves["fp32"][-k:]), "bf16_last_mean": statistics.mean(curves["bf16"][-k:]),
        "fp32_last_spread": spread["fp32"][-1], "bf16_last_spread": spread["bf16"][-1],
        "curves": curves, "spread": spread,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", required=True, help="a synthetic drive (objdepth synth), 640x192")
    ap.add_argument("--models", nargs="+", default=["model_paper.yaml", "model_lite.yaml"])
    ap.add_argument("--modes", nargs="+", default=["baseline", "full"], choices=("baseline", "full"))
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--quality-model", default="model_lite.yaml", help="name in config/ or a model YAML path")
    ap.add_argument("--quality-steps", type=int, default=0, help="0: skip the fp32/bf16 loss comparison")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--memory", action="store_true", help="also measure peak memory (one child process per variant)")
    ap.add_argument("--memory-child", nargs=3, metavar=("MODEL", "MODE", "PRECISION"), help=argparse.SUPPRESS)
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        result = {"args": vars(args), "threads": torch.get_num_threads()}
        if args.memory_child:
            result["memory_child"] = memory_child(args, Path(tmp))
            Path(args.json).write_text(json.dumps(result))
            return 0
        if args.steps > 0:
            result["speed"] = speed(args, Path(tmp))
        if args.memory:
            result["memory"] = memory(args)
        if args.quality_steps > 0:
            result["quality"] = quality(args, Path(tmp))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1))
    for r in result.get("speed", []):
        print(f"{r['model']:18s} {r['input_size']} {r['mode']:8s} {r['precision']}: {r['samples_per_s']:.3f} samples/s")
    if "quality" in result:
        q = result["quality"]
        print(f"quality: fp32 {q['fp32_first']:.4f} -> {q['fp32_last_mean']:.4f}, "
              f"bf16 {q['bf16_first']:.4f} -> {q['bf16_last_mean']:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
