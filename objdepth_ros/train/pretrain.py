"""`objdepth train-objects`: supervised ObjectNet pretraining on the bags' ground-truth boxes (M3D-RPN).

The paper pretrains ObjectNet on KITTI object before the self-supervised stages; here the labels are the
bags' `/gt/objects`. Before the first step the anchors' 3D priors and the target statistics are fitted
to the training labels (`Anchors.fit_anchors`). Optimiser as M3D-RPN: SGD, momentum 0.9, weight decay
5e-4, lr 0.004 with polynomial decay (power 0.9), or AdamW (`pretrain.optimizer`) for short CPU budgets
from scratch; mirror augmentation p 0.5. The run folder is the same
as `objdepth train`'s; its last.pt (all three networks, ObjectNet trained) is what
`objdepth train --objects-checkpoint` takes.

Labels that fail KITTI's `pretrain.ignore` difficulty (default "hard": 2D box at most 25 px high at KITTI's
375-px image height, scaled to the training images, occlusion above 2 or truncation above 0.5; the
definition is `evaluation.detection.meets_difficulty`, the one the evaluation uses) are ignore regions, as
in M3D-RPN: anchors on them are neither foreground nor background.

Validation (with --val) logs the loss, the 2D recall and precision at IoU 0.5, and BEV AP|R40 moderate at
the loose IoU (0.5 for cars) of the decoded detections; that AP decides best.pt (the validation loss when
the validation frames hold no moderate ground truth).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional

from ..evaluation.detection import (
    KITTI_IMAGE_HEIGHT,
    LOOSE_OVERLAP,
    Boxes,
    evaluate_detection,
    objects_meet_difficulty,
)
from ..geometry.iou import iou_2d
from ..model.anchors import IgnoreRule, Sample, label_targets
from ..model.objects_loss import objects_loss
from ..model.precision import autocast
from ..records import ObjectBox
from . import distributed as dist_utils
from .config import TrainConfig
from .frame_cache import load_bag_store
from .loop import TrainingLoop
from .windows import FrameDataset

VAL_AP_KEY = "val/ap_bev_r40_moderate"  # the validation score that decides best.pt (percent)


def ignore_rule(difficulty: str) -> IgnoreRule | None:
    """The `pretrain.ignore` rule: objects failing a KITTI difficulty (at their image's height) are ignore
    regions; None for "none"."""
    if difficulty == "none":
        return None

    def rule(objects: list[ObjectBox], image_size: tuple[int, int]) -> np.ndarray:
        return ~objects_meet_difficulty(objects, difficulty, image_size[1])

    return rule


def check_classes(classes: list[str], samples: list[Sample]) -> None:
    """Raise a one-line ValueError when a configured class never occurs in the training labels."""
    found = sorted({o.class_name for objects, _, _ in samples for o in objects})
    missing = [c for c in classes if c not in found]
    if missing:
        raise ValueError(
            f"model objects.classes lists {', '.join(missing)}, which the training bags never contain "
            f"(classes found: {', '.join(found) or 'none'}); remove it from objects.classes or add bags with it"
        )


def validation_ap(gt: list[Boxes], dt: list[Boxes], classes: list[str], image_height: int) -> float | None:
    """Mean over classes of BEV AP|R40 moderate at the loose overlaps (0.5 for cars), the minimum box
    heights scaled from KITTI's 375 px to `image_height`; None when no class has moderate ground truth."""
    overlaps = {c: LOOSE_OVERLAP.get(c, 0.5) for c in classes}
    res = evaluate_detection(gt, dt, classes=classes, metrics=("bev",), min_overlaps=overlaps, compute_aos=False,
                             min_height_scale=image_height / KITTI_IMAGE_HEIGHT)
    aps = [res.ap(c, "bev", "moderate") for c in classes]
    aps = [a for a in aps if a is not None]
    return float(np.mean(aps)) if aps else None


def collate_frames(items: list[dict]) -> dict:
    return {
        "index": torch.as_tensor([it["index"] for it in items]),
        "flipped": torch.as_tensor([it["flipped"] for it in items]),
        "image": torch.stack([it["image"] for it in items]),
        "K": torch.stack([it["K"] for it in items]),
        "boxes": [it["boxes"] for it in items],
    }


class ObjectPretrainer(TrainingLoop):
    """Supervised ObjectNet training (see the module docstring)."""

    name = "train-objects"

    def __init__(
        self,
        config: TrainConfig,
        bags: list[str],
        out: str | Path,
        val_bags: list[str] | None = None,
        resume: bool = False,
        steps: int | None = None,
        device: str = "auto",
        show_progress: bool = True,
    ):
        super().__init__(config, out, resume, device, show_progress)
        size = tuple(self.model_cfg.objects_input_size)  # decoded at ObjectNet's size, as `objdepth train` gives them
        p = config.pretrain

        def stores(paths: list[str]) -> list:
            return [load_bag_store(b, size, config.data.cache_dir, config.data.max_memory_mb) for b in paths]

        self.dataset = FrameDataset(stores(bags), p.flip_p, config.run.seed,
                                    config.augment if p.appearance else None, p.crop_width)
        if val_bags:
            self.val = FrameDataset(stores(val_bags), 0.0, config.run.seed)
        self.collate = collate_frames
        self.batch_size = p.batch_size
        self.total_steps = p.steps if steps is None else int(steps)
        if self.total_steps < 1:
            raise ValueError(f"--steps must be >= 1, got {self.total_steps}")
        self.models = self.build_networks()
        self.net = self.models.objects
        self.ignore = ignore_rule(p.ignore)
        samples = self.dataset.samples()
        check_classes(self.net.classes, samples)
        if not resume:  # on resume the fitted anchors come back with the weights
            self.net.anchors.fit_anchors(samples, self.ignore)
        if p.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(self.net.parameters(), lr=p.lr, momentum=p.momentum,
                                             weight_decay=p.weight_decay)
        else:
            self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=p.lr, weight_decay=p.weight_decay)
        self.wrapped = None
        self.precision = self.choose_precision(config.run.precision)

    def before_step(self) -> None:
        if self.wrapped is None:
            self.wrapped = dist_utils.wrap(self.net, self.dist)

    def restore_extra(self, state: dict[str, Any]) -> None:
        """Nothing stage-dependent: the anchors come back with the ObjectNet weights."""
        return None

    def lr_at(self, step: int) -> float:
        return self.cfg.pretrain.lr * (1 - step / self.total_steps) ** 0.9

    def _inputs(self, images: torch.Tensor) -> torch.Tensor:
        """Images at ObjectNet's input size; crops (`pretrain.crop_width`) are at its pixel scale already."""
        w, h = self.net.input_size
        if images.shape[-1] == self.cfg.pretrain.crop_width:
            return images
        if tuple(images.shape[-2:]) != (h, w):
            images = functional.interpolate(images, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        return images

    def _labels(self, batch: dict):
        W, H = batch["image"].shape[-1], batch["image"].shape[-2]
        size = (W, H) if self.cfg.pretrain.crop_width == W else self.net.input_size  # the pixels the net sees
        return [
            label_targets(boxes, K.double().cpu().numpy(), (W, H), size, self.net.classes, self.ignore)
            for boxes, K in zip(batch["boxes"], batch["K"])
        ]

    def train_step(self, batch: dict) -> dict[str, float]:
        lr = self.lr_at(self.step)
        for g in self.optimizer.param_groups:
            g["lr"] = lr
        self.net.train()
        with autocast(self.precision, self.device):
            out = self.wrapped(self._inputs(batch["image"]))
        loss, parts = objects_loss(self.net, out, self._labels(batch))
        if not torch.isfinite(loss):
            raise FloatingPointError(f"ObjectNet loss is {float(loss)} at step {self.step}; lower pretrain.lr")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        logs = {f"loss/{k}": v for k, v in parts.items() if k != "foreground"}
        logs.update({"loss/total": float(loss.detach()), "objects/foreground": parts["foreground"], "lr": lr})
        return logs

    @torch.no_grad()
    def validate(self, iou: float = 0.5) -> dict[str, float]:
        assert self.val is not None
        self.net.eval()
        n = min(len(self.val), self.cfg.run.val_batches * self.batch_size)
        idx = np.linspace(0, len(self.val) - 1, n).round().astype(int).tolist() if n else []
        losses, tp, n_det, n_gt = [], 0, 0, 0
        gt_boxes, dt_boxes, H = [], [], 0
        for start in range(0, len(idx), self.batch_size):
            batch = self.to_device(collate_frames([self.val[i] for i in idx[start : start + self.batch_size]]))
            out = self.net(self._inputs(batch["image"]))
            losses.append(float(objects_loss(self.net, out, self._labels(batch))[0]))
            W, H = batch["image"].shape[-1], batch["image"].shape[-2]
            for det, boxes in zip(self.net.decode(out, batch["K"], image_size=(W, H)), batch["boxes"]):
                gt_boxes.append(Boxes.from_objects(boxes))
                dt_boxes.append(Boxes.from_objects(det.objects))
                gt = [b for b in boxes if b.class_name in self.net.classes]
                n_det, n_gt = n_det + len(det.objects), n_gt + len(gt)
                if det.objects and gt:
                    m = iou_2d(np.stack([d.box2d for d in det.objects]), np.stack([b.box2d for b in gt]))
                    tp += _greedy_true_positives(m, iou)
        ap = validation_ap(gt_boxes, dt_boxes, self.net.classes, H) if gt_boxes else None
        return {
            "val/loss/total": float(np.mean(losses)) if losses else math.nan,
            "val/recall_2d": tp / max(1, n_gt),
            "val/precision_2d": tp / max(1, n_det),
            VAL_AP_KEY: math.nan if ap is None else ap,
        }

    def validate_and_keep_best(self) -> None:
        """best.pt by the validation BEV AP (the 3D localisation that the object warp and the scale loss
        use), else by the validation loss. `best` holds the negated AP: the loop keeps the lowest score."""
        if not self.dist.is_main:
            return
        logs = self.validate()
        self.run_dir.log(self.step, logs)
        ap = logs[VAL_AP_KEY]
        score = -ap if math.isfinite(ap) else logs["val/loss/total"]
        if score < self.best:
            self.best = score
            self.run_dir.save(self.models, self.state(), best=True)


def _greedy_true_positives(iou: np.ndarray, thresh: float) -> int:
    """Detections (rows, best first) matched one-to-one to labels (columns) at IoU >= thresh."""
    used = np.zeros(iou.shape[1], dtype=bool)
    tp = 0
    for row in iou:
        cand = np.where(~used & (row >= thresh))[0]
        if cand.size:
            used[cand[np.argmax(row[cand])]] = True
            tp += 1
    return tp


def train_objects(config: TrainConfig, bags: list[str], out: str | Path, **kwargs) -> int:
    """Run `objdepth train-objects`; keyword arguments as `ObjectPretrainer`."""
    trainer = ObjectPretrainer(config, bags, out, **kwargs)
    try:
        return trainer.run()
    finally:
        dist_utils.cleanup()

