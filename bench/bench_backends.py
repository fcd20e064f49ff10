"""CPU latency of DepthNet, PoseNet, ObjectNet, depth + pose and the whole pipeline per inference backend.

For each model (the paper networks at 640x192, the lite networks at 320x96; random weights, anchors fitted
on a synthetic drive) the networks are exported to ONNX (runtime.onnx_export) and run on every backend
installed here: PyTorch fp32 (NCHW, as `precision: auto` resolves on a CPU without native bf16; `--bf16`
adds PyTorch bf16 channels-last), ONNX Runtime (CPU provider) and OpenVINO (CPU, f32). The backends run
interleaved, one call each in turn, so machine load hits them alike; the table gives medians. "pipeline"
is `Perception.process` on real synthetic frames (resize, networks, decoding with NMS at score threshold
0.5, tracking, scale correction). FLOPs from torch.utils.flop_counter (multiply-add = 2 FLOPs); the share
of peak is against `--core-peak` GFLOP/s times the threads (default 95 per core: 2 AVX2 cores ~ 190 GFLOP/s
fp32 FMA).

    PYTHONPATH=. OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/bench_backends.py --threads 2 --repeats 7

OMP_WAIT_POLICY is PASSIVE unless set (as the node sets it): on a loaded machine spinning OpenMP threads
cost PyTorch several times its idle latency.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as objdepth_node: idle OpenMP threads must not spin under load

import argparse
import copy
import importlib.metadata
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.model.precision import inference, prepare_input, prepare_module
from objdepth_ros.runtime.backends import OnnxEngine, available, cpu_model
from objdepth_ros.runtime.onnx_export import export_onnx, read_manifest
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("depth", "pose", "objects", "depth+pose", "pipeline")


def gflops(fn: Callable[[], object]) -> float:
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


def torch_calls(models, precision: str, size: tuple[int, int], osize: tuple[int, int]) -> dict[str, Callable]:
    """The four network parts on PyTorch in `precision` (bf16: channels-last with bf16 weights)."""
    cl = precision == "bf16"
    m = copy.deepcopy(models)
    for net in (m.depth, m.pose, m.objects):
        prepare_module(net, cl, bf16_weights=cl)
    x = prepare_input(torch.rand(1, 3, size[1], size[0]), cl)
    y = prepare_input(torch.rand(1, 3, size[1], size[0]), cl)
    xo = prepare_input(torch.rand(1, 3, osize[1], osize[0]), cl)

    def depth() -> None:
        with inference(precision):
            m.depth.depth(x).float().numpy()

    def pose() -> None:
        with inference(precision):
            m.pose.target_to_source(y, x, source_is_later=False).double().numpy()

    def objects() -> None:
        with inference(precision):
            m.objects(xo)

    return {"depth": depth, "pose": pose, "objects": objects, "depth+pose": lambda: (depth(), pose())}


def onnx_calls(engine: OnnxEngine, size: tuple[int, int], osize: tuple[int, int]) -> dict[str, Callable]:
    x = np.random.rand(1, 3, size[1], size[0]).astype(np.float32)
    y = np.random.rand(1, 3, size[1], size[0]).astype(np.float32)
    xo = np.random.rand(1, 3, osize[1], osize[0]).astype(np.float32)
    return {"depth": lambda: engine.depth_disp(x), "pose": lambda: engine.pose(y, x),
            "objects": lambda: engine.objects(xo), "depth+pose": lambda: (engine.depth_disp(x), engine.pose(y, x))}


def pipeline_call(models, backend: str, precision: str, folder: Path, drive: list) -> Callable:
    config = PerceptionConfig(backend=backend, precision=precision, onnx_dir=str(folder) if backend != "torch"
                              else None, score_threshold=0.5, channels_last=precision == "bf16")
    p = Perception(copy.deepcopy(models), config)
    state = {"i": 0}

    def step() -> None:
        f = drive[state["i"] % len(drive)]
        p.process(f.stamp_ns + (state["i"] // len(drive)) * len(drive) * 10**8, f.image, f.K, f.frame_id)
        state["i"] += 1

    return step


def bench_model(label: str, config: ModelConfig, args: argparse.Namespace, drive: list) -> list[dict]:
    torch.manual_seed(0)
    models = build_models(config).eval()
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    size, osize = tuple(config.input_size), tuple(config.objects_input_size)
    x = torch.rand(1, 3, size[1], size[0])
    xo = torch.rand(1, 3, osize[1], osize[0])
    flops = {"depth": gflops(lambda: models.depth(x)), "pose": gflops(lambda: models.pose(x, x)),
             "objects": gflops(lambda: models.objects(xo))}
    flops["depth+pose"] = flops["depth"] + flops["pose"]
    folder = Path(tempfile.mkdtemp(prefix="bench_backends_"))
    t0 = time.perf_counter()
    export_onnx(models, folder)
    print(f"{label}: exported in {time.perf_counter() - t0:.1f} s", flush=True)
    manifest = read_manifest(folder)
    variants: dict[str, dict[str, Callable]] = {"torch fp32": torch_calls(models, "fp32", size, osize)}
    variants["torch fp32"]["pipeline"] = pipeline_call(models, "torch", "fp32", folder, drive)
    if args.bf16:
        variants["torch bf16"] = torch_calls(models, "bf16", size, osize)
        variants["torch bf16"]["pipeline"] = pipeline_call(models, "torch", "bf16", folder, drive)
    for backend in ("onnxruntime", "openvino"):
        if available(backend):
            calls = onnx_calls(OnnxEngine(backend, folder, manifest, args.threads), size, osize)
            calls["pipeline"] = pipeline_call(models, backend, "fp32", folder, drive)
            variants[f"{backend} fp32"] = calls
    times: dict[tuple[str, str], list[float]] = {(v, part): [] for v in variants for part in PARTS}
    for v in variants.values():  # warm-up: kernel set-up, first-call allocations
        for part in PARTS:
            v[part]()
    for _ in range(args.repeats):
        for part in PARTS:
            for name, v in variants.items():  # interleaved: one call of each backend in turn
                t = time.perf_counter()
                v[part]()
                times[(name, part)].append((time.perf_counter() - t) * 1e3)
    rows = []
    for name in variants:
        row = {"model": label, "input": f"{size[0]}x{size[1]}", "backend": name}
        for part in PARTS:
            ms = statistics.median(times[(name, part)])
            row[f"{part}_ms"] = ms
            if part in flops:
                row[f"{part}_gflop"] = flops[part]
                row[f"{part}_peak"] = flops[part] / (ms / 1e3) / (args.core_peak * args.threads)
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def _version(pkg: str) -> str:
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2, help="intra-op threads of every backend (default 2)")
    parser.add_argument("--repeats", type=int, default=7, help="timed calls per backend and part (default 7)")
    parser.add_argument("--core-peak", type=float, default=95.0,
                        help="fp32 peak GFLOP/s of one core, for the share of peak (default 95: AVX2 FMA, ~3 GHz)")
    parser.add_argument("--bf16", action="store_true", help="also PyTorch bf16 channels-last (slow where emulated)")
    parser.add_argument("--models", nargs="+", default=["paper", "lite"], choices=("paper", "lite"))
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    load = [os.getloadavg()[0]]
    rows = []
    for label in args.models:
        config = ModelConfig.from_yaml(ROOT / "config" / f"model_{label}.yaml")
        size = (640, 192) if label == "paper" else (320, 96)
        config = ModelConfig.from_dict({**config.to_dict(), "input_size": list(size)})
        cam = {"width": size[0], "height": size[1]}
        drive = list(generate_drive(config_from_dict({"frames": 6, "camera": cam}), 3))
        rows += bench_model(label, config, args, drive)
    load.append(os.getloadavg()[0])
    cap = torch.backends.cpu.get_cpu_capability()
    print(f"\nCPU: {cpu_model()} ({os.cpu_count()} logical CPUs), torch capability {cap}, threads {args.threads}; "
          f"torch {torch.__version__}, onnxruntime {_version('onnxruntime')}, openvino {_version('openvino')}; "
          f"1-minute load average {load[0]:.1f} at start, {load[1]:.1f} at end; medians of {args.repeats}\n")
    print("| model | input | backend | DepthNet ms | PoseNet ms | ObjectNet ms | depth+pose ms (Hz) | pipeline ms (Hz) "
          "| % of peak: depth / pose / objects |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        dp, pl = r["depth+pose_ms"], r["pipeline_ms"]
        print(f"| {r['model']} | {r['input']} | {r['backend']} | {r['depth_ms']:.0f} | {r['pose_ms']:.0f} "
              f"| {r['objects_ms']:.0f} | {dp:.0f} ({1e3 / dp:.1f}) | {pl:.0f} ({1e3 / pl:.1f}) "
              f"| {100 * r['depth_peak']:.0f} / {100 * r['pose_peak']:.0f} / {100 * r['objects_peak']:.0f} |")
    print("\nGFLOP per call: " + "; ".join(
        f"{r['model']} {r['input']}: depth {r['depth_gflop']:.1f}, pose {r['pose_gflop']:.1f}, objects "
        f"{r['objects_gflop']:.1f}" for r in rows if r["backend"] == "torch fp32"))
    if args.json:
        args.json.write_text(json.dumps({"cpu": cpu_model(), "capability": cap, "threads": args.threads,
                                         "load_average": load, "core_peak": args.core_peak, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
