"""Speed, memory and image quality of the synthetic world (run by hand; figures go to docs/synthetic-world.md).

    .venv/bin/python bench/bench_synth.py [--size 640x192] [--frames 50 200] [--seed 0]
                                          [--parts speed floor fidelity memory] [--parts workers steady]
                                          [--rounds 2] [--old DIR]

1. speed: renders frames of the default drive in one process with three texture settings, point-sampled
   (`textures.filter_px: 0`, the renderer before anti-aliasing, byte for byte), footprint-filtered (the
   default) and anisotropic (`max_taps: 8`), plus the default with the frame written to a bag, alternating
   frame by frame so that machine load affects all alike; frames/s by wall clock and by process CPU time
   (what the work costs; wall time includes waiting for the cores on a shared machine) and the ratios.
2. floor: the photometric error (0.85 SSIM + 0.15 L1) of views synthesized with EXACT depth and poses, the
   floor a self-supervised loss cannot go below: seeds 0, 1, 3, target frame 3, sources 4 and 2, at 320x96
   and 640x192; mean pe on background pixels and on moving-car pixels (all, and 2 px inside their
   silhouettes), object-aware warp (paper Eq. 8) and camera-only warp (Eq. 0).
3. fidelity: each setting against supersampled point samples (Gaussian std 0.5 px, and a 1-pixel box)
   by depth band: RMSE and the ratio of image-gradient energy; and how much the colour of one surface point
   changes between frames (exact correspondences) against the colour half a pixel away.
4. memory: for each --frames count, a fresh subprocess streams `generate_drive` into a bag with `BagWriter`
   and reports peak traced Python/NumPy memory (tracemalloc) and peak RSS; flat = streamed, not held.
5. workers: `objdepth synth` end to end as a user runs it (a fresh process: imports, world, workers, bag) at
   --size with the smallest --frames, `--workers 1` and `--workers 2`, and with `--old DIR` also the command of
   another checkout's code (e.g. `git archive <commit> objdepth_ros | tar -x -C DIR`); --rounds rounds, the
   order reversed every other round so that load drift hits all alike. Frames/s by wall clock including
   start-up, the command's own rate after the first frame (steady state), CPU seconds of the command and its
   workers, and each bag's sha256 (every bag is named alike, so equal hashes mean equal bytes).
6. steady: the steady state, interleaved finely enough for a shared machine's changing load: in this process,
   bursts of 12 frames rendered in-process and by 2 workers (a fresh pool per burst, its start included), each
   written to a bag, in turn for --rounds + 1 rounds (the first a warm-up); frames/s by wall clock, the ratio.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import torch

from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.synth.parallel import render_in_workers
from objdepth_ros.synth.world import SynthWorld, generate_drive, load_config

from timing import Timings, interleaved

SETTINGS = {"point-sampled": {"filter_px": 0.0}, "filtered": {}, "anisotropic": {"max_taps": 8}}


def config_for(size: str, frames: int, textures: dict | None = None):
    config = load_config()
    config.camera.width, config.camera.height = (int(v) for v in size.split("x"))
    config.frames = frames
    for key, value in (textures or {}).items():
        setattr(config.textures, key, value)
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


def speed(size: str, frames: int, seed: int) -> None:
    worlds = {name: SynthWorld(config_for(size, frames, tx), seed) for name, tx in SETTINGS.items()}
    worlds["filtered + bag"] = SynthWorld(config_for(size, frames), seed)
    timings = Timings(worlds)
    for world in worlds.values():
        world.render(0)  # warm-up: caches, first allocations
    load = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory() as tmp, BagWriter(Path(tmp) / "drive") as writer:
        for k in range(frames):
            for name, world in worlds.items():
                with timings.time(name):
                    frame = world.render(k)
                    if name.endswith("bag"):
                        writer.write_frame(frame)
    totals = {name: [timings.total(name), timings.cpu_total(name)] for name in worlds}
    load.append(os.getloadavg()[0])
    print(f"speed at {size}, {frames} frames, seed {seed}, {os.cpu_count()} cores, torch threads "
          f"{torch.get_num_threads()}, 1-min load {load[0]:.1f} -> {load[1]:.1f}")
    print("| textures | frames/s (wall) | frames/s (CPU time) | ms/frame (CPU) | CPU time vs point-sampled |")
    print("| --- | --- | --- | --- | --- |")
    base = totals["point-sampled"][1]
    for name, (wall, cpu) in totals.items():
        print(f"| {name} | {frames / wall:.1f} | {frames / cpu:.1f} | {1000 * cpu / frames:.1f} | {cpu / base:.2f} |")


def _t(x) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


def pair_floor(world: SynthWorld, kt: int, ks: int) -> dict[str, tuple[float, int]]:
    """Mean pe of target kt synthesized from source ks with exact depth and poses, per pixel group."""
    import cv2  # here, not at the top: the memory children measure the renderer's footprint alone

    from objdepth_ros.selfsup.losses import photometric_error
    from objdepth_ros.selfsup.warp import slot_map_from_instances, synthesize_view

    ft, fs = world.render(kt), world.render(ks)
    tt, ts = world.truth(kt), world.truth(ks)
    in_s = {int(i): j for j, i in enumerate(ts.track_ids)}
    in_t = {int(i): j for j, i in enumerate(tt.track_ids)}
    ids = [o.track_id for o in ft.objects if o.track_id in in_s]
    L_t = _t(np.stack([tt.T_camera_objects[in_t[i]] for i in ids]))[None]
    L_s = _t(np.stack([ts.T_camera_objects[in_s[i]] for i in ids]))[None]
    valid = torch.ones(1, len(ids), dtype=torch.bool)
    instances = torch.as_tensor(ft.instances.astype(np.int64))[None]
    slot = slot_map_from_instances(instances, torch.tensor([ids]), valid)
    target, source = (_t(f.image / 255.0).permute(2, 0, 1)[None] for f in (ft, fs))
    depth = _t(np.nan_to_num(ft.depth, nan=1e4))[None, None]  # sky: far enough to move with rotation only
    K, T = _t(ft.K)[None], _t(np.linalg.inv(fs.T_odom_camera) @ ft.T_odom_camera)[None]
    cam = synthesize_view(source, depth, K, T)
    obj = synthesize_view(source, depth, K, T, L_t, L_s, valid, slot)
    both = (cam.valid[0, 0] & obj.valid[0, 0]).numpy()
    movers = np.isin(ft.instances, [i for i in ids if tt.moving[in_t[i]]]) & both
    inner = cv2.erode(movers.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    groups = {"background": (ft.instances == 0) & np.isfinite(ft.depth) & both, "moving cars": movers,
              "moving cars, 2 px inside": inner}
    out = {}
    for warp, view in (("object-aware", obj), ("camera-only", cam)):
        pe = photometric_error(view.image, target)[0, 0].numpy()
        for group, mask in groups.items():
            out[f"{group}, {warp}"] = (float(pe[mask].sum()), int(mask.sum()))
    return out


def floor(seed_list=(0, 1, 3), sizes=("320x96", "640x192")) -> None:
    print("\nphotometric error floor with exact depth and poses: mean pe over seeds 0, 1, 3, target 3, sources 4 and 2")
    for size in sizes:
        rows = {}
        for name, tx in SETTINGS.items():
            sums = {}
            for seed in seed_list:
                world = SynthWorld(config_for(size, 6, tx), seed)
                for ks in (4, 2):
                    for key, (s, n) in pair_floor(world, 3, ks).items():
                        acc = sums.setdefault(key, [0.0, 0])
                        acc[0] += s
                        acc[1] += n
            rows[name] = {key: s / max(n, 1) for key, (s, n) in sums.items()}
            pixels = {key: n for key, (_, n) in sums.items()}
        print(f"\n{size} (pixels: " + ", ".join(f"{k.split(',')[0]} {v}" for k, v in pixels.items()
                                               if k.endswith("object-aware")) + ")")
        keys = list(rows["filtered"])
        print("| pixels, warp | " + " | ".join(rows) + " |")
        print("| --- |" + " --- |" * len(rows))
        for key in keys:
            print(f"| {key} | " + " | ".join(f"{rows[name][key]:.3f}" for name in rows) + " |")


def _supersampled(world: SynthWorld, k: int, u, v, sigma: float | None, n: int = 16):
    """Weighted mean of point samples on an n x n sub-pixel grid: Gaussian of std `sigma` px over +-3 sigma,
    or (sigma None) the 1-pixel box; and whether all samples of a pixel hit the same surface."""
    extent = 3 * sigma if sigma else 0.5
    grid = ((np.arange(n) + 0.5) / n * 2 - 1) * extent
    du, dv = (a.ravel() for a in np.meshgrid(grid, grid))
    weight = np.exp(-(du**2 + dv**2) / (2 * sigma**2)) if sigma else np.ones_like(du)
    weight /= weight.sum()
    acc, same = 0.0, np.ones(u.shape, bool)
    centre = world.cast(k, u, v)["hit"]
    for i in range(len(du)):
        hit = world.cast(k, u + du[i], v + dv[i])
        acc = acc + weight[i] * hit["rgb"]
        same &= hit["hit"] == centre
    return acc, same


def _gradient(img: np.ndarray) -> np.ndarray:
    g = img.mean(-1)
    return np.abs(np.diff(g, axis=1))[:-1] + np.abs(np.diff(g, axis=0))[:, :-1]


def _stability(world: SynthWorld, rng) -> tuple[np.ndarray, np.ndarray]:
    """|colour change| of background points between frames (exact correspondences), and half a pixel off."""
    same_point, off = [], []
    K, W, H = world.K, world.width, world.height
    for t, s in ((5, 6), (5, 4), (12, 14)):
        ft = world.render(t)
        T = np.linalg.inv(world.odom_pose(s)) @ ft.T_odom_camera
        bg = np.argwhere((ft.instances == 0) & np.isfinite(ft.depth))
        v, u = bg[rng.choice(len(bg), 3000, replace=False)].T.astype(np.float64)
        at_t = world.cast(t, u, v)
        X = (np.linalg.inv(K) @ np.stack([u, v, np.ones_like(u)])) * at_t["depth"]
        Xs = T[:3, :3] @ X + T[:3, 3:]
        p = K @ Xs
        us, vs = p[0] / p[2], p[1] / p[2]
        inside = (us > 0) & (us < W - 1) & (vs > 0) & (vs < H - 1) & (Xs[2] > 0.5)
        at_s = world.cast(s, us[inside], vs[inside])
        hit = np.abs(at_s["depth"] - Xs[2, inside]) < 1e-9 * Xs[2, inside]
        same_point.append(np.abs(at_s["rgb"] - at_t["rgb"][inside]).max(-1)[hit])
        shifted = world.cast(s, us[inside], vs[inside] + 0.5)
        off.append(np.abs(shifted["rgb"] - at_t["rgb"][inside]).max(-1)[hit])
    return np.concatenate(same_point), np.concatenate(off)


def fidelity(seed: int, size: str = "320x96") -> None:
    print(f"\nfidelity at {size}, seed {seed}, frame 3: RMSE / gradient-energy ratio against supersampled point "
          "samples (16 x 16 per pixel), on pixels whose samples all hit one surface")
    point = SynthWorld(config_for(size, 20, SETTINGS["point-sampled"]), seed)
    uu, vv = (a.astype(np.float64) for a in np.meshgrid(np.arange(point.width), np.arange(point.height)))
    depth = point.cast(3, uu, vv)["depth"]
    bands = ((0, 10), (10, 20), (20, 40), (40, 400))
    for reference_name, sigma in (("Gaussian std 0.5 px", 0.5), ("1-pixel box", None)):
        reference, same = _supersampled(point, 3, uu, vv, sigma)
        print(f"\nreference: {reference_name}")
        print("| textures | " + " | ".join(f"{lo}-{hi} m" for lo, hi in bands) + " |")
        print("| --- |" + " --- |" * len(bands))
        for name, tx in SETTINGS.items():
            img = SynthWorld(config_for(size, 20, tx), seed).cast(3, uu, vv)["rgb"]
            cells = []
            for lo, hi in bands:
                m = same & (depth >= lo) & (depth < hi)
                rmse = np.sqrt(np.mean((img - reference)[m] ** 2))
                g = m[:-1, :-1]
                cells.append(f"{rmse:.4f} / {_gradient(img)[g].mean() / _gradient(reference)[g].mean():.2f}")
            print(f"| {name} | " + " | ".join(cells) + " |")
    print("\ncolour change of one surface point between frames (seed 1, pairs 5-6, 5-4, 12-14, max over RGB)")
    print("| textures | median | 99th percentile | half a pixel off: median |")
    print("| --- | --- | --- | --- |")
    for name, tx in SETTINGS.items():
        same_point, off = _stability(SynthWorld(config_for(size, 20, tx), 1), np.random.default_rng(0))
        print(f"| {name} | {np.median(same_point):.4f} | {np.percentile(same_point, 99):.4f} | {np.median(off):.4f} |")


def memory(size: str, frame_counts: list[int], seed: int) -> None:
    print(f"\nmemory streaming to a bag at {size} (times include tracemalloc's overhead)")
    print("| frames | wall s | CPU s | peak traced MiB | peak RSS MiB | bag MiB |")
    print("| --- | --- | --- | --- | --- | --- |")
    for frames in frame_counts:
        out = subprocess.run([sys.executable, __file__, "--child", str(frames), "--size", size, "--seed", str(seed)],
                             check=True, capture_output=True, text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(f"| {frames} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {r['peak_traced_mb']:.1f} | "
              f"{r['peak_rss_mb']:.0f} | {r['bag_mb']:.1f} |")


def _bag_sha256(path: Path) -> str:
    """sha256 over a bag's files (a bare .mcap file or a folder): relative paths and bytes."""
    digest = hashlib.sha256()
    for f in sorted(path.rglob("*")) if path.is_dir() else [path]:
        if f.is_file():
            digest.update((f.relative_to(path).as_posix() if path.is_dir() else f.name).encode())
            digest.update(f.read_bytes())
    return digest.hexdigest()


