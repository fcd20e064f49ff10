"""ObjectNet's decode post-optimisation, measured: none, rotation only (M3D-RPN), rotation + depth.

Runs a checkpoint's ObjectNet once per frame of held-out drives and decodes the same outputs three ways
(`ObjectNet.decode(rotation_refine=..., depth_refine=...)`), then scores each with the KITTI protocol
(`evaluation.detection`, as `objdepth eval objects`: Car AP|R40 moderate at IoU 0.7 and 0.5) and the
error breakdown of the boxes that match a car in 2D. Score threshold 0.05, as experiments/eval_objects.sh.

    .venv/bin/python experiments/objectnet_refine.py --checkpoint runs/t1/obj640/checkpoints/best.pt \\
        --bags bags/table2/drive_101 bags/table2/drive_102 --json runs/objectnet_refine.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from objdepth_ros.bag.readers import read_frames
from objdepth_ros.evaluation.detection import LOOSE_OVERLAP, Boxes, error_breakdown, evaluate_detection
from objdepth_ros.model.checkpoint import load_checkpoint

VARIANTS = {"none": (False, False), "rotation": (True, False), "rotation + depth": (True, True)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--bags", nargs="+", required=True)
    ap.add_argument("--every", type=int, default=1, help="use every n-th frame")
    ap.add_argument("--score", type=float, default=0.05)
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    models, _ = load_checkpoint(args.checkpoint)
    net = models.objects.eval()
    w_in, h_in = net.input_size
    gt: list[Boxes] = []
    dt: dict[str, list[Boxes]] = {v: [] for v in VARIANTS}
    seconds = {v: 0.0 for v in VARIANTS}
    for bag in args.bags:
        for i, frame in enumerate(tqdm(read_frames(bag), desc=Path(bag).name, unit="frame")):
            if i % args.every:
                continue
            h, w = frame.image.shape[:2]
            img = frame.image if (w, h) == (w_in, h_in) else cv2.resize(frame.image, (w_in, h_in),
                                                                          interpolation=cv2.INTER_AREA)
            x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float() / 255.0
            with torch.no_grad():
                out = net(x)
                for name, (rot, depth) in VARIANTS.items():
                    t0 = time.perf_counter()
                    det = net.decode(out, frame.K, (w, h), score_thresh=args.score, rotation_refine=rot,
                                     depth_refine=depth)[0]
                    seconds[name] += time.perf_counter() - t0
                    dt[name].append(Boxes.from_objects(det.objects))
            gt.append(Boxes.from_objects(frame.objects))
    rows = {}
    for name in VARIANTS:
        strict = evaluate_detection(gt, dt[name], classes=("Car",)).to_json()["classes"]["Car"]
        loose = evaluate_detection(gt, dt[name], classes=("Car",), metrics=("bev", "3d"),
                                   min_overlaps=LOOSE_OVERLAP, compute_aos=False).to_json()["classes"]["Car"]
        row = {m: strict[m]["AP40"]["moderate"] for m in ("bbox", "bev", "3d", "aos")}
        row.update({f"{m}@0.5": loose[m]["AP40"]["moderate"] for m in ("bev", "3d")})
        row["decode ms/frame"] = 1000 * seconds[name] / len(gt)
        row["errors"] = error_breakdown(gt, dt[name], classes=("Car",))
        rows[name] = row
        print(name, {k: round(v, 2) for k, v in row.items() if k != "errors"})
    Path(args.json).write_text(json.dumps({"checkpoint": args.checkpoint, "bags": args.bags, "frames": len(gt),
                                           "every": args.every, "variants": rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
