"""Benchmark: one full photometric loss evaluation (target + 2 sources, 4 scales, N objects), forward and
forward+backward, object-aware against the camera-only (Monodepth2) warp, measured side by side.

The share of time spent in the object warps is 1 - t(camera-only) / t(object-aware), from variants run
interleaved in one process so that machine load affects both alike. Also times the static test and the
scale loss. Run by hand:

    .venv/bin/python bench/bench_selfsup.py --height 192 --width 640 --objects 10 --repeats 10
"""

from __future__ import annotations

import argparse
import statistics

import torch

from objdepth_ros.geometry.cuboid import object_pose
from objdepth_ros.geometry.se3 import transform_from_parameters
from objdepth_ros.selfsup.losses import PhotometricConfig, photometric_loss
from objdepth_ros.selfsup.motion import scale_loss, static_test

from timing import interleaved


def make_inputs(height: int, width: int, objects: int, device: str, seed: int = 0) -> dict:
    """A KITTI-like loss input: random texture, depth per scale, 2 sources, objects with box masks."""
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(1, 3, height, width, generator=g)
    sources = torch.rand(1, 2, 3, height, width, generator=g)
    depths = [5 + 20 * torch.rand(1, 1, height >> s, width >> s, generator=g) for s in range(4)]
    K = torch.tensor([[[0.58 * width, 0, 0.5 * width], [0, 1.92 * height, 0.5 * height], [0, 0, 1]]])
    slot = torch.zeros(1, height, width, dtype=torch.long)
    for i in range(objects):  # boxes of ~ (W/12) x (H/6) pixels spread over the lower half
        u0 = int((i + 0.5) * width / (objects + 1))
        v0 = height // 2 + (i % 3) * height // 10
        slot[0, v0 : v0 + height // 6, u0 : u0 + width // 12] = i + 1
    centre_t = torch.randn(1, objects, 3, generator=g) + torch.tensor([0.0, 1.0, 15.0])
    centre_s = centre_t + 0.5 * torch.randn(1, 2, objects, 3, generator=g)
    x = dict(target=target, sources=sources, depths=depths, K=K, slot=slot,
             axisangle=0.01 * torch.randn(1, 2, 3, generator=g), translation=torch.randn(1, 2, 3, generator=g),
             centre_t=centre_t, ry_t=torch.randn(1, objects, generator=g), centre_s=centre_s,
             ry_s=torch.randn(1, 2, objects, generator=g))
    return {k: [d.to(device) for d in v] if isinstance(v, list) else v.to(device) for k, v in x.items()}


def loss_once(x: dict, use_objects: bool, backward: bool) -> None:
    depths = [d.detach().requires_grad_(backward) for d in x["depths"]]
    leaves = [x[k].detach().requires_grad_(backward) for k in ("axisangle", "translation", "centre_t", "ry_t",
                                                                 "centre_s", "ry_s")]
    aa, tr, c_t, r_t, c_s, r_s = leaves
    T = transform_from_parameters(aa, tr)
    L_t, L_s = object_pose(c_t, r_t), object_pose(c_s, r_s)
    valid = torch.ones(L_s.shape[:3], dtype=torch.bool, device=T.device)
    out = photometric_loss(x["target"], x["sources"], depths, x["K"], T, L_t, L_s, valid, x["slot"],
                           PhotometricConfig(use_objects=use_objects))
    if backward:
        out.total.backward()


def static_and_scale_once(x: dict) -> None:
    T = transform_from_parameters(x["axisangle"], x["translation"])
    L_t, L_s = object_pose(x["centre_t"], x["ry_t"]), object_pose(x["centre_s"], x["ry_s"])
    valid = torch.ones(L_t.shape[:2], dtype=torch.bool, device=T.device)
    res = static_test(x["target"], x["sources"][:, 0], x["depths"][0], x["K"], T[:, 0], L_t, L_s[:, 0], valid,
                      x["slot"])
    scale_loss(T[:, 0], L_t, L_s[:, 0], res.static)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--height", type=int, default=192)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--objects", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    x = make_inputs(args.height, args.width, args.objects, args.device)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    variants = {
        "camera-only forward": lambda: loss_once(x, False, False),
        "object-aware forward": lambda: loss_once(x, True, False),
        "camera-only forward+backward": lambda: loss_once(x, False, True),
        "object-aware forward+backward": lambda: loss_once(x, True, True),
        "static test + scale loss (1 source)": lambda: static_and_scale_once(x),
    }
    # warm-up round, then interleaved: every repeat runs every variant once
    timings = interleaved({k: (lambda _i, fn=fn: fn()) for k, fn in variants.items()}, args.repeats, warmup=1,
                          sync=sync)
    times = timings.wall
    print(f"{args.width}x{args.height}, 1 target + 2 sources, 4 scales, {args.objects} objects, "
          f"{args.threads} threads, {args.device}, {args.repeats} repeats (median, min) in ms:")
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, v in times.items():
        print(f"  {name:38s} {1e3 * med[name]:8.1f}  {1e3 * min(v):8.1f}")
    for kind in ("forward", "forward+backward"):
        share = 1 - med[f"camera-only {kind}"] / med[f"object-aware {kind}"]
        print(f"  share of the object warps in the {kind}: {100 * share:.1f} %")


if __name__ == "__main__":
    main()
