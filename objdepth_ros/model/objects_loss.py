"""Supervised ObjectNet loss for pretraining (M3D-RPN): classification, 2D -log(IoU), smooth-L1 on 3D targets.

Classification is softmax cross-entropy over a sample of `box_samples` x L anchors per image: foreground
anchors (at most a `fg_fraction` share, drawn at random) and the hardest background anchors (highest
foreground probability) for the rest; foreground and background means are weighted fg_fraction and
1 - fg_fraction. The box losses use every foreground anchor: -log IoU of the decoded 2D box with its
label, and the sum over the 7 standardised 3D targets of smooth L1 (beta 1), both averaged over the
foreground anchors, or with `box_loss_mean: object` over the labelled objects (each anchor weighs 1 / the
number of foreground anchors of its object, the sum divided by the number of objects), so that a far car
with one anchor counts as much as a near one with twenty. With `depth_uncertainty`
the depth target dz instead takes the Laplace negative log-likelihood |dz - dz*| / b + log b, b = exp of the
eighth 3D output (standardised units): the network learns how far off each depth is, and confident anchors
are pulled harder towards the exact depth (GUPNet, MonoFlex).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch.nn import functional

from .anchors import DEPTH_TARGET, LabelTargets, aligned_iou, decode_2d
from .objects import DEPTH_LOG_SCALE, ObjectNet, ObjectOutputs

DZ = DEPTH_TARGET - 4  # the depth's column among the 3D targets (du, dv, dz, ...)


def objects_loss(
    net: ObjectNet, outputs: ObjectOutputs, labels: Sequence[LabelTargets], generator: torch.Generator | None = None
) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss and its parts (cls, box2d, box3d, foreground count) for one batch of outputs and labels."""
    anchors_mod = net.anchors
    anchors_mod.require_fitted()
    cfg = net.config
    n, L, _ = outputs.cls_logits.shape
    if len(labels) != n:
        raise ValueError(f"got {len(labels)} label sets for a batch of {n} images")
    device = outputs.cls_logits.device
    anchors, priors = anchors_mod.grid(*outputs.feature_size)
    anchors, priors = anchors.to(device), priors.to(device)
    logits = outputs.cls_logits.float()
    n_samples = max(1, round(cfg.box_samples * L))
    max_fg = max(1, round(cfg.fg_fraction * n_samples))
    ce_fg, ce_bg, l2d, l3d, box_weights = [], [], [], [], []
    n_fg = 0
    for b in range(n):
        cls, match = anchors_mod.assign(anchors, labels[b])
        ce = functional.cross_entropy(logits[b], cls.clamp(min=0), reduction="none")
        fg = torch.nonzero(cls > 0).squeeze(1)
        n_fg += fg.numel()
        if fg.numel() > max_fg:
            fg_cls = fg[torch.randperm(fg.numel(), generator=generator, device="cpu")[:max_fg].to(device)]
        else:
            fg_cls = fg
        bg = torch.nonzero(cls == 0).squeeze(1)
        with torch.no_grad():
            hardness = 1 - torch.softmax(logits[b, bg], -1)[:, 0]
        bg = bg[hardness.argsort(descending=True)[: n_samples - fg_cls.numel()]]
        ce_fg.append(ce[fg_cls])
        ce_bg.append(ce[bg])
        if fg.numel():
            target = anchors_mod.standardise(anchors_mod.encode(anchors, priors, labels[b], match))
            std, mean = anchors_mod.target_std[:4], anchors_mod.target_mean[:4]
            pred2d = outputs.box2d[b, fg].to(torch.float64) * std + mean
            pred_boxes = decode_2d(pred2d, anchors[fg])
            gt_boxes = labels[b].boxes.to(anchors)[match[fg]]
            l2d.append(-torch.log(aligned_iou(pred_boxes, gt_boxes).clamp(min=1e-4)))
            pred3d = outputs.box3d[b, fg].float()
            per_target = functional.smooth_l1_loss(pred3d[:, :7], target[:, 4:].float(), reduction="none")
            if cfg.depth_uncertainty:
                log_b = pred3d[:, DEPTH_LOG_SCALE]
                nll = (pred3d[:, DZ] - target[:, 4 + DZ].float()).abs() * torch.exp(-log_b) + log_b
                per_target = torch.cat([per_target[:, :DZ], nll[:, None], per_target[:, DZ + 1 :]], 1)
            l3d.append(per_target.sum(-1))
            if cfg.box_loss_mean == "object":
                per_object = torch.bincount(match[fg], minlength=labels[b].boxes.shape[0])
                box_weights.append(1.0 / per_object[match[fg]].double())
    ce_fg_all, ce_bg_all = torch.cat(ce_fg), torch.cat(ce_bg)
    zero = logits.sum() * 0
    loss_bg = ce_bg_all.mean() if ce_bg_all.numel() else zero
    if ce_fg_all.numel():
        loss_cls = cfg.fg_fraction * ce_fg_all.mean() + (1 - cfg.fg_fraction) * loss_bg
        if cfg.box_loss_mean == "object":
            w = torch.cat(box_weights)
            w = w / w.sum()  # the sum of the weights is the number of objects with a foreground anchor
            loss_2d = (torch.cat(l2d) * w).sum().float()
            loss_3d = (torch.cat(l3d) * w.float()).sum()
        else:
            loss_2d = torch.cat(l2d).mean().float()
            loss_3d = torch.cat(l3d).mean()
    else:
        loss_cls, loss_2d, loss_3d = loss_bg, zero, zero
    total = loss_cls + cfg.weight_2d * loss_2d + cfg.weight_3d * loss_3d
    parts = {
        "cls": float(loss_cls.detach()),
        "box2d": float(loss_2d.detach()),
        "box3d": float(loss_3d.detach()),
        "foreground": float(n_fg),
    }
    return total, parts
