"""`objdepth train-objects`: supervised ObjectNet pretraining on the bags' ground-truth boxes (M3D-RPN).

The paper pretrains ObjectNet on KITTI object before the self-supervised stages; here the labels are the
bags' `/gt/objects`. Before the first step the anchors' 3D priors and the target statistics are fitted
to the training labels (`Anchors.fit_anchors`). Optimiser as M3D-RPN: SGD, momentum 0.9, weight decay
5e-4, lr 0.004 with polynomial decay (power 0.9), or AdamW (`pretrain.optimizer`) for short CPU budgets
from scratch; mirror augmentation p 0.5. The run folder is the same
as `objdepth train`'s; its last.pt (all three networks, ObjectNet trained) is what
`objdepth train --objects-checkpoint` takes. Validation (with --val) logs the loss and the 2D recall and
precision at IoU 0.5 of the decoded detections.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional

from ..data.windows import FrameDataset, load_bag_store
from ..geometry.iou import iou_2d
from ..model.anchors import label_targets
from ..model.networks import build_models
from ..model.objects_loss import objects_loss
from ..model.precision import autocast
from . import distributed as dist_utils
from .config import TrainConfig
from .loop import TrainingLoop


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
        super().__init__(out, resume, device, show_progress, config.run.seed)
        if config.run.threads > 0:
            torch.set_num_threads(config.run.threads)
        self.cfg = config
        self.model_cfg = config.model_config()
        size = tuple(self.model_cfg.input_size)  # the frames `objdepth train` gives ObjectNet (resized to its input)
        p = config.pretrain

        def stores(paths: list[str]) -> list:
            return [load_bag_store(b, size, config.data.cache_dir, config.data.max_memory_mb) for b in paths]

        self.dataset = FrameDataset(stores(bags), p.flip_p, config.run.seed)
        if val_bags:
            self.val = FrameDataset(stores(val_bags), 0.0, config.run.seed)
        self.collate = collate_frames
        r = config.run
        self.batch_size = p.batch_size
        self.total_steps = p.steps if steps is None else int(steps)
        if self.total_steps < 1:
            raise ValueError(f"--steps must be >= 1, got {self.total_steps}")
        self.log_every, self.image_every, self.num_workers = r.log_every, r.image_every, r.num_workers
        self.checkpoint_every, self.val_every = r.checkpoint_every, r.val_every
        self.models = build_models(self.model_cfg)
        self.load_imagenet(self.models, self.model_cfg.imagenet_weights)
        self.models.to(self.device)
        self.net = self.models.objects
        if not resume:  # on resume the fitted anchors come back with the weights
            self.net.anchors.fit_anchors(self.dataset.samples())
        if p.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(self.net.parameters(), lr=p.lr, momentum=p.momentum,
                                             weight_decay=p.weight_decay)
        else:
            self.optimizer = torch.optim.AdamW(self.net.parameters(), lr=p.lr, weight_decay=p.weight_decay)
        self.wrapped = None
        self.precision = self.choose_precision(config.run.precision)

    def config_dict(self) -> dict[str, Any]:
        return {**self.cfg.to_dict(), "model": self.cfg.base_model_config().to_dict()}

    def before_step(self) -> None:
        if self.wrapped is None:
            self.wrapped = dist_utils.wrap(self.net, self.dist)

    def restore_extra(self, state: dict[str, Any]) -> None:
        """Nothing stage-dependent: the anchors come back with the ObjectNet weights."""
        return None

    def lr_at(self, step: int) -> float:
        return self.cfg.pretrain.lr * (1 - step / self.total_steps) ** 0.9

    def _inputs(self, images: torch.Tensor) -> torch.Tensor:
        w, h = self.net.input_size
        if tuple(images.shape[-2:]) != (h, w):
            images = functional.interpolate(images, size=(h, w), mode="bilinear", align_corners=False, antialias=True)
        return images

    def _labels(self, batch: dict):
        W, H = batch["image"].shape[-1], batch["image"].shape[-2]
        return [
            label_targets(boxes, K.double().cpu().numpy(), (W, H), self.net.input_size, self.net.classes)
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
        for start in range(0, len(idx), self.batch_size):
            batch = self.to_device(collate_frames([self.val[i] for i in idx[start : start + self.batch_size]]))
            out = self.net(self._inputs(batch["image"]))
            losses.append(float(objects_loss(self.net, out, self._labels(batch))[0]))
            W, H = batch["image"].shape[-1], batch["image"].shape[-2]
            for det, boxes in zip(self.net.decode(out, batch["K"], image_size=(W, H)), batch["boxes"]):
                gt = [b for b in boxes if b.class_name in self.net.classes]
                n_det, n_gt = n_det + len(det.objects), n_gt + len(gt)
                if det.objects and gt:
                    m = iou_2d(np.stack([d.box2d for d in det.objects]), np.stack([b.box2d for b in gt]))
                    tp += _greedy_true_positives(m, iou)
        return {
            "val/loss/total": float(np.mean(losses)) if losses else math.nan,
            "val/recall_2d": tp / max(1, n_gt),
            "val/precision_2d": tp / max(1, n_det),
        }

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

