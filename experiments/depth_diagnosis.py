"""Controlled self-supervised depth runs with a learning curve: why does depth get worse with training?

A minimal Monodepth2 loop built from the project's own parts (DepthNet, PoseNet, `photometric_loss`,
`WindowDataset`), with switches for the candidate causes: PoseNet or ground-truth poses, the rotation and
translation output scales, the depth range, automasking, the learning rate and batch, the resolution.
Every `--eval-every` steps it scores held-out drives (median-scaled and unscaled abs rel at the network
size, no Garg crop, depth in (1e-3, 80) m), the spread of the prediction (std of log depth, the share of
saturated disparities) and PoseNet's translation against the truth, so a collapse shows at once.

    .venv/bin/python experiments/depth_diagnosis.py --train bags/table2/drive_{1,2,3,4} \
        --test bags/table2/drive_101 bags/table2/drive_102 --steps 3000 --out runs/diag/baseline.json

A diagnostic, not a training mode: `objdepth train` is the product's trainer.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.selfsup.losses import PhotometricConfig, photometric_loss
from objdepth_ros.train.augment import AugmentConfig
from objdepth_ros.train.windows import StepSampler, WindowConfig, WindowDataset, collate_windows

ROOT = Path(__file__).resolve().parents[1]


def parse_size(text: str) -> tuple[int, int]:
    w, h = (int(v) for v in text.lower().split("x"))
    return w, h


@torch.no_grad()
def evaluate(models, test: WindowDataset, frames: int) -> dict[str, float]:
    """Depth and pose quality on `frames` evenly spaced test windows (network size, no crop)."""
    models.eval()
    idx = np.linspace(0, len(test) - 1, min(frames, len(test))).round().astype(int)
    abs_rel, abs_rel_ms, log_std, sat, ratio, a1 = [], [], [], [], [], []
    t_ratio, t_cos, r_ratio = [], [], []
    for i in idx:
        item = test[int(i)]
        color = item["color"][None]
        disp = models.depth(color[:, 1])[0]
        depth = models.depth.to_depth(disp)[0, 0].numpy()
        gt = item["depth"].numpy()
        m = np.isfinite(gt) & (gt > 1e-3) & (gt < 80)
        g, p = gt[m], depth[m]
        s = np.median(g) / np.median(p)
        ratio.append(s)
        abs_rel.append(float(np.mean(np.abs(np.clip(p, 1e-3, 80) - g) / g)))
        ps = np.clip(p * s, 1e-3, 80)
        abs_rel_ms.append(float(np.mean(np.abs(ps - g) / g)))
        a1.append(float(np.mean(np.maximum(ps / g, g / ps) < 1.25)))
        log_std.append(float(np.std(np.log(depth))))
        d = disp.numpy()
        sat.append(float(np.mean((d < 1e-3) | (d > 1 - 1e-3))))
        T = models.pose(color[:, 1], color[:, 2]).T[0].numpy()  # t -> t+1: maps t to t+1 coordinates
        T_gt = item["T_gt"][1].numpy()
        t_gt, t_pred = T_gt[:3, 3], T[:3, 3]
        t_ratio.append(np.linalg.norm(t_gt) / max(1e-9, float(np.linalg.norm(t_pred))))
        t_cos.append(float(t_gt @ t_pred / max(1e-12, np.linalg.norm(t_gt) * np.linalg.norm(t_pred))))
        angle = [np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)) for R in (T_gt[:3, :3], T[:3, :3])]
        r_ratio.append(angle[1] / max(1e-9, angle[0]))
    models.train()
    return {
        "abs_rel": float(np.mean(abs_rel)),
        "abs_rel_median_scaled": float(np.mean(abs_rel_ms)),
        "a1_median_scaled": float(np.mean(a1)),
        "scale": float(np.median(ratio)),
        "log_depth_std": float(np.mean(log_std)),
        "saturated": float(np.mean(sat)),
        "translation_ratio": float(np.median(t_ratio)),
        "translation_cos": float(np.median(t_cos)),  # direction of PoseNet's translation against the truth
        "rotation_ratio": float(np.median(r_ratio)),  # PoseNet's rotation angle / the true one
    }


@torch.no_grad()
def depth_strip(models, test: WindowDataset, step: int) -> np.ndarray:
    """Image | predicted depth | true depth (log colour scale, 1-80 m; the prediction median-scaled)."""
    from objdepth_ros.viz.colormaps import colorize_depth

    models.eval()
    item = test[len(test) // 3]
    depth = models.depth.depth(item["color"][None, 1])[0, 0].numpy()
    models.train()
    gt = item["depth"].numpy()
    m = np.isfinite(gt)
    scaled = depth * np.median(gt[m]) / np.median(depth[m])
    image = (item["color"][1].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    row = np.concatenate([image, colorize_depth(scaled), colorize_depth(np.nan_to_num(gt, nan=80.0))], 1)
    cv2.putText(row, f"step {step}", (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", required=True)
    ap.add_argument("--test", nargs="+", required=True)
    ap.add_argument("--out", required=True, help="JSON file of the learning curve")
    ap.add_argument("--model", default=str(ROOT / "config" / "model_lite.yaml"))
    ap.add_argument("--size", default="192x64")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--lr-drop", type=float, default=0.75, help="fraction of the steps after which lr x0.1")
    ap.add_argument("--min-depth", type=float, default=0.1)
    ap.add_argument("--max-depth", type=float, default=100.0)
    ap.add_argument("--rot-scale", type=float, default=0.01, help="PoseNet rotation output scale")
    ap.add_argument("--trans-scale", type=float, default=0.01, help="PoseNet translation output scale")
    ap.add_argument("--forward-init", type=float, default=0.0,
                    help="pose.forward_init: initial forward translation as a fraction of the initial depth")
    ap.add_argument("--pose", choices=("posenet", "gt"), default="posenet",
                    help="gt: warp with the ground-truth camera motion (a diagnostic)")
    ap.add_argument("--no-automask", action="store_true")
    ap.add_argument("--smoothness", type=float, default=1e-3)
    ap.add_argument("--no-augment", action="store_true")
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--eval-frames", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pictures", action="store_true", help="OUT.png: a test frame's depth at every evaluation")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    size = parse_size(args.size)
    base = ModelConfig.from_yaml(args.model).to_dict()
    base.update(input_size=list(size), min_depth=args.min_depth, max_depth=args.max_depth)
    base["pose"].update(translation_scale=args.trans_scale, rotation_scale=args.rot_scale,
                        forward_init=args.forward_init)
    cfg = ModelConfig.from_dict(base)
    models = build_models(cfg)
    wcfg = WindowConfig(size=size)
    aug = AugmentConfig(enabled=not args.no_augment)
    train = WindowDataset.from_bags(args.train, wcfg, aug, args.seed)
    test = WindowDataset.from_bags(args.test, wcfg, AugmentConfig(enabled=False), args.seed)
    params = list(models.depth.parameters()) + list(models.pose.parameters())
    opt = torch.optim.Adam(params, lr=args.lr)
    pcfg = PhotometricConfig(automask=not args.no_automask, smoothness_weight=args.smoothness, use_objects=False)
    sampler = StepSampler(len(train), args.batch, args.steps, args.seed)
    curve, strips = [], []
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    losses = []
    for step, ids in enumerate(sampler, start=1):
        batch = collate_windows([train[i] for i in ids])
        for g in opt.param_groups:
            g["lr"] = args.lr * (0.1 if step > args.lr_drop * args.steps else 1.0)
        aug_t = batch["color_aug"][:, 1]
        disps = models.depth(aug_t)
        if args.pose == "gt":
            T = batch["T_gt"]
        else:
            T_prev = models.pose.target_to_source(aug_t, batch["color_aug"][:, 0], source_is_later=False)
            T_next = models.pose.target_to_source(aug_t, batch["color_aug"][:, 2], source_is_later=True)
            T = torch.stack([T_prev, T_next], 1)
        depths = [models.depth.to_depth(d) for d in disps]
        color = batch["color"]
        loss = photometric_loss(color[:, 1], color[:, [0, 2]], depths, batch["K"], T, config=pcfg).total
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss))
        if step % args.eval_every == 0 or step == args.steps or step == 1:
            row = {"step": step, "loss": float(np.mean(losses)), "seconds": time.time() - t0,
                   **evaluate(models, test, args.eval_frames)}
            losses = []
            curve.append(row)
            print(json.dumps(row), flush=True)
            if args.pictures:
                strips.append(depth_strip(models, test, step))
                cv2.imwrite(str(out.with_suffix(".png")), np.concatenate(strips, 0)[..., ::-1])
                torch.save(models.state_dict(), out.with_suffix(".pt"))
            out.write_text(json.dumps({"args": vars(args), "curve": curve}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
