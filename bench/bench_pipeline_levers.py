"""The full pipeline's rate levers side by side: ObjectNet's backend, the lanes, and ObjectNet every k-th frame.

Issue 29, item 1: DepthNet + PoseNet + ObjectNet + tracking at >= 5 Hz at 640x192 on 2 AVX2 cores. ObjectNet
(25 GFLOP, fp32: its int8 form halved its BEV AP, docs/node.md) is two thirds of a frame, so the levers are
where and how often it runs. Each variant is its own `Perception`; the variants take frames in turn (one
frame each, round after round), so machine load hits them alike:

- `torch` / `openvino` / `openvino int8` (DepthNet and PoseNet int8, runtime.int8; ObjectNet fp32): every
  network on every frame, one after the other (`parallel_networks: off`) or side by side (`on`);
- `every k` (k = 2, 3): ObjectNet on every k-th frame only; in between the previous frame's cuboids are moved
  into this frame by the scale-corrected ego-motion (L_t = T_t->s^-1 L_s: right for parked cars, a lag of one
  to k-1 frames of their own motion for moving ones), their 2D boxes re-projected, and the scale is not
  updated from them (`ObjectsEveryK`, here only: not a node option yet);
- `fast: ...`: config/model_fast.yaml, the paper's DepthNet and PoseNet (the same weights) with the small
  ObjectNet, on the same backends.

Speed (`--speed`): the paper networks at 640x192 with random weights (anchors fitted on a synthetic drive),
or with trained ObjectNets (`--speed-objects PAPER FAST`: a random detector finds 40 boxes a frame and
inflates the tracking stage), synthetic frames; per-stage medians from `PerceptionResult.timings` and the
rate from the mean frame time (every-k frames alternate between short and long). Accuracy (`--checkpoint
CKPT --heldout BAG...`): a trained model on held-out drives with ground truth: Car AP|R40 moderate (BEV and 3D
at IoU 0.5 and 0.7) over every frame, and the scale's stability (std of log scale over the frames after the
first ten), for the k of `--every`.

    PYTHONPATH=. OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/bench_pipeline_levers.py --speed --frames 24 \\
        --checkpoint MODEL.pt --heldout bags/test_s101 bags/test_s102 --json OUT.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as objdepth_node

import argparse
import copy
import dataclasses
import json
import math
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from bench_backends import synthetic_int8

from objdepth_ros.geometry.cuboid import box_corners, pose_center_rotation_y, project_points
from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import Models, build_models
from objdepth_ros.records import ObjectBox
from objdepth_ros.runtime.backends import available, cpu_model
from objdepth_ros.runtime.onnx_export import export_onnx
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

from scratch import scratch_folder

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("prepare", "depth", "pose", "objects", "tracking", "total")


def move_objects(objects: list[ObjectBox], T_t_to_s: np.ndarray, K: np.ndarray, size: tuple[int, int]
                 ) -> list[ObjectBox]:
    """The previous frame's cuboids in this frame's camera (L_t = T_t->s^-1 L_s), 2D boxes re-projected with K
    (of the image as received, `size` = (w, h)); boxes no longer in front of the camera and in view are dropped."""
    T_s_to_t = np.linalg.inv(T_t_to_s)
    out = []
    for o in objects:
        centre, ry = pose_center_rotation_y(T_s_to_t @ o.pose())
        corners = box_corners(centre, o.size, float(ry))
        if (corners[:, 2] < 0.5).any():
            continue
        uv = project_points(corners, K)
        left, top = np.clip(uv.min(0), 0, [size[0] - 1, size[1] - 1])
        right, bottom = np.clip(uv.max(0), 0, [size[0] - 1, size[1] - 1])
        if right - left < 2 or bottom - top < 2:
            continue
        out.append(dataclasses.replace(o, center=np.asarray(centre, float), rotation_y=float(ry),
                                       box2d=np.array([left, top, right, bottom], float)))
    return out


class ObjectsEveryK(Perception):
    """`Perception` with ObjectNet on every k-th frame; the frames between get the last cuboids moved by the
    ego-motion (module docstring). Everything else is the pipeline's own code."""

    def __init__(self, models: Models, config: PerceptionConfig, k: int) -> None:
        super().__init__(models, config)
        self.k = k
        self._frame = 0
        self._moved = False

    def networks(self, x, previous, image, K, timings, image_size=None):  # noqa: ANN001, ANN201 - Perception.networks' signature
        self._moved = previous is not None and self._frame % self.k != 0 and bool(self.window)
        self._frame += 1
        if not self._moved:
            return super().networks(x, previous, image, K, timings, image_size)
        self.config.objects = False  # depth and pose only (in their lanes, if on)
        try:
            depth, T_raw, _ = super().networks(x, previous, image, K, timings, image_size)
        finally:
            self.config.objects = True
        T = T_raw.copy()
        T[:3, 3] *= self.applied_scale
        return depth, T_raw, move_objects(self.window[-1].objects, T, K, image_size or (image.shape[1], image.shape[0]))

    def _scale_from_depth(self, depth, K_net, objects, use) -> None:  # noqa: ANN001 - Perception's signature
        if not self._moved:  # moved boxes carry the scale they were moved with: no new measurement
            super()._scale_from_depth(depth, K_net, objects, use)


