"""CPU latency of DepthNet, PoseNet, ObjectNet, depth + pose and the whole pipeline per inference backend.

For each model (the paper networks at 640x192, the lite networks at 320x96; random weights, anchors fitted
on a synthetic drive) the networks are exported to ONNX (runtime.onnx_export) and run on every backend
installed here: PyTorch fp32 (NCHW, as `precision: auto` resolves on a CPU without native bf16; `--bf16`
adds PyTorch bf16 channels-last), ONNX Runtime (CPU provider) and OpenVINO (CPU, f32). Each also runs
"parallel" (runtime.parallel: the networks side by side in lanes with a share of the threads each; the
single-network rows then give one network on its lane's share, depth+pose has DepthNet and PoseNet side by
side), and the ONNX backends run "int8" (DepthNet and PoseNet from ONNX Runtime's static QDQ int8 files,
runtime.int8, calibrated on the synthetic frames: random weights, so the accuracy cost is not measured
here; ObjectNet stays fp32; OpenVINO runs the same QDQ files). The variants run interleaved, one call each
in turn, so machine load hits them alike; the table gives medians. "pipeline" is `Perception.process` on
real synthetic frames (resize, networks, decoding with NMS at score threshold 0.5, tracking, scale
correction). FLOPs from torch.utils.flop_counter (multiply-add = 2 FLOPs); the share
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
from objdepth_ros.runtime.int8 import accept_int8, int8_manifest, quantize_files
from objdepth_ros.runtime.onnx_export import export_onnx, read_manifest
from objdepth_ros.runtime.parallel import Lanes, plan_lanes
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

from scratch import scratch_folder

ROOT = Path(__file__).resolve().parents[1]
PARTS = ("depth", "pose", "objects", "depth+pose", "pipeline")


def gflops(fn: Callable[[], object]) -> float:
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


def synthetic_int8(folder: Path, drive: list, bench: str) -> dict:
    """Quantise the exported DepthNet and PoseNet in `folder` (runtime.int8's static QDQ files) calibrated
    on the synthetic `drive`'s frames; the int8 manifest. Random weights: the accuracy is not measured."""
    calib = [np.ascontiguousarray(f.image.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0 for f in drive]
    report = {"calibration_frames": len(calib), "source": f"{bench}: synthetic frames, random weights; accuracy "
              "not measured"}
    accept_int8(folder, quantize_files(folder, calib), report)
    return int8_manifest(read_manifest(folder), folder)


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


def lane_calls(calls: dict[str, Callable], threads: int) -> dict[str, Callable]:
    """The parts in runtime.parallel's lanes: each network alone in its lane (on the lane's share of the
    threads), DepthNet and PoseNet side by side (the lanes of a frame without ObjectNet)."""
    with_objects, pair = Lanes(plan_lanes(threads, objects=True)), Lanes(plan_lanes(threads, objects=False))
    return {"depth": lambda: pair.run({"depth": calls["depth"]}, {}),
            "pose": lambda: pair.run({"pose": calls["pose"]}, {}),
            "objects": lambda: with_objects.run({"objects": calls["objects"]}, {}),
            "depth+pose": lambda: pair.run({"depth": calls["depth"], "pose": calls["pose"]}, {})}


def lane_threads(threads: int) -> dict[str, int]:
    """Each network's intra-op threads in `lane_calls`."""
    with_objects, pair = plan_lanes(threads, objects=True), plan_lanes(threads, objects=False)
    return {**with_objects.network_threads(), **pair.network_threads()}


def pipeline_call(models, backend: str, precision: str, folder: Path, drive: list, parallel: bool = False,
                  int8: bool = False) -> Callable:
    config = PerceptionConfig(backend=backend, precision=precision, onnx_dir=str(folder) if backend != "torch"
                              else None, score_threshold=0.5, channels_last=precision == "bf16",
                              parallel_networks="on" if parallel else "off", int8=int8)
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
    folder = scratch_folder("bench_backends_")
    t0 = time.perf_counter()
    export_onnx(models, folder)
    print(f"{label}: exported in {time.perf_counter() - t0:.1f} s", flush=True)
    manifest = read_manifest(folder)
    manifests = {"fp32": manifest}
    if args.int8 and available("onnxruntime"):
        t0 = time.perf_counter()
        manifests["int8"] = synthetic_int8(folder, drive, "bench_backends.py")
        print(f"{label}: int8 DepthNet and PoseNet calibrated on {len(drive)} frames in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
    modes = (False, True) if args.parallel else (False,)
    variants: dict[str, dict[str, Callable]] = {}
    precisions = ("fp32", "bf16") if args.bf16 else ("fp32",)
    for parallel in modes:
        for precision in precisions:
            calls = torch_calls(models, precision, size, osize)
            calls = lane_calls(calls, args.threads) if parallel else calls
            calls["pipeline"] = pipeline_call(models, "torch", precision, folder, drive, parallel)
            variants[f"torch {precision}" + " parallel" * parallel] = calls
    for backend in ("onnxruntime", "openvino"):
        if not available(backend):
            continue
        for arithmetic, files in manifests.items():
            for parallel in modes:
                lanes = lane_threads(args.threads) if parallel else None
                calls = onnx_calls(OnnxEngine(backend, folder, files, args.threads, lanes), size, osize)
                calls = lane_calls(calls, args.threads) if parallel else calls
                calls["pipeline"] = pipeline_call(models, backend, "fp32", folder, drive, parallel,
                                                  int8=arithmetic == "int8")
                variants[f"{backend} {arithmetic}" + " parallel" * parallel] = calls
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
    parser.add_argument("--no-parallel", dest="parallel", action="store_false",
                        help="leave out the parallel rows (networks side by side in lanes)")
    parser.add_argument("--no-int8", dest="int8", action="store_false",
                        help="leave out the int8 rows (ONNX Runtime static int8 DepthNet and PoseNet)")
    parser.add_argument("--frames", type=int, default=16,
                        help="synthetic frames: the pipeline drive, the int8 calibration (default 16; int8 needs 16)")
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
        drive = list(generate_drive(config_from_dict({"frames": args.frames, "camera": cam}), 3))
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
