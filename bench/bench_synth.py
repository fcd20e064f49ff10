"""Rendering speed and memory of the synthetic world (run by hand; figures go to docs/synthetic-world.md).

    .venv/bin/python bench/bench_synth.py [--size 640x192] [--frames 50 200] [--seed 0]

1. Speed: renders frames of the default drive in one process, alternating a render-only pass and a
   render + write-to-bag pass frame by frame, so machine load affects both alike; reports frames/s by
   wall clock and by process CPU time (CPU time is what the work costs; wall time includes waiting for
   the cores when the machine is shared), the cast/shade split, and the ratio of the two variants.
2. Memory: for each --frames count, a fresh subprocess streams `generate_drive` into a bag with
   `BagWriter` and reports peak traced Python/NumPy memory (tracemalloc) and peak RSS; flat across
   frame counts means the drive is streamed, not held.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

from objdepth_ros.data import synth_render
from objdepth_ros.data.bag import BagWriter
from objdepth_ros.data.synth import SynthWorld, generate_drive, load_config


def config_for(size: str, frames: int):
    config = load_config()
    config.camera.width, config.camera.height = (int(v) for v in size.split("x"))
    config.frames = frames
    return config


def stream_case(size: str, frames: int, seed: int) -> dict:
    """Child process: stream one drive into a bag; peak memory and speed."""
    config = config_for(size, frames)
    with tempfile.TemporaryDirectory() as tmp:
        tracemalloc.start()
        wall, cpu = time.perf_counter(), time.process_time()
        with BagWriter(Path(tmp) / "drive") as writer:
            for frame in generate_drive(config, seed):
                writer.write_frame(frame)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        bag_bytes = sum(f.stat().st_size for f in (Path(tmp) / "drive").rglob("*") if f.is_file())
    return {"frames": frames, "wall_s": wall, "cpu_s": cpu, "peak_traced_mb": peak / 2**20,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "bag_mb": bag_bytes / 2**20}


def speed(size: str, frames: int, seed: int) -> dict:
    """Render-only and render+write frames alternately in one process; split the render time."""
    config = config_for(size, frames)
    world = SynthWorld(config, seed)
    world.render(0)  # warm-up: caches, first allocations
    totals = {"render": [0.0, 0.0], "render+bag": [0.0, 0.0], "cast": [0.0, 0.0], "shade": [0.0, 0.0]}

    def timed(key, fn, *args):
        w, c = time.perf_counter(), time.process_time()
        out = fn(*args)
        totals[key][0] += time.perf_counter() - w
        totals[key][1] += time.process_time() - c
        return out

    cast, shade = synth_render.cast, synth_render.shade
    synth_module = sys.modules["objdepth_ros.data.synth"]
    synth_module.cast = lambda *a: timed("cast", cast, *a)
    synth_module.shade = lambda *a: timed("shade", shade, *a)
    load = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory() as tmp, BagWriter(Path(tmp) / "drive") as writer:
        for k in range(frames):
            timed("render", world.render, k)
            frame = timed("render+bag", world.render, k)
            timed("render+bag", writer.write_frame, frame)
    synth_module.cast, synth_module.shade = cast, shade
    load.append(os.getloadavg()[0])
    # cast/shade ran in both variants: per-frame figures are over 2 * frames renders
    return {"frames": frames, "load_1min": load, "totals": totals, "cores": os.cpu_count()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="640x192")
    parser.add_argument("--frames", type=int, nargs="+", default=[50, 200])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(stream_case(args.size, args.child, args.seed)))
        return

    s = speed(args.size, min(args.frames), args.seed)
    n = s["frames"]
    t = s["totals"]
    print(f"speed at {args.size}, {n} frames, seed {args.seed}, {s['cores']} cores, "
          f"1-min load {s['load_1min'][0]:.1f} -> {s['load_1min'][1]:.1f}")
    print("| variant | frames/s (wall) | frames/s (CPU time) | ms/frame (wall) |")
    print("| --- | --- | --- | --- |")
    for key in ("render", "render+bag"):
        wall, cpu = t[key]
        print(f"| {key} | {n / wall:.1f} | {n / cpu:.1f} | {1000 * wall / n:.1f} |")
    print(f"render+bag / render wall-time ratio: {t['render+bag'][0] / t['render'][0]:.2f}")
    renders = 2 * n
    print(f"per render: cast {1000 * t['cast'][0] / renders:.1f} ms, shade {1000 * t['shade'][0] / renders:.1f} ms "
          f"(wall); rest = camera, culling, objects, uint8 conversion")

    print(f"\nmemory streaming to a bag at {args.size} (times include tracemalloc's overhead)")
    print("| frames | wall s | CPU s | peak traced MiB | peak RSS MiB | bag MiB |")
    print("| --- | --- | --- | --- | --- | --- |")
    for frames in args.frames:
        out = subprocess.run([sys.executable, __file__, "--child", str(frames), "--size", args.size,
                              "--seed", str(args.seed)], check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(f"| {frames} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['peak_traced_mb']:.1f} | "
              f"{r['peak_rss_mb']:.0f} | {r['bag_mb']:.1f} |")
    print(f"\nnumpy {np.__version__}; machine shared with other work while measuring")


if __name__ == "__main__":
    main()