def make(models: Models, backend: str, folder: Path | None, k: int = 1, parallel: bool = False,
         int8: bool = False, score_threshold: float | None = 0.5) -> Perception:
    config = PerceptionConfig(backend=backend, precision="fp32", onnx_dir=str(folder) if folder else None,
                              score_threshold=score_threshold, parallel_networks="on" if parallel else "off",
                              int8=int8)
    m = copy.deepcopy(models)
    return ObjectsEveryK(m, config, k) if k > 1 else Perception(m, config)


def variants(models: Models, folder: Path, int8_ok: bool, score_threshold: float | None) -> dict[str, Perception]:
    """The speed run's variants by name (module docstring)."""
    out: dict[str, Perception] = {
        "torch fp32": make(models, "torch", None, score_threshold=score_threshold),
        "torch fp32 side by side": make(models, "torch", None, parallel=True, score_threshold=score_threshold)}
    if available("openvino"):
        out["openvino fp32"] = make(models, "openvino", folder, score_threshold=score_threshold)
        if int8_ok:
            for k in (1, 2, 3):
                name = "openvino int8" + (f", objects every {k}" if k > 1 else "")
                out[name] = make(models, "openvino", folder, k, int8=True, score_threshold=score_threshold)
            out["openvino int8 side by side"] = make(models, "openvino", folder, parallel=True, int8=True,
                                                     score_threshold=score_threshold)
    return out


def summary(results: list[Any]) -> dict[str, Any]:
    """Per-stage medians, mean frame time and rate, p50 / max frame time."""
    totals = [r.timings["total"] for r in results]
    row: dict[str, Any] = {f"{s}_ms": statistics.median(r.timings.get(s, 0.0) for r in results) for s in STAGES}
    row["objects_mean_ms"] = statistics.fmean(r.timings.get("objects", 0.0) for r in results)
    row["mean_ms"] = statistics.fmean(totals)
    row["max_ms"] = max(totals)
    row["hz"] = 1e3 / row["mean_ms"]
    return row


def fast_variants(paper: Models, drive: list, int8_ok: bool, objects: Path | None) -> dict[str, Perception]:
    """config/model_fast.yaml (the lighter ObjectNet; trained, from the checkpoint `objects`, if given) with the
    paper models' own DepthNet and PoseNet weights, so that only ObjectNet differs: on PyTorch, and with
    OpenVINO (fp32, and int8 depth + pose)."""
    models = build_models(ModelConfig.from_yaml(ROOT / "config" / "model_fast.yaml")).eval()
    models.depth.load_state_dict(paper.depth.state_dict())
    models.pose.load_state_dict(paper.pose.state_dict())
    if objects is not None:
        models.objects = load_checkpoint(objects)[0].objects.eval()
    else:
        models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    out = {"fast: torch fp32": make(models, "torch", None)}
    if available("openvino"):
        folder = scratch_folder("bench_levers_fast_")
        export_onnx(models, folder)
        out["fast: openvino fp32"] = make(models, "openvino", folder)
        if int8_ok:
            synthetic_int8(folder, drive, "bench_pipeline_levers.py")
            out["fast: openvino int8"] = make(models, "openvino", folder, int8=True)
            out["fast: openvino int8 side by side"] = make(models, "openvino", folder, parallel=True, int8=True)
    return out


