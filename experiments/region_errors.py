"""Where a depth model is wrong: abs rel by region (background, parked and moving cars, near and far).

`objdepth eval depth` reports the moving-object pixels as one number. This splits every car's pixels by
whether it moves and by its distance (under / over 20 m), and gives for each region the mean abs rel, the
median of pred / gt (above 1: too far) and the share of pixels more than 25 % too far. Median scaling
per frame, as the Table II columns; every other window of the drives, at the network size, no crop,
depth in (1e-3, 80) m.

    .venv/bin/python experiments/region_errors.py --bags bags/table2/drive_101 bags/table2/drive_102 \
        --checkpoints runs/table2_det_init3000/full/checkpoints/last.pt \
        runs/table2_det_init3000/baseline/checkpoints/last.pt
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.train.augment import AugmentConfig
from objdepth_ros.train.windows import WindowConfig, WindowDataset, collate_windows


def region_errors(models, ds: WindowDataset, every: int = 2) -> dict[str, dict[str, float]]:
    """Per region: pixels, mean abs rel, median pred/gt, share > 25 % too far (median-scaled per frame)."""
    parts: dict[str, list[np.ndarray]] = {}
    ids = list(range(0, len(ds), every))
    for start in range(0, len(ids), 8):
        batch = collate_windows([ds[i] for i in ids[start:start + 8]])
        with torch.no_grad():
            pred = models.depth.to_depth(models.depth(batch["color"][:, 1])[0])[:, 0]
        gt, inst = batch["depth"], batch["instances"][:, 1]
        for b, boxes in enumerate(batch["boxes"]):
            ok = (gt[b] > 1e-3) & (gt[b] < 80)
            scaled = (pred[b] * torch.median(gt[b][ok]) / torch.median(pred[b][ok])).clamp(1e-3, 80)
            regions = {"background": inst[b] == 0}
            for box in boxes[1]:
                name = f"{'moving' if box.moving else 'parked'} cars {'< 20' if box.center[2] < 20 else '>= 20'} m"
                regions[name] = regions.get(name, torch.zeros_like(ok)) | (inst[b] == box.track_id)
            for name, mask in regions.items():
                m = mask & ok
                if m.any():
                    parts.setdefault(name, []).append(torch.log(scaled[m] / gt[b][m]).numpy())
    out = {}
    for name in sorted(parts):
        log_ratio = np.concatenate(parts[name])
        out[name] = {"pixels": int(log_ratio.size), "abs_rel": float(np.abs(np.expm1(log_ratio)).mean()),
                     "median_pred_over_gt": float(np.exp(np.median(log_ratio))),
                     "share_25pc_too_far": float((log_ratio > np.log(1.25)).mean())}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bags", nargs="+", required=True)
    ap.add_argument("--checkpoints", nargs="+", required=True)
    ap.add_argument("--size", default="192x64")
    ap.add_argument("--json", help="write the results here too")
    args = ap.parse_args()
    torch.set_num_threads(1)
    w, h = (int(v) for v in args.size.split("x"))
    ds = WindowDataset.from_bags(args.bags, WindowConfig(size=(w, h)), AugmentConfig(enabled=False), 0)
    results = {}
    for ckpt in args.checkpoints:
        models, _ = load_checkpoint(ckpt)
        models.eval()
        results[ckpt] = region_errors(models, ds)
        print(ckpt)
        for name, r in results[ckpt].items():
            print(f"  {name:20s} {r['pixels']:8d} px  abs rel {r['abs_rel']:.3f}  median pred/gt "
                  f"{r['median_pred_over_gt']:.3f}  > 25 % too far {r['share_25pc_too_far']:.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
