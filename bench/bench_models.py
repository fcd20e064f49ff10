"""FLOPs and CPU forward latency of DepthNet, PoseNet and ObjectNet: fp32 NCHW vs bf16 channels-last.

Both variants of a network run alternately in the same process (A, B, A, B, ...), so machine load hits
them alike; the speed-up is the ratio of their medians. The bf16 variant is the inference setup of
`precision`: channels-last, bf16 autocast, convolution weights stored in bf16. The matmul peak
(torch.mm of 1024x1024 matrices, fp32 and bf16) is probed between the network runs of the same
process, giving each network's achieved share of peak under the same load. For DepthNet the median
relative depth difference between the two variants is reported too. Batch 1, FLOPs from
torch.utils.flop_counter (multiply-add = 2 FLOPs).

    .venv/bin/python bench/bench_models.py [--threads 2] [--repeats 15] [--json out.json]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import platform
import statistics
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.depth import DepthNet
from objdepth_ros.model.objects import ObjectNet
from objdepth_ros.model.pose import PoseNet
from objdepth_ros.model.precision import inference, prepare_input, prepare_module

from timing import timed

ROOT = Path(__file__).resolve().parents[1]


def count_flops(fn) -> float:
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops() / 1e9


NETWORKS = {"depth": DepthNet, "pose": PoseNet, "objects": ObjectNet}


def _calls(net, name: str, x: torch.Tensor):
    if name == "pose":
        y = x.flip(-1)
        return lambda: net(x, y)
    return lambda: net(x)


class PeakProbe:
    """Matmul throughput measured between the network runs, so that it sees the same machine load."""

    def __init__(self, n: int = 1024):
        self.n = n
        self.mats = {dt: (torch.randn(n, n).to(dt), torch.randn(n, n).to(dt)) for dt in (torch.float32, torch.bfloat16)}
        self.times: dict[torch.dtype, list[float]] = {dt: [] for dt in self.mats}
        for a, b in self.mats.values():
            torch.mm(a, b)

    def probe(self) -> None:
        for dt, (a, b) in self.mats.items():
            self.times[dt].append(timed(lambda a=a, b=b: torch.mm(a, b)))

    def gflops(self, dtype: torch.dtype) -> float:
        return 2 * self.n**3 / statistics.median(self.times[dtype]) / 1e9


def bench_network(config: ModelConfig, name: str, size: tuple[int, int], repeats: int, peak: PeakProbe) -> dict:
    torch.manual_seed(0)
    ref = NETWORKS[name](config).eval()
    fast = prepare_module(copy.deepcopy(ref), channels_last=True, bf16_weights=True)
    x = torch.rand(1, 3, size[1], size[0])
    xc = prepare_input(x, True)
    gflops = count_flops(_calls(ref, name, x))
    run_ref, run_fast = _calls(ref, name, x), _calls(fast, name, xc)
    with inference("fp32"):
        run_ref()
    with inference("bf16"):
        run_fast()
    t_ref, t_fast = [], []
    for _ in range(repeats):
        peak.probe()
        with inference("fp32"):
            t_ref.append(timed(run_ref))
        with inference("bf16"):
            t_fast.append(timed(run_fast))
    row = {
        "network": name,
        "size": f"{size[0]}x{size[1]}",
        "params_M": sum(p.numel() for p in ref.parameters()) / 1e6,
        "gflops": gflops,
        "fp32_ms": 1e3 * statistics.median(t_ref),
        "bf16_cl_ms": 1e3 * statistics.median(t_fast),
    }
    row["speedup"] = row["fp32_ms"] / row["bf16_cl_ms"]
    if name == "depth":
        with inference("fp32"):
            d_ref = ref.depth(x)
        with inference("bf16"):
            d_fast = fast.depth(xc)
        row["median_rel_depth_diff"] = float(((d_fast - d_ref).abs() / d_ref).median())
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, default=2, help="intra-op threads (default 2)")
    parser.add_argument("--repeats", type=int, default=15, help="timed forwards per variant (default 15)")
    parser.add_argument("--networks", nargs="+", default=["depth", "pose", "objects"])
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    load_before = os.getloadavg()[0]
    peak = PeakProbe()
    paper = ModelConfig.from_yaml(ROOT / "config" / "model_paper.yaml")
    lite = ModelConfig.from_yaml(ROOT / "config" / "model_lite.yaml")
    rows = []
    for label, base, sizes in (("paper", paper, [(640, 192), (320, 96)]), ("lite", lite, [(320, 96)])):
        for size in sizes:
            cfg = ModelConfig.from_dict({**base.to_dict(), "input_size": list(size)})
            for name in args.networks:
                row = {"config": label, **bench_network(cfg, name, size, args.repeats, peak)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    peak32, peak16 = peak.gflops(torch.float32), peak.gflops(torch.bfloat16)
    for row in rows:
        row["fp32_share_of_peak"] = row["gflops"] / (row["fp32_ms"] / 1e3) / peak32
        row["bf16_share_of_peak"] = row["gflops"] / (row["bf16_cl_ms"] / 1e3) / peak16
    load_after = os.getloadavg()[0]

    print(f"\nCPU: {platform.processor() or platform.machine()}, torch {torch.__version__}, threads {args.threads}")
    print(f"matmul peak ({peak.n}^3 torch.mm, median over the run): fp32 {peak32:.0f} GFLOP/s, "
          f"bf16 {peak16:.0f} GFLOP/s; 1-minute load average {load_before:.1f} at start, {load_after:.1f} at end\n")
    print("| config | network | input | params (M) | GFLOPs | fp32 NCHW ms | bf16 CL ms | speed-up "
          "| fp32 % peak | bf16 % peak | depth rel. diff |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        diff = f"{100 * r['median_rel_depth_diff']:.2f}%" if "median_rel_depth_diff" in r else ""
        print(f"| {r['config']} | {r['network']} | {r['size']} | {r['params_M']:.1f} | {r['gflops']:.2f} "
              f"| {r['fp32_ms']:.1f} | {r['bf16_cl_ms']:.1f} | {r['speedup']:.2f}x "
              f"| {100 * r['fp32_share_of_peak']:.0f}% | {100 * r['bf16_share_of_peak']:.0f}% | {diff} |")
    if args.json:
        meta = {"threads": args.threads, "repeats": args.repeats, "load_average": [load_before, load_after]}
        args.json.write_text(json.dumps({**meta, "peak_fp32": peak32, "peak_bf16": peak16, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