def speed(args: argparse.Namespace) -> list[dict]:
    config = ModelConfig.from_yaml(ROOT / "config" / "model_paper.yaml")
    config = ModelConfig.from_dict({**config.to_dict(), "input_size": [640, 192]})
    drive = list(generate_drive(config_from_dict({"frames": 16, "camera": {"width": 640, "height": 192}}), 3))
    torch.manual_seed(0)
    models = build_models(config).eval()
    paper_objects, fast_objects = args.speed_objects or (None, None)
    if paper_objects is not None:  # trained ObjectNets find as many cars as a real detector (random ones: 40)
        models.objects = load_checkpoint(paper_objects)[0].objects.eval()
    else:
        models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    folder = scratch_folder("bench_levers_")
    export_onnx(models, folder)
    int8_ok = available("onnxruntime")
    if int8_ok:
        synthetic_int8(folder, drive, "bench_pipeline_levers.py")
    runs = {**variants(models, folder, int8_ok, 0.5), **fast_variants(models, drive, int8_ok, fast_objects)}
    if args.alone:
        unknown = sorted(set(args.alone) - set(runs))
        if unknown:
            raise SystemExit(f"--alone {unknown}: no such variant here; the variants are {sorted(runs)}")
    blocks = [[name] for name in args.alone] if args.alone else [list(runs)]  # alone: one variant at a time
    results: dict[str, list] = {}
    for block, names in enumerate(blocks):
        for name in names:
            runs[name].warm_up()
        for i in range(args.frames + 3):  # the first three rounds warm up (first frame has no pose)
            f = drive[i % len(drive)]
            for name in names:
                r = runs[name].process(f.stamp_ns + (block * 1000 + i) * 10**8, f.image, f.K, f.frame_id)
                if i >= 3:
                    results.setdefault(f"{name} (alone, block {block + 1})" if args.alone else name, []).append(r)
    rows = []
    for name, res in results.items():
        row = {"variant": name, "model": "fast" if name.startswith("fast:") else "paper", "input": "640x192",
               "frames": len(res), **summary(res)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def accuracy(args: argparse.Namespace) -> list[dict]:
    from objdepth_ros.bag.readers import read_frames
    from objdepth_ros.evaluation.detection import LOOSE_OVERLAP, Boxes, evaluate_detection

    models, _ = load_checkpoint(args.checkpoint)
    if args.objects_checkpoint:  # e.g. a baseline's DepthNet and PoseNet with a pretrained ObjectNet
        models.objects = load_checkpoint(args.objects_checkpoint)[0].objects
    models.eval()
    folder = scratch_folder("bench_levers_acc_")
    export_onnx(models, folder)
    drives = [list(read_frames(b, require=("image", "camera_info", "objects"))) for b in args.heldout]
    backend = "openvino" if available("openvino") else "torch"  # ObjectNet's outputs agree to 1e-4 on both
    runs = {f"{backend} fp32" + (f", objects every {k}" if k > 1 else ""):
            make(models, backend, folder if backend != "torch" else None, k, score_threshold=None) for k in args.every}
    rows = []
    for name, p in runs.items():
        gt, dt, scales, res = [], [], [], []
        for frames in drives:
            p.reset()
            for i, f in enumerate(frames):
                r = p.process(f.stamp_ns, f.image, f.K, f.frame_id)
                gt.append(Boxes.from_objects(f.objects))
                dt.append(Boxes.from_objects(r.prediction.objects))
                res.append(r)
                if i >= 10:
                    scales.append(math.log(r.scale))
        strict = evaluate_detection(gt, dt, classes=("Car",), metrics=("bev", "3d"), compute_aos=False)
        loose = evaluate_detection(gt, dt, classes=("Car",), metrics=("bev", "3d"), compute_aos=False,
                                   min_overlaps=LOOSE_OVERLAP)
        row = {"variant": name, "frames": len(gt),
               "bev_ap40_moderate_0.7": strict.ap("Car", "bev", "moderate"),
               "3d_ap40_moderate_0.7": strict.ap("Car", "3d", "moderate"),
               "bev_ap40_moderate_0.5": loose.ap("Car", "bev", "moderate"),
               "3d_ap40_moderate_0.5": loose.ap("Car", "3d", "moderate"),
               "log_scale_std": statistics.pstdev(scales) if len(scales) > 1 else None,
               "scale_median": math.exp(statistics.median(scales)) if scales else None,
               **{f"acc_{k}": v for k, v in summary(res).items()}}
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speed", action="store_true",
                    help="time the paper networks and model_fast.yaml's at 640x192 (random weights)")
    ap.add_argument("--frames", type=int, default=24, help="timed frames per variant (default 24)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--speed-objects", type=Path, nargs=2, metavar=("PAPER", "FAST"),
                    help="speed: trained ObjectNets (checkpoints of `objdepth train-objects` with the paper's and "
                         "model_fast.yaml's ObjectNet) instead of random ones, whose 40 boxes a frame inflate tracking")
    ap.add_argument("--alone", nargs="+", default=[], metavar="VARIANT",
                    help="speed: time these variants one at a time, each on its own for all frames, in this order "
                         "(a name twice: twice), as the node runs one pipeline; default: every variant, in turn")
    ap.add_argument("--checkpoint", type=Path, help="a trained model for the accuracy rows")
    ap.add_argument("--objects-checkpoint", type=Path, help="take ObjectNet from this checkpoint instead")
    ap.add_argument("--heldout", type=Path, nargs="*", default=[], help="held-out drives with ground truth")
    ap.add_argument("--every", type=int, nargs="+", default=[1, 2, 3],
                    help="accuracy rows: ObjectNet on every k-th frame for these k (default 1 2 3)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if not args.speed and not (args.checkpoint and args.heldout):
        ap.error("nothing to do: give --speed and/or --checkpoint with --heldout")
    torch.set_num_threads(args.threads)
    load = [os.getloadavg()[0]]
    t0 = time.perf_counter()
    out: dict[str, Any] = {"cpu": cpu_model(), "capability": torch.backends.cpu.get_cpu_capability(),
                           "threads": args.threads, "torch": torch.__version__}
    if args.speed:
        out["speed"] = speed(args)
    if args.checkpoint and args.heldout:
        out["accuracy"] = accuracy(args)
    load.append(os.getloadavg()[0])
    out["load_average"] = load
    out["seconds"] = time.perf_counter() - t0
    print(f"\nCPU {out['cpu']}, {args.threads} threads, 1-minute load {load[0]:.1f} -> {load[1]:.1f}\n")
    if "speed" in out:
        print("| variant | prepare | DepthNet | PoseNet | ObjectNet (median / mean) | tracking "
              "| frame mean ms (Hz) | max ms |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
        for r in out["speed"]:
            print(f"| {r['variant']} | {r['prepare_ms']:.0f} | {r['depth_ms']:.0f} | {r['pose_ms']:.0f} | "
                  f"{r['objects_ms']:.0f} / {r['objects_mean_ms']:.0f} | {r['tracking_ms']:.0f} | "
                  f"{r['mean_ms']:.0f} ({r['hz']:.1f}) | {r['max_ms']:.0f} |")
    if "accuracy" in out:
        print("\n| variant | BEV AP40 mod @0.7 | 3D @0.7 | BEV @0.5 | 3D @0.5 | log-scale std | median scale |")
        print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
        for r in out["accuracy"]:
            def f(v: float | None) -> str:
                return "-" if v is None else f"{v:.3f}" if abs(v) < 1 else f"{v:.1f}"
            print(f"| {r['variant']} | {f(r['bev_ap40_moderate_0.7'])} | {f(r['3d_ap40_moderate_0.7'])} | "
                  f"{f(r['bev_ap40_moderate_0.5'])} | {f(r['3d_ap40_moderate_0.5'])} | {f(r['log_scale_std'])} | "
                  f"{f(r['scale_median'])} |")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