def _synth_command(code: Path, size: str, frames: int, seed: int, workers: int | None, out: Path) -> dict:
    """Run `objdepth synth` with the package at `code` (workers None: the old command, which has no
    --workers); wall, CPU (the command and the workers it waited for), its steady rate, the bag's hash."""
    cmd = [sys.executable, "-m", "objdepth_ros.cli", "synth", "--out", str(out), "--size", size, "--frames",
           str(frames), "--seed", str(seed), "--force"]
    if workers is not None:
        cmd += ["--workers", str(workers)]
    env = {**os.environ, "PYTHONPATH": str(code), "TQDM_DISABLE": "1"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter()
    # cwd: `python -m` puts the working directory first on sys.path, ahead of PYTHONPATH
    text = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env, cwd=out.parent).stdout
    wall = time.perf_counter() - wall
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    steady = re.search(r"\(([0-9.]+) after the first\)", text)
    return {"wall_s": wall, "cpu_s": after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime,
            "steady": float(steady.group(1)) if steady else None, "sha256": _bag_sha256(out)}


def workers(size: str, frames: int, seed: int, rounds: int, old: Path | None) -> None:
    here = Path(__file__).resolve().parents[1]
    variants = {"--workers 1 (in-process)": (here, 1), "--workers 2": (here, 2)}
    if old is not None:
        variants = {f"old code ({old})": (old.resolve(), None), **variants}
    runs: dict[str, list[dict]] = {name: [] for name in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for name, (code, n) in list(variants.items())[::1 if r % 2 == 0 else -1]:
                out = Path(tmp) / str(list(variants).index(name)) / "drive.mcap"  # one name for every bag
                out.parent.mkdir(exist_ok=True)
                load = os.getloadavg()[0]
                runs[name].append({**_synth_command(code, size, frames, seed, n, out), "load": load})
    print(f"\nobjdepth synth end to end at {size}, {frames} frames, seed {seed}, {rounds} rounds (order reversed "
          f"every other round), {os.cpu_count()} cores")
    print("| command | frames/s incl. start-up (wall, all runs) | frames/s after the first frame | wall s per run "
          "| 1-min load at each start | CPU s per run | wall vs --workers 1 | bag sha256 |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    base = sum(r["wall_s"] for r in runs["--workers 1 (in-process)"])
    for name, rs in runs.items():
        wall = sum(r["wall_s"] for r in rs)
        steady = [r["steady"] for r in rs if r["steady"] is not None]
        steady_text = f"{len(steady) / sum(1 / v for v in steady):.1f}" if steady else "-"  # harmonic mean
        hashes = ", ".join(sorted({r["sha256"][:16] for r in rs}))
        walls = " / ".join(f"{r['wall_s']:.0f}" for r in rs)
        loads = " / ".join(f"{r['load']:.1f}" for r in rs)
        print(f"| {name} | {frames * len(rs) / wall:.1f} | {steady_text} | {walls} | {loads} | "
              f"{sum(r['cpu_s'] for r in rs) / len(rs):.1f} | {base / wall:.2f} | {hashes} |")


def steady_workers(size: str, seed: int, rounds: int, burst: int = 12) -> None:
    world = SynthWorld(config_for(size, burst), seed)
    sources = {"--workers 1 (in-process)": lambda: (world.render(k) for k in range(burst)),
               "--workers 2": lambda: render_in_workers(world, 2)}
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        writers = {name: stack.enter_context(BagWriter(Path(tmp) / str(i))) for i, name in enumerate(sources)}

        def burst_of(name: str):
            def run(r: int) -> None:
                for frame in sources[name]():  # stamps moved on by one drive per burst: the bag wants them rising
                    writers[name].write_frame(dataclasses.replace(frame, stamp_ns=frame.stamp_ns + r * 10**12))
            return run

        load = os.getloadavg()[0]
        timings = interleaved({name: burst_of(name) for name in sources}, rounds, warmup=1)
        load = f"{load:.1f} -> {os.getloadavg()[0]:.1f}"
    print(f"\nsteady state at {size}: {rounds} rounds of {burst}-frame bursts, written to bags, alternated "
          f"(after 1 warm-up round), 1-min load {load}")
    print("| renderer | frames/s (wall) | wall vs --workers 1 |")
    print("| --- | --- | --- |")
    base = timings.total("--workers 1 (in-process)")
    for name in sources:
        print(f"| {name} | {burst * rounds / timings.total(name):.1f} | {base / timings.total(name):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="640x192")
    parser.add_argument("--frames", type=int, nargs="+", default=[50, 200])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--parts", nargs="+", default=["speed", "floor", "fidelity", "memory"],
                        choices=["speed", "floor", "fidelity", "memory", "workers", "steady"],
                        help="default: the first four; workers and steady time the processes of `--workers`")
    parser.add_argument("--rounds", type=int, default=2, help="workers, steady: rounds (default: 2)")
    parser.add_argument("--old", type=Path, help="workers: also time `objdepth synth` of the package in this folder")
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child is not None:
        print(json.dumps(stream_case(args.size, args.child, args.seed)))
        return
    if "speed" in args.parts:
        speed(args.size, min(args.frames), args.seed)
    if "floor" in args.parts:
        floor()
    if "fidelity" in args.parts:
        fidelity(args.seed)
    if "memory" in args.parts:
        memory(args.size, args.frames, args.seed)
    if "workers" in args.parts:
        workers(args.size, min(args.frames), args.seed, args.rounds, args.old)
    if "steady" in args.parts:
        steady_workers(args.size, args.seed, args.rounds)
    print(f"\nnumpy {np.__version__}, torch {torch.__version__}; machine shared with other work while measuring")


if __name__ == "__main__":
    main()
