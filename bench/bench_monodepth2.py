"""Depth + pose latency of Monodepth2's own networks against this project's, side by side in one process.

Monodepth2's networks come from a checkout of nianticlabs/monodepth2 given with `--md2` (imported from
there, not copied: ResNet18 encoder + depth decoder, and the separate ResNet18 pose encoder on two stacked
frames + pose decoder, random weights, as its trainer builds them with `--pose_model_type separate_resnet`);
it needs torchvision, which this project does not. Ours are the paper networks (config/model_paper.yaml)
on PyTorch fp32 and, where installed, exported to ONNX Runtime and OpenVINO (runtime.onnx_export), fp32 and
int8 (runtime.int8's static QDQ files, calibrated on 16 synthetic frames; random weights). Every
variant runs one call in turn, so machine load hits them alike; medians of `--repeats`.

    OMP_WAIT_POLICY=PASSIVE PYTHONPATH=. VENV/bin/python bench/bench_monodepth2.py --md2 ../monodepth2 \\
        --threads 2 --repeats 9 --out docs/bench_monodepth2.json
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from bench_backends import synthetic_int8  # this folder (run as a script)

from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.runtime.backends import OnnxEngine, available, cpu_model
from objdepth_ros.runtime.onnx_export import export_onnx, read_manifest
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

from scratch import scratch_folder

ROOT = Path(__file__).resolve().parents[1]


def monodepth2_calls(md2: Path, size: tuple[int, int]) -> Callable[[], None]:
    """Monodepth2's depth and pose networks on one frame pair (its inference: all decoder scales)."""
    sys.path.insert(0, str(md2))
    import networks  # Monodepth2's package

    encoder = networks.ResnetEncoder(18, False).eval()
    decoder = networks.DepthDecoder(encoder.num_ch_enc, scales=range(4)).eval()
    pose_encoder = networks.ResnetEncoder(18, False, num_input_images=2).eval()
    pose_decoder = networks.PoseDecoder(pose_encoder.num_ch_enc, num_input_features=1,
                                        num_frames_to_predict_for=2).eval()
    x, y = torch.rand(1, 3, size[1], size[0]), torch.rand(1, 3, size[1], size[0])

    def call() -> None:
        with torch.inference_mode():
            decoder(encoder(x))[("disp", 0)].numpy()
            pose_decoder([pose_encoder(torch.cat([y, x], 1))])

    return call


def ours_calls(size: tuple[int, int], threads: int, int8: bool) -> dict[str, Callable[[], None]]:
    """This project's paper DepthNet + PoseNet: PyTorch fp32 and each installed ONNX backend (fp32, int8)."""
    data = ModelConfig.from_yaml(ROOT / "config" / "model_paper.yaml").to_dict()
    data["input_size"] = list(size)
    data.setdefault("objects", {})["input_size"] = list(size)
    torch.manual_seed(0)
    models = build_models(ModelConfig.from_dict(data)).eval()
    x, y = torch.rand(1, 3, size[1], size[0]), torch.rand(1, 3, size[1], size[0])

    def torch_fp32() -> None:
        with torch.inference_mode():
            models.depth.depth(x).numpy()
            models.pose.target_to_source(y, x, source_is_later=False).numpy()

    calls = {"ours, PyTorch fp32": torch_fp32}
    backends = [b for b in ("onnxruntime", "openvino") if available(b)]
    if backends:
        folder = scratch_folder("bench_md2_")
        export_onnx(models, folder)
        manifests = {"fp32": read_manifest(folder)}
        if int8 and available("onnxruntime"):  # the node's int8 files: static QDQ, calibrated on synthetic frames
            cam = {"width": size[0], "height": size[1]}
            drive = list(generate_drive(config_from_dict({"frames": 16, "camera": cam}), 3))
            manifests["int8"] = synthetic_int8(folder, drive, "bench_monodepth2.py")
        xn, yn = x.numpy(), y.numpy()
        for backend in backends:
            for arithmetic, files in manifests.items():
                engine = OnnxEngine(backend, folder, files, threads)
                calls[f"ours, {backend} {arithmetic}"] = (lambda e: lambda: (e.depth_disp(xn), e.pose(yn, xn)))(engine)
    return calls


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--md2", type=Path, required=True, help="a checkout of nianticlabs/monodepth2")
    ap.add_argument("--sizes", nargs="+", default=["640x192", "320x96"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--no-int8", action="store_true", help="leave out the int8 rows (ONNX Runtime's QDQ files)")
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args()
    if not (args.md2 / "networks" / "resnet_encoder.py").is_file():
        ap.error(f"--md2 {args.md2}: no networks/resnet_encoder.py there; give a nianticlabs/monodepth2 checkout")
    torch.set_num_threads(args.threads)
    rows = []
    for text in args.sizes:
        size = tuple(int(v) for v in text.lower().split("x"))
        variants = {"Monodepth2, PyTorch fp32": monodepth2_calls(args.md2, size),
                    **ours_calls(size, args.threads, not args.no_int8)}
        times: dict[str, list[float]] = {name: [] for name in variants}
        for call in variants.values():  # warm-up
            call()
        for _ in range(args.repeats):
            for name, call in variants.items():
                t = time.perf_counter()
                call()
                times[name].append((time.perf_counter() - t) * 1e3)
        reference = statistics.median(times["Monodepth2, PyTorch fp32"])
        for name, ms in times.items():
            row = {"input": text, "variant": name, "depth+pose_ms": statistics.median(ms),
                   "speedup_vs_monodepth2": reference / statistics.median(ms)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    meta = {"cpu": cpu_model(), "capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__,
            "threads": args.threads, "repeats": args.repeats, "load_average": os.getloadavg()}
    print(json.dumps(meta))
    if args.out:
        tmp = args.out.with_suffix(".tmp")
        tmp.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
        tmp.replace(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
