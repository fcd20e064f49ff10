"""The paper's Table II (ablation) on synthetic drives: baseline, no-scale, no-joint, full.

Trains each mode on drives rendered with one set of seeds, with the same step budget, then runs
`objdepth infer` on drives with other seeds and scores them with `objdepth eval depth`. Reported per mode:
Eigen metrics without median scaling, abs rel with median scaling, abs rel on moving-object pixels alone
(unscaled), the depth scale med(D*)/med(D) (median over test frames; 1.0 = metric) and the spread of the
prediction (a collapsed model is flagged). Each mode validates on the first test drive every
`--val-every` steps (`objdepth train --val`), which gives the learning curves: OUT/curves.png (abs rel
against steps, every mode) and OUT/curves.json.

    .venv/bin/python experiments/table2.py --out runs/table2 --steps 2000 --parallel 2 --threads 1

Modes run as separate `objdepth train` processes (`--parallel` at a time). `--objects-source gt` (the
default here) gives the object modes the ground-truth boxes, i.e. an exact detector at the true (fixed)
object scale; `objectnet` first pretrains the lite ObjectNet (`--pretrain-steps`) and uses its
detections, as the paper does. Results: OUT/table2.json and OUT/table2.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]  # the repository
MODES = ("baseline", "no-scale", "no-joint", "full")
METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def objdepth(*args: str, threads: int, log: Path | None = None) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "OMP_WAIT_POLICY": "PASSIVE"}
    cmd = [sys.executable, "-m", "objdepth_ros.cli", *args]
    out = open(log, "w") if log else None  # noqa: SIM115 - closed by the caller's wait()
    return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT if out else None, cwd=ROOT)


def run(*args: str, threads: int, log: Path | None = None) -> None:
    p = objdepth(*args, threads=threads, log=log)
    if p.wait() != 0:
        raise SystemExit(f"failed ({p.returncode}): objdepth {' '.join(args)}" + (f"; see {log}" if log else ""))


def pool(metrics: list[dict], pixels: list[int]) -> dict:
    """Eigen metrics of several evaluations as one: pixel-weighted means; RMSEs pooled as root mean squares."""
    w = np.asarray(pixels, dtype=np.float64)
    out = {}
    for k in METRICS:
        v = np.asarray([m[k] for m in metrics], dtype=np.float64)
        rms = k.startswith("rmse")
        out[k] = float(np.sqrt(np.average(v**2, weights=w)) if rms else np.average(v, weights=w))
    return out


def depth_predictions(checkpoint: Path, bag: str, out: Path) -> None:
    """DepthNet's depth for every frame of `bag`, written as a prediction bag: the depth part of what
    `objdepth infer --no-objects` writes, without running PoseNet (depth is all Table II scores)."""
    import torch

    from objdepth_ros.bag.writer import BagWriter
    from objdepth_ros.model.checkpoint import load_checkpoint
    from objdepth_ros.records import Prediction
    from objdepth_ros.train.frame_cache import load_bag_store

    models, _ = load_checkpoint(checkpoint)
    store = load_bag_store(bag, tuple(models.config.input_size))
    with torch.inference_mode(), BagWriter(out) as writer:
        for i in range(len(store)):
            x = torch.from_numpy(np.asarray(store.images[i], dtype=np.float32) / 255.0).permute(2, 0, 1)[None]
            depth = models.depth.depth(x)[0, 0].numpy().astype(np.float32)
            writer.write_prediction(Prediction(int(store.stamps[i]), "camera", depth, store.K[i]), markers=False)


CURVE_KEYS = ("val/depth/abs_rel", "val/depth/abs_rel_median_scaled", "val/depth/a1_median_scaled",
              "val/depth/log_std")


def learning_curve(run: Path) -> dict[str, list]:
    """Validation depth metrics against steps from a run's metrics.jsonl."""
    curve: dict[str, list] = {"step": [], **{k.split("/")[-1]: [] for k in CURVE_KEYS}}
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = json.loads(line)
        if CURVE_KEYS[0] in row:
            curve["step"].append(row["step"])
            for k in CURVE_KEYS:
                curve[k.split("/")[-1]].append(row.get(k))
    return curve


