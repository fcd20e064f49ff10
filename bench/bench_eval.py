"""Speed of the evaluation protocols on synthetic inputs (run by hand; figures go to docs/evaluation.md).

    .venv/bin/python bench/bench_eval.py [--depth-frames 1000] [--object-frames 3769] [--bag GT_BAG]

Depth: 1000 frames at 640x192 (KITTI-like sparse ground truth, 30 % of pixels, and a 50 % moving mask)
through `DepthEvaluator`, with the prediction at the same size and at half size (resized as Monodepth2
does). Objects: 3769 frames (the size of KITTI val1) of synthetic Car / Pedestrian / Cyclist / Van /
DontCare scenes whose 2D boxes are the projections of the 3D boxes, detections as noisy copies plus false
positives, through `evaluate_detection` for 2D, BEV and 3D. With `--bag`, a prediction bag is derived from
the ground-truth bag (depth x 0.8 at half resolution, odometry at 0.8 scale, boxes jittered) and the three
`objdepth eval` commands run end to end on it, bag reading included. Timings are wall-clock on whatever machine
runs this; on a shared machine compare variants run side by side in the same process.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from objdepth_ros.bag.readers import read_frames
from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.cli import main as objdepth
from objdepth_ros.evaluation.depth import DepthEvaluator
from objdepth_ros.evaluation.detection import Boxes, evaluate_detection
from objdepth_ros.geometry.cuboid import box_corners, project_points
from objdepth_ros.records import ObjectBox, Prediction

K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
W, H = 1242, 375
SIZES = {"Car": (3.9, 1.55, 1.6), "Van": (5.0, 2.2, 1.9), "Pedestrian": (0.8, 1.75, 0.6),
         "Cyclist": (1.75, 1.75, 0.6)}
COUNTS = {"Car": 6, "Van": 1, "Pedestrian": 2, "Cyclist": 1}


def _box2d(center: np.ndarray, size: np.ndarray, ry: np.ndarray) -> np.ndarray:
    uv = project_points(box_corners(center, size, ry), K)
    box = np.concatenate([uv.min(-2), uv.max(-2)], -1)
    return np.clip(box, [0, 0, 0, 0], [W - 1, H - 1, W - 1, H - 1])


def synthetic_scene(rng: np.random.Generator) -> tuple[Boxes, Boxes]:
    """One frame of ground truth and detections with projected 2D boxes."""
    names, centers, sizes, rys = [], [], [], []
    for cls, mean in COUNTS.items():
        n = rng.poisson(mean)
        names += [cls] * n
        z = rng.uniform(5, 60, n)
        centers += list(np.column_stack([rng.uniform(-0.5, 0.5, n) * z, rng.uniform(0.8, 1.0, n), z]))
        sizes += list(np.array(SIZES[cls]) * rng.uniform(0.9, 1.1, (n, 3)))
        rys += list(rng.uniform(-np.pi, np.pi, n))
    n = len(names)
    center, size, ry = np.array(centers).reshape(n, 3), np.array(sizes).reshape(n, 3), np.array(rys)
    box = _box2d(center, size, ry) if n else np.zeros((0, 4))
    n_dc = rng.poisson(1)
    dc = np.column_stack([rng.uniform(0, W - 60, n_dc), rng.uniform(150, 200, n_dc)])
    dc = np.column_stack([dc, dc + rng.uniform(10, 60, (n_dc, 2))])
    gt = Boxes(np.array(names + ["DontCare"] * n_dc, dtype=object), np.concatenate([box, dc]),
               np.concatenate([rng.choice([0.0, 0.2, 0.4], n), -np.ones(n_dc)]),
               np.concatenate([rng.integers(0, 3, n), -np.ones(n_dc)]).astype(np.float64),
               np.concatenate([ry - np.arctan2(center[:, 0], center[:, 2]), -10 * np.ones(n_dc)]),
               np.concatenate([size, -np.ones((n_dc, 3))]), np.concatenate([center, -1000 * np.ones((n_dc, 3))]),
               np.concatenate([ry, -10 * np.ones(n_dc)]), np.zeros(n + n_dc))
    # detections: 80 % of the objects with noise (score higher when closer to the truth), plus 3 false positives
    keep = rng.random(n) < 0.8
    noise = rng.normal(0, 1, (int(keep.sum()), 3))
    d_center = center[keep] + noise * [0.3, 0.05, 1.0]
    d_size = size[keep] * rng.uniform(0.9, 1.1, (int(keep.sum()), 3))
    d_ry = ry[keep] + rng.normal(0, 0.2, int(keep.sum()))
    d_score = np.clip(0.9 - 0.2 * np.abs(noise).mean(1) + rng.normal(0, 0.05, len(d_ry)), 0.01, 1)
    n_fp = rng.poisson(3)
    fp_center = np.column_stack([rng.uniform(-10, 10, n_fp), np.ones(n_fp), rng.uniform(5, 50, n_fp)])
    fp_size = np.tile(SIZES["Car"], (n_fp, 1))
    fp_ry = rng.uniform(-np.pi, np.pi, n_fp)
    d_names = [names[i] for i in np.flatnonzero(keep)] + ["Car"] * n_fp
    c = np.concatenate([d_center, fp_center])
    s = np.concatenate([d_size, fp_size])
    r = np.concatenate([d_ry, fp_ry])
    m = len(d_names)
    dt = Boxes(np.array(d_names, dtype=object), _box2d(c, s, r) if m else np.zeros((0, 4)), np.zeros(m), np.zeros(m),
               r - np.arctan2(c[:, 0], c[:, 2]), s, c, r,
               np.concatenate([d_score, rng.uniform(0.05, 0.6, n_fp)]))
    return gt, dt


def bench_objects(frames: int) -> None:
    rng = np.random.default_rng(0)
    scenes = [synthetic_scene(rng) for _ in range(frames)]
    gt, dt = [s[0] for s in scenes], [s[1] for s in scenes]
    n_gt, n_dt = sum(map(len, gt)), sum(map(len, dt))
    t0, c0 = time.perf_counter(), time.process_time()
    result = evaluate_detection(gt, dt)
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"objects: {frames} frames, {n_gt} ground-truth boxes, {n_dt} detections: "
          f"2D+BEV+3D x 3 classes x 3 difficulties (+AOS) in {elapsed:.2f} s wall, {cpu:.2f} s CPU")
    for cls in ("Car", "Pedestrian", "Cyclist"):
        ap = {m: [round(result.ap(cls, m, d), 2) for d in ("easy", "moderate", "hard")] for m in ("bbox", "bev", "3d")}
        print(f"  {cls:<10} AP|R40 {ap}")


def bench_depth(frames: int) -> None:
    rng = np.random.default_rng(0)
    h, w = 192, 640
    dense = np.broadcast_to(np.geomspace(79, 3, h)[:, None], (h, w)).astype(np.float32)  # far at the top
    gt = dense * rng.uniform(0.97, 1.03, (h, w)).astype(np.float32)
    gt[rng.random((h, w)) > 0.3] = np.nan  # lidar-like sparsity
    pred_full = (dense * (1 + 0.1 * np.sin(np.arange(w) / 20.0))[None, :]).astype(np.float32)
    pred_half = pred_full[::2, ::2].copy()
    moving = np.zeros((h, w), dtype=bool)
    moving[:, : w // 2] = True
    for name, pred in (("same size", pred_full), ("half size, resized", pred_half)):
        ev = DepthEvaluator()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(frames):
            ev.add(pred, gt, moving, ~moving)
        out = ev.result()
        elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(f"depth ({name}): {frames} frames at {w}x{h} in {elapsed:.2f} s wall, {cpu:.2f} s CPU "
              f"({frames / elapsed:.0f} frames/s); abs_rel {out['unscaled']['abs_rel']:.4f}")


def perturbed_predictions(gt_bag: Path, out: Path, scale: float = 0.8) -> int:
    """A prediction bag for `gt_bag`: depth and odometry `scale` times the truth, boxes jittered."""
    rng = np.random.default_rng(0)
    n = 0
    first = None
    with BagWriter(out) as bag:
        for f in read_frames(gt_bag, require=("image", "camera_info", "depth", "objects", "odom")):
            depth = np.where(np.isfinite(f.depth), f.depth, 80.0).astype(np.float32)[::2, ::2] * scale
            K = f.K.copy()
            K[:2] /= 2
            first = f.T_odom_camera if first is None else first
            rel = np.linalg.inv(first) @ f.T_odom_camera
            rel[:3, 3] *= scale
            objs = [ObjectBox(o.class_name, o.track_id, o.center + rng.normal(0, 0.3, 3), o.size, o.rotation_y,
                              o.box2d + rng.normal(0, 2, 4), score=float(rng.uniform(0.3, 1.0)),
                              moving=o.moving) for o in f.objects]
            bag.write_prediction(Prediction(f.stamp_ns, f.frame_id, depth, K, objs, first @ rel))
            n += 1
    return n


def bench_bag(gt_bag: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        pred = Path(tmp) / "pred.mcap"
        n = perturbed_predictions(gt_bag, pred)
        for what in ("depth", "odom", "objects"):
            t0 = time.perf_counter()
            code = objdepth(["eval", what, "--pred", str(pred), "--gt", str(gt_bag), "--json", f"{tmp}/{what}.json"])
            print(f"objdepth eval {what} on {n} frames of {gt_bag}: exit {code}, "
                  f"{time.perf_counter() - t0:.2f} s wall including bag reading\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--depth-frames", type=int, default=1000)
    parser.add_argument("--object-frames", type=int, default=3769)
    parser.add_argument("--bag", type=Path, help="ground-truth bag for the end-to-end command run")
    args = parser.parse_args(argv)
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, {os.cpu_count()} CPUs visible, "
          f"load average {os.getloadavg()[0]:.1f}")
    bench_depth(args.depth_frames)
    bench_objects(args.object_frames)
    if args.bag:
        bench_bag(args.bag)
    return 0


if __name__ == "__main__":
    sys.exit(main())
