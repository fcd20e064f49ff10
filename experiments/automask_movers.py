"""How often does automasking hide the moving cars from the photometric loss?

Monodepth2's automask drops a pixel when an unwarped source explains it better than every reprojection.
That is meant for objects that move with the camera. With the object-aware warp those objects have a warp
of their own, yet the mask still competes with it, and a car that keeps its place in the image (same
speed as the ego car) is explained by the identity almost perfectly: its pixels may never be trained.

For every `--every`-th window of the given drives (clean frames at the network size) this computes, per
pixel, the identity errors and the object-aware reprojection errors of both sources, with the exact
geometry (ground-truth depth, camera motion and object poses: the best any model could do) and, with
`--checkpoint`, with that model's depth and PoseNet (objects still exact). It reports the fraction of
pixels where the identity wins, for moving-object pixels, static-object pixels and the background.

    .venv/bin/python experiments/automask_movers.py --bags bags/table2/drive_101 bags/table2/drive_102 \
        --checkpoint runs/table2_det_init3000/full/checkpoints/last.pt --json runs/automask_movers.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from objdepth_ros.evaluation.depth import motion_masks
from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.selfsup.losses import PhotometricConfig, photometric_error
from objdepth_ros.selfsup.warp import synthesize_view
from objdepth_ros.train.augment import AugmentConfig
from objdepth_ros.train.objects import FrameObjects, build_object_inputs
from objdepth_ros.train.windows import WindowConfig, WindowDataset, collate_windows


def identity_share(batch: dict, depth: torch.Tensor, T: torch.Tensor) -> dict[str, tuple[int, int]]:
    """(pixels where the identity wins, pixels) per region for one batch; objects are exact (GT boxes)."""
    color, K = batch["color"], batch["K"]
    frames = [[FrameObjects.from_boxes([b for b in boxes if b.class_name == "Car"]) for boxes in win]
              for win in batch["boxes"]]
    objs = build_object_inputs(frames, batch["instances"], max_objects=64)
    target = color[:, 1]
    alpha = PhotometricConfig().ssim_weight
    errors, identity = [], []
    for j, f in enumerate((0, 2)):
        view = synthesize_view(color[:, f], depth, K, T[:, j], objs.L_t, objs.L_s[:, j], objs.valid[:, j],
                               objs.slot_map)
        pe = photometric_error(view.image, target, alpha)
        errors.append(torch.where(view.valid, pe, torch.full_like(pe, float("inf"))))  # outside: never wins
        identity.append(photometric_error(color[:, f], target, alpha))
    wins = torch.cat(identity, 1).min(1).values < torch.cat(errors, 1).min(1).values  # (B, H, W)
    inst = batch["instances"][:, 1]
    masks = [motion_masks(inst[b].numpy(), boxes[1]) for b, boxes in enumerate(batch["boxes"])]
    moving = torch.as_tensor(np.stack([m for m, _ in masks]))
    static = torch.as_tensor(np.stack([s for _, s in masks]))  # the background (id 0) and the parked cars
    has_gt = batch["depth"] > 0
    regions = {"moving objects": moving & has_gt, "static objects": static & (inst > 0) & has_gt,
               "background": (inst == 0) & has_gt}
    return {k: (int((wins & m).sum()), int(m.sum())) for k, m in regions.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bags", nargs="+", required=True)
    ap.add_argument("--checkpoint", help="a depth checkpoint: also measure with its depth and PoseNet")
    ap.add_argument("--size", default="192x64")
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    w, h = (int(v) for v in args.size.split("x"))
    ds = WindowDataset.from_bags(args.bags, WindowConfig(size=(w, h)), AugmentConfig(enabled=False), 0)
    models = None
    if args.checkpoint:
        models, _ = load_checkpoint(args.checkpoint)
        models.eval()
    totals: dict[str, dict[str, list[int]]] = {}
    ids = list(range(0, len(ds), args.every))
    for start in range(0, len(ids), 8):
        batch = collate_windows([ds[i] for i in ids[start:start + 8]])
        gt_depth = torch.where(batch["depth"] > 0, batch["depth"], torch.full_like(batch["depth"], 1e3))[:, None]
        runs = {"exact geometry": (gt_depth, batch["T_gt"])}
        if models is not None:
            with torch.no_grad():
                x = batch["color"]
                disp = models.depth(x[:, 1])[0]
                depth = models.depth.to_depth(disp)
                T = torch.stack([models.pose.target_to_source(x[:, 1], x[:, 0], source_is_later=False),
                                 models.pose.target_to_source(x[:, 1], x[:, 2], source_is_later=True)], 1)
            runs["model depth and pose"] = (depth, T)
        for name, (depth, T) in runs.items():
            for region, (won, n) in identity_share(batch, depth, T).items():
                acc = totals.setdefault(name, {}).setdefault(region, [0, 0])
                acc[0] += won
                acc[1] += n
    result = {name: {region: {"identity_wins": won / max(1, n), "pixels": n} for region, (won, n) in r.items()}
              for name, r in totals.items()}
    print(json.dumps(result, indent=1))
    with open(args.json, "w") as fh:
        json.dump({"args": vars(args), "windows": len(ids), "result": result}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
