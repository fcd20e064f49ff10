"""Online fine-tuning on an ONNX backend: how long a weight swap (background re-export + load) takes, and the
frame latency while it runs, against the frames before it (no frame waits for the swap; they share the CPU).

Frames run back to back through `Perception.process` on onnxruntime; after `--before` frames new weights
(the same networks, perturbed) go in with `load_weights`, as the adapter's swap does; frames continue until
the re-exported engine is in use, then `--after` more.

    PYTHONPATH=. OMP_NUM_THREADS=1 nice -n 10 .venv/bin/python bench/bench_swap.py --model lite --threads 1
"""

from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
from pathlib import Path

import torch

from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.runtime.backends import cpu_model
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", choices=("paper", "lite"), default="lite")
    parser.add_argument("--size", default="320x96", help="input WxH (default 320x96)")
    parser.add_argument("--backend", default="onnxruntime", choices=("onnxruntime", "openvino"))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--before", type=int, default=8)
    parser.add_argument("--after", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    w, h = (int(v) for v in args.size.split("x"))
    config = ModelConfig.from_yaml(ROOT / "config" / f"model_{args.model}.yaml")
    config = ModelConfig.from_dict({**config.to_dict(), "input_size": [w, h]})
    drive = list(generate_drive(config_from_dict({"frames": 8, "camera": {"width": w, "height": h}}), 3))
    torch.manual_seed(0)
    models = build_models(config).eval()
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    with tempfile.TemporaryDirectory() as cache:
        import os

        os.environ["XDG_CACHE_HOME"] = cache
        p = Perception(copy.deepcopy(models), PerceptionConfig(backend=args.backend, precision="fp32",
                                                               score_threshold=0.5))
        new = copy.deepcopy(models)
        with torch.no_grad():
            new.depth.decoder.disp[0].conv.bias += 0.1
        state = {"depth": new.depth.state_dict(), "pose": new.pose.state_dict()}
        before, during, after = [], [], []
        i = 0

        def frame() -> float:
            nonlocal i
            f = drive[i % len(drive)]
            t = time.perf_counter()
            p.process(f.stamp_ns + (i // len(drive)) * len(drive) * 10**8, f.image, f.K, f.frame_id)
            i += 1
            return (time.perf_counter() - t) * 1e3

        frame()  # warm-up
        before = [frame() for _ in range(args.before)]
        t0 = time.perf_counter()
        p.load_weights(state)
        call_ms = (time.perf_counter() - t0) * 1e3
        while p.swaps == 0:
            during.append(frame())
        after = [frame() for _ in range(args.after)]
    print(f"CPU {cpu_model()} ({torch.backends.cpu.get_cpu_capability()}), {args.model} {w}x{h}, {args.backend}, "
          f"threads {args.threads}: load_weights returned in {call_ms:.0f} ms; the background re-export + load took "
          f"{p.last_swap_s:.1f} s, during which {len(during)} frames ran at median {statistics.median(during):.0f} ms "
          f"(max {max(during):.0f}) against {statistics.median(before):.0f} ms before and "
          f"{statistics.median(after):.0f} ms after")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