def plot_curves(curves: dict[str, dict], path: Path) -> None:
    """abs rel (median-scaled, and unscaled) against steps, one line per mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharex=True)
    for m, c in curves.items():
        axes[0].plot(c["step"], c["abs_rel_median_scaled"], marker="o", ms=3, label=m)
        axes[1].plot(c["step"], c["abs_rel"], marker="o", ms=3, label=m)
    axes[0].set_title("abs rel, median-scaled")
    axes[1].set_title("abs rel, unscaled (metric)")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
        ax.set_ylim(bottom=0)
    axes[1].set_ylim(top=1.0)
    axes[0].legend()
    fig.suptitle("validation on the first test drive (network size, no crop)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trained_steps(run: Path) -> int:
    """Steps a mode's run has finished (0 for none): an interrupted run resumes from its last.pt. A run
    stopped at step k of a longer schedule equals the first k steps of a shorter one as long as k is before
    the shorter one's stage boundaries (lr drop and joint start at 3/4), so it can resume as that too."""
    last = run / "checkpoints" / "last.pt"
    if not last.exists():
        return 0
    from objdepth_ros.model.checkpoint import read_checkpoint

    return int(read_checkpoint(last)["extra"]["train"]["step"])


def drives(folder: Path, seeds: list[int], frames: int, threads: int) -> list[str]:
    out = []
    for s in seeds:
        bag = folder / f"drive_{s}"
        if not bag.exists():
            run("synth", "--out", str(bag), "--seed", str(s), "--frames", str(frames), threads=threads)
        out.append(str(bag))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/table2")
    ap.add_argument("--config", default=str(ROOT / "config" / "train_synth_cpu.yaml"))
    ap.add_argument("--bags", default="bags/table2", help="folder of the rendered drives (reused when present)")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--test-seeds", type=int, nargs="+", default=[101, 102])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--steps", type=int, default=2000, help="the same step budget for every mode")
    ap.add_argument("--lr", type=float, help="override optim.lr (it drops by optim.lr_factor at 3/4)")
    ap.add_argument("--size", help="override the model's input size WxH (multiples of 32), for a smaller budget")
    ap.add_argument("--objects-size", help="override objects.input_size WxH (ObjectNet's own input size)")
    ap.add_argument("--forward-init", type=float, help="override pose.forward_init (0: Monodepth2's start)")
    ap.add_argument("--val-every", type=int, default=250, help="steps between learning-curve points")
    ap.add_argument("--objects-checkpoint", help="a pretrained ObjectNet to use instead of pretraining one")
    ap.add_argument("--init", help="start every mode's DepthNet and PoseNet from this checkpoint (a baseline run: "
                    "`objdepth train --init`; for `baseline` itself that is its control: the same steps without "
                    "objects); the budget is then --steps on top of that run's")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    ap.add_argument("--objects-source", default="gt", choices=("gt", "objectnet"))
    ap.add_argument("--pretrain-steps", type=int, default=2000)
    ap.add_argument("--parallel", type=int, default=1, help="modes trained at the same time")
    ap.add_argument("--threads", type=int, default=2, help="torch threads per process")
    args = ap.parse_args()

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    train_bags = drives(Path(args.bags), args.train_seeds, args.frames, args.threads)
    test_bags = drives(Path(args.bags), args.test_seeds, args.frames, args.threads)

    cfg = yaml.safe_load(Path(args.config).read_text())
    model_path = Path(args.config).parent / cfg["model"]
    if args.size or args.objects_size or args.forward_init is not None:
        model = yaml.safe_load(model_path.read_text())
        if args.size:
            model["input_size"] = [int(v) for v in args.size.lower().split("x")]
        if args.forward_init is not None:
            model.setdefault("pose", {})["forward_init"] = args.forward_init
        if args.objects_size:
            model.setdefault("objects", {})["input_size"] = [int(v) for v in args.objects_size.lower().split("x")]
        model_path = out / "model.yaml"
        model_path.write_text(yaml.safe_dump(model, sort_keys=False))
    cfg["model"] = str(model_path.resolve())
    cfg["objects"]["source"] = args.objects_source
    if args.lr is not None:
        cfg["optim"]["lr"] = args.lr
    cfg["run"].update(val_every=args.val_every, val_batches=10, checkpoint_every=args.val_every)
    cfg_path = out / "train.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg, sort_keys=False))
    extra: list[str] = []
    if args.objects_source == "objectnet" and args.objects_checkpoint:
        extra = ["--objects-checkpoint", args.objects_checkpoint]
    elif args.objects_source == "objectnet":
        obj = out / "objectnet"
        if not (obj / "checkpoints" / "last.pt").exists():
            run("train-objects", "--config", str(cfg_path), "--data", *train_bags, "--out", str(obj),
                "--steps", str(args.pretrain_steps), "--threads", str(args.threads), "--no-progress",
                threads=args.threads, log=out / "objectnet.log")
        extra = ["--objects-checkpoint", str(obj / "checkpoints" / "last.pt")]

    pending = [m for m in args.modes if trained_steps(out / m) < args.steps]
    running: dict[str, subprocess.Popen] = {}
    times: dict[str, float] = {}
    starts: dict[str, float] = {}
    while pending or running:
        while pending and len(running) < args.parallel:
            m = pending.pop(0)
            starts[m] = time.time()
            # a resumed run keeps the config it saved (the table's config with its model resolved)
            start = ["--resume"] if (out / m / "checkpoints" / "last.pt").exists() else ["--config", str(cfg_path)]
            init = ["--init", args.init] if args.init else []
            running[m] = objdepth("train", *start, "--data", *train_bags, "--out", str(out / m),
                                  "--mode", m, "--steps", str(args.steps), "--threads", str(args.threads),
                                  "--val", test_bags[0], "--no-progress", *extra, *init, threads=args.threads,
                                  log=out / f"{m}.log")
        for m, p in list(running.items()):
            if p.poll() is not None:
                if p.returncode != 0:
                    raise SystemExit(f"training {m} failed; see {out / (m + '.log')}")
                times[m] = time.time() - starts.pop(m)
                del running[m]
        time.sleep(5)

    rows = {}
    for m in args.modes:
        per_drive = []
        for bag in test_bags:  # one evaluation per drive: synthetic drives share their stamps
            name = Path(bag).name
            pred = out / m / f"pred_{name}"
            if not pred.exists():
                depth_predictions(out / m / "checkpoints" / "last.pt", bag, pred)
            js = out / m / f"eval_depth_{name}.json"
            run("eval", "depth", "--pred", str(pred), "--gt", bag, "--json", str(js), threads=args.threads,
                log=out / m / f"eval_depth_{name}.txt")
            per_drive.append(json.loads(js.read_text()))
        moving = [r["moving"] for r in per_drive if r.get("moving")]
        rows[m] = {
            "unscaled": pool([r["unscaled"] for r in per_drive], [r["pixels"] for r in per_drive]),
            "median_scaled": pool([r["median_scaled"] for r in per_drive], [r["pixels"] for r in per_drive]),
            "moving_abs_rel": pool([r["unscaled"] for r in moving], [r["pixels"] for r in moving])["abs_rel"]
            if moving else None,
            "moving_abs_rel_median_scaled": pool([r["median_scaled"] for r in moving],
                                                 [r["pixels"] for r in moving])["abs_rel"] if moving else None,
            "scale": float(np.average([r["median_ratio"]["median"] for r in per_drive],
                                      weights=[r["frames"] for r in per_drive])),
            "scale_per_drive": [r["median_ratio"]["median"] for r in per_drive],
            "pred_log_std": float(np.mean([r["spread"]["pred_log_std"] for r in per_drive])),
            "gt_log_std": float(np.mean([r["spread"]["gt_log_std"] for r in per_drive])),
            "collapsed": any(r["spread"]["constant"] for r in per_drive),
            "train_seconds": times.get(m),
        }
    curves = {m: learning_curve(out / m) for m in args.modes}
    (out / "curves.json").write_text(json.dumps(curves, indent=1))
    plot_curves(curves, out / "curves.png")
    summary = {"args": vars(args), "rows": rows, "wall_seconds": time.time() - t0}
    (out / "table2.json").write_text(json.dumps(summary, indent=1))
    lines = [
        "| mode | " + " | ".join(METRICS) + " | abs_rel (median scaled) | abs_rel moving | abs_rel moving (median"
        " scaled) | scale med(D*)/med(D) | spread (std log depth, pred / gt) |",
        "|" + "---|" * (len(METRICS) + 6),
    ]
    for m, r in rows.items():
        u = r["unscaled"]
        mv, mvs = r["moving_abs_rel"], r["moving_abs_rel_median_scaled"]
        spread = f"{r['pred_log_std']:.3f} / {r['gt_log_std']:.3f}" + (" COLLAPSED" if r["collapsed"] else "")
        lines.append(f"| {m} | " + " | ".join(f"{u[k]:.3f}" for k in METRICS)
                     + f" | {r['median_scaled']['abs_rel']:.3f} | {'-' if mv is None else f'{mv:.3f}'}"
                     + f" | {'-' if mvs is None else f'{mvs:.3f}'} | {r['scale']:.3f} | {spread} |")
    (out / "table2.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
