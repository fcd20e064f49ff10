"""Does ObjectNet learn? Supervised training of the lite ObjectNet on synthetic drives, tested on other drives.

Renders training drives (seeds 0..N-1, every 5th frame: many short drives rather than few long ones,
so that consecutive near-identical frames do not dominate) and held-out test drives (seeds 1000..),
fits the anchors' 3D priors and target statistics on the training labels, trains with the M3D-RPN loss
(AdamW, cosine learning rate, horizontal mirroring with mirrored labels) for a time budget, then decodes
the test frames and reports 2D and BEV recall / precision at IoU 0.5. One intra-op thread by default:
on a machine shared with other jobs, two OpenMP threads wait on each other at every operator.

Labels follow KITTI "moderate" (`evaluation.detection.objects_meet_difficulty`, the definition the
evaluation and pretraining share): a car counts when its 2D box is more than 25 px high at KITTI's 375-px
image height (scaled to the rendered height), occlusion <= 1 and truncation <= 0.3. Other cars are
ignore regions: in training (neither foreground nor background) and in testing (a detection on one,
2D IoU >= 0.5, is neither a true nor a false positive). Matching is greedy, best score first, one
detection per car.

    .venv/bin/python experiments/objectnet_synth.py --minutes 8 --json runs/bench_objectnet/result.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from objdepth_ros.evaluation.detection import objects_meet_difficulty
from objdepth_ros.geometry.iou import iou_2d, iou_bev
from objdepth_ros.model.anchors import LabelTargets, label_targets
from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.model.objects_loss import objects_loss
from objdepth_ros.records import ObjectBox
from objdepth_ros.synth.world import SynthWorld, config_from_dict

ROOT = Path(__file__).resolve().parents[1]


def moderate(objects: list[ObjectBox], image_height: int) -> list[ObjectBox]:
    """Moderate cars kept as labels; every other object becomes an ignore region ('DontCare')."""
    ok = objects_meet_difficulty(objects, "moderate", image_height)
    return [o if o.class_name == "Car" and keep else dataclasses.replace(o, class_name="DontCare")
            for o, keep in zip(objects, ok, strict=True)]


def render(seeds: list[int], frames: int, step: int, size: tuple[int, int], input_size: tuple[int, int], cache: Path):
    """Every `step`-th of `frames` frames of each drive, resized to the network input:
    (images uint8 (N, h, w, 3), labels [(objects, K, image size)])."""
    key = f"{seeds[0]}-{seeds[-1]}x{len(seeds)}_{frames}s{step}_{size[0]}x{size[1]}_{input_size[0]}x{input_size[1]}"
    path = cache / f"drives_{key}.pt"
    if path.is_file():
        data = torch.load(path, weights_only=False)
        return data["images"], data["labels"]
    cfg = config_from_dict({"frames": frames, "camera": {"width": size[0], "height": size[1]}})
    images, labels = [], []
    with tqdm(total=len(seeds) * len(range(0, frames, step)), desc=f"render {len(seeds)} drives") as bar:
        for seed in seeds:
            world = SynthWorld(cfg, seed)
            for k in range(0, frames, step):
                f = world.render(k)
                images.append(cv2.resize(f.image, input_size, interpolation=cv2.INTER_AREA))
                labels.append((moderate(f.objects or [], size[1]), f.K, f.size))
                bar.update()
    cache.mkdir(parents=True, exist_ok=True)
    torch.save({"images": np.stack(images), "labels": labels}, path)
    return np.stack(images), labels


def flip(images: torch.Tensor, labels: LabelTargets, width: int) -> tuple[torch.Tensor, LabelTargets]:
    """Mirror images and labels about the vertical centre line of the network input (pixel u -> width-1-u):
    x -> -x in 3D, so rotation_y -> pi - rotation_y and alpha -> pi - alpha."""
    b = labels.boxes.clone()
    b[:, 0], b[:, 2] = width - 1 - labels.boxes[:, 2], width - 1 - labels.boxes[:, 0]
    v = labels.values.clone()
    v[:, 0] = width - 1 - v[:, 0]
    v[:, 6] = torch.remainder(math.pi - v[:, 6] + math.pi, 2 * math.pi) - math.pi
    return images.flip(-1), LabelTargets(b, labels.classes, v)


def to_tensor(images: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0


def greedy_match(iou: np.ndarray, valid: np.ndarray, ignored: np.ndarray, thresh: float) -> tuple[int, int]:
    """(true, false positives) of detections (rows, best first) against labels (columns, `valid` ones
    countable); an unmatched detection flagged in `ignored` (it covers an ignore region) is neither."""
    used = np.zeros(iou.shape[1], dtype=bool)
    tp = fp = 0
    for i, row in enumerate(iou):
        cand = np.where(~used & valid & (row >= thresh))[0]
        if cand.size:
            used[cand[np.argmax(row[cand])]] = True
            tp += 1
        elif not ignored[i]:
            fp += 1
    return tp, fp


def bev(boxes: list[ObjectBox]) -> np.ndarray:
    return np.array([[b.center[0], b.center[2], b.size[0], b.size[2], b.rotation_y] for b in boxes]).reshape(-1, 5)


def evaluate(net, images, labels, thresholds, batch: int = 8) -> list[dict]:
    """2D and BEV recall / precision at IoU 0.5 for each score threshold."""
    net.eval()
    counts = {t: np.zeros(4, dtype=int) for t in thresholds}  # tp2d, fp2d, tpbev, fpbev
    n_gt = 0
    with torch.no_grad():
        for start in range(0, len(images), batch):
            chunk = labels[start : start + batch]
            K = np.stack([k for _, k, _ in chunk])
            out = net(to_tensor(images[start : start + batch]))
            dets = net.decode(out, K, chunk[0][2], score_thresh=min(thresholds))
            for d, (objects, _, _) in zip(dets, chunk):
                valid = np.array([o.class_name == "Car" for o in objects], dtype=bool)
                n_gt += int(valid.sum())
                gt2d, gtbev = np.stack([o.box2d for o in objects]).reshape(-1, 4), bev(objects)
                for t in thresholds:
                    det = [o for o in d.objects if o.score >= t]
                    if not det:
                        continue
                    m2d = iou_2d(np.stack([o.box2d for o in det]), gt2d)
                    ignored = (m2d[:, ~valid] >= 0.5).any(1)
                    tp2, fp2 = greedy_match(m2d, valid, ignored, 0.5)
                    tpb, fpb = greedy_match(iou_bev(bev(det), gtbev), valid, ignored, 0.5)
                    counts[t] += [tp2, fp2, tpb, fpb]
    rows = []
    for t in thresholds:
        tp2, fp2, tpb, fpb = (int(v) for v in counts[t])
        rows.append({
            "score_thresh": t,
            "cars": n_gt,
            "recall_2d": tp2 / max(1, n_gt),
            "precision_2d": tp2 / max(1, tp2 + fp2),
            "recall_bev": tpb / max(1, n_gt),
            "precision_bev": tpb / max(1, tpb + fpb),
        })
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", type=Path, default=ROOT / "config" / "model_lite.yaml")
    p.add_argument("--train-drives", type=int, default=30, help="training drives: seeds 0 .. N-1")
    p.add_argument("--test-drives", type=int, default=4, help="test drives: seeds 1000 .. 1000+N-1")
    p.add_argument("--frames", type=int, default=120, help="frames per drive")
    p.add_argument("--train-step", type=int, default=5, help="use every n-th frame of a training drive")
    p.add_argument("--test-step", type=int, default=2, help="use every n-th frame of a test drive")
    p.add_argument("--flip", type=float, default=0.5, help="probability of mirroring a training image")
    p.add_argument("--render-size", type=int, nargs=2, default=[640, 192], metavar=("W", "H"))
    p.add_argument("--minutes", type=float, default=8.0, help="training time budget")
    p.add_argument("--steps", type=int, help="train this many steps instead of a time budget (loaded machines)")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.5, 0.75])
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "bench_objectnet", help="cache and checkpoint")
    p.add_argument("--json", type=Path, help="write the results here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)

    config = ModelConfig.from_yaml(args.config)
    models = build_models(config)
    net = models.objects
    size = tuple(args.render_size)
    train_seeds = list(range(args.train_drives))
    test_seeds = list(range(1000, 1000 + args.test_drives))
    tr_img, tr_lab = render(train_seeds, args.frames, args.train_step, size, net.input_size, args.work)
    te_img, te_lab = render(test_seeds, args.frames, args.test_step, size, net.input_size, args.work)
    fit = net.anchors.fit_anchors(tr_lab)
    targets = [label_targets(o, K, s, net.input_size, net.classes) for o, K, s in tr_lab]
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)

    budget = args.minutes * 60
    start = time.perf_counter()
    step, history = 0, []
    bar = tqdm(total=args.steps or int(budget), desc="train", unit="step" if args.steps else "s")
    while True:
        elapsed = time.perf_counter() - start
        frac = step / args.steps if args.steps else elapsed / budget
        if frac >= 1:
            break
        for g in opt.param_groups:
            g["lr"] = args.lr * 0.5 * (1 + math.cos(math.pi * frac))
        idx = rng.choice(len(tr_img), args.batch, replace=False)
        net.train()
        x, labels = to_tensor(tr_img[idx]), [targets[i] for i in idx]
        flips = rng.random(len(idx)) < args.flip
        for j in np.where(flips)[0]:
            xj, labels[j] = flip(x[j], labels[j], net.input_size[0])
            x[j] = xj
        loss, parts = objects_loss(net, net(x), labels)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        history.append(float(loss))
        bar.update(1 if args.steps else int(time.perf_counter() - start) - bar.n)
        bar.set_postfix(step=step, loss=f"{np.mean(history[-20:]):.3f}", cls=f"{parts['cls']:.3f}")
    bar.close()
    train_s = time.perf_counter() - start
    rows = evaluate(net, te_img, te_lab, args.thresholds)
    args.work.mkdir(parents=True, exist_ok=True)
    ckpt = save_checkpoint(args.work / "objectnet_lite.pt", models, extra={"bench": "objectnet_synth", "steps": step})
    result = {
        "config": str(args.config.relative_to(ROOT) if args.config.is_relative_to(ROOT) else args.config),
        "input_size": list(net.input_size),
        "train_drives": train_seeds[-1] + 1,
        "test_seeds": [test_seeds[0], test_seeds[-1]],
        "train_frames": len(tr_img),
        "test_frames": len(te_img),
        "train_cars": int(sum(sum(o.class_name == "Car" for o in objs) for objs, _, _ in tr_lab)),
        "foreground_anchors": fit["foreground_anchors"],
        "steps": step,
        "batch": args.batch,
        "train_seconds": round(train_s, 1),
        "loss_first20": float(np.mean(history[:20])),
        "loss_last20": float(np.mean(history[-20:])),
        "results": rows,
        "checkpoint": str(ckpt),
    }
    print(json.dumps(result, indent=1))
    print("\n| score >= | cars | 2D recall | 2D precision | BEV recall | BEV precision |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['score_thresh']} | {r['cars']} | {r['recall_2d']:.3f} | {r['precision_2d']:.3f} "
              f"| {r['recall_bev']:.3f} | {r['precision_bev']:.3f} |")
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
