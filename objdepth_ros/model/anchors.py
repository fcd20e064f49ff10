"""M3D-RPN 3D anchors: 2D anchor boxes with mean 3D priors, label assignment, target encoding and decoding.

Anchors live in the pixel coordinates of ObjectNet's input (width, height = `objects_input_size`); a
label given for another image size is mapped there by scaling its 2D box and its K (`label_targets`).
Each of the A anchor shapes (heights geometric between two fractions of the input height, times the
width/height ratios) is placed at every stride-16 cell, centre ((x + 0.5) * 16, (y + 0.5) * 16); with
`anchor_subgrid` the small shapes are placed at several offsets in each cell (`anchor_layout`). Anchors
are ordered (row, column, shape), matching the head's output order.

Per anchor the network regresses 11 targets, standardised by mean and std over all foreground anchors of
the training set (`fit_anchors`), as M3D-RPN:
  2D  dx = (cx - ax) / aw, dy = (cy - ay) / ah, dw = log(w / aw), dh = log(h / ah)   (Faster R-CNN)
  3D  du = (u - ax) / aw, dv = (v - ay) / ah   (u, v: projected 3D centre)
      dz = z - z_a, log(w3 / w_a), log(h3 / h_a), log(l3 / l_a), dalpha = wrap(alpha - alpha_a)
      (dz = log(z / z_a) with `objects.depth_encoding: log`)
where [z_a, w_a, h_a, l_a, alpha_a] is the anchor's prior: the mean over the labels whose centred 2D box
matches that anchor best (IoU > prior_iou), alpha_a their circular mean; wrap() maps angles to [-pi, pi),
so that alphas near +-pi (KITTI's cars seen from behind) neither average to 0 nor give targets near 2 pi.
Priors and statistics are buffers, saved with the weights.

Labels that cannot teach a box (classes outside `classes`, centres beside or behind the camera, and boxes
an `IgnoreRule` flags, e.g. cars too small, occluded or truncated for KITTI "hard") are ignore regions.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..geometry.angles import wrap_angle
from ..geometry.camera import scale_intrinsics
from ..geometry.iou import iou_2d
from ..records import ObjectBox
from .config import ObjectsConfig

STRIDE = 16
NUM_TARGETS = 11
TARGET_NAMES = ("dx", "dy", "dw", "dh", "du", "dv", "dz", "dw3d", "dh3d", "dl3d", "dalpha")
DEPTH_TARGET = TARGET_NAMES.index("dz")  # the depth's index among the 11 targets (its 3D column: this - 4)
MIN_Z = 0.5  # metres: labels whose centre is nearer (or behind the camera) are ignore regions
MIN_STD = 1e-2  # floor of a target's std (a constant target, e.g. identical car sizes, has std 0)

Sample = tuple[Sequence[ObjectBox], np.ndarray, tuple[int, int]]  # (objects, K, image (width, height))
# (objects, image (width, height)) -> (n,) bool: True where an object is an ignore region
IgnoreRule = Callable[[Sequence[ObjectBox], tuple[int, int]], np.ndarray]


def anchor_shapes(input_height: int, config: ObjectsConfig) -> torch.Tensor:
    """(A, 2) anchor (width, height) in pixels: heights geometric from min to max, each times every ratio."""
    lo, hi = config.anchor_min_height * input_height, config.anchor_max_height * input_height
    n = config.anchor_count
    heights = [lo * (hi / lo) ** (k / (n - 1)) if n > 1 else lo for k in range(n)]
    return torch.tensor([[h * r, h] for h in heights for r in config.anchor_ratios], dtype=torch.float64)


def anchor_layout(input_height: int, config: ObjectsConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The A anchors of a cell: (width, height) (A, 2), centre offset from the cell centre (A, 2) in pixels,
    and the index of each anchor's shape in `anchor_shapes` (A,).

    With `anchor_subgrid` k > 1, each shape shorter than `anchor_subgrid_below` x the input height is placed
    k x k times, at offsets ((i + 0.5) / k - 0.5) x STRIDE in x and y (i = 0..k-1; row-major, y outer), one
    after the other; the taller shapes keep one place at the cell centre. k = 1 is M3D-RPN's layout.
    """
    base = anchor_shapes(input_height, config)
    k = config.anchor_subgrid
    steps = [((i + 0.5) / k - 0.5) * STRIDE for i in range(k)]
    fine = [(dx, dy) for dy in steps for dx in steps]
    shapes, offsets, index = [], [], []
    for i, (w, h) in enumerate(base.tolist()):
        for o in (fine if h < config.anchor_subgrid_below * input_height else [(0.0, 0.0)]):
            shapes.append((w, h))
            offsets.append(o)
            index.append(i)
    as64 = dict(dtype=torch.float64)
    return torch.tensor(shapes, **as64), torch.tensor(offsets, **as64), torch.tensor(index, dtype=torch.long)


def anchor_grid(shapes: torch.Tensor, feat_h: int, feat_w: int, stride: int = STRIDE,
                offsets: torch.Tensor | None = None) -> torch.Tensor:
    """(feat_h * feat_w * A, 4) anchor boxes (x1, y1, x2, y2), ordered (row, column, shape): centred at
    ((x + 0.5) * stride, (y + 0.5) * stride), moved by `offsets` (A, 2) where given (`anchor_layout`)."""
    ys = (torch.arange(feat_h, dtype=shapes.dtype, device=shapes.device) + 0.5) * stride
    xs = (torch.arange(feat_w, dtype=shapes.dtype, device=shapes.device) + 0.5) * stride
    cy, cx = torch.meshgrid(ys, xs, indexing="ij")
    c = torch.stack([cx, cy], -1)[:, :, None, :]  # (H, W, 1, 2)
    if offsets is not None:
        c = c + offsets.to(c)[None, None]
    half = shapes[None, None] / 2
    return torch.cat([c - half, c + half], -1).reshape(-1, 4)


def aligned_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of corresponding boxes a[i], b[i] (..., 4), differentiable in torch (the -log IoU loss).

    Pairwise IoU matrices come from `geometry.iou.iou_2d`; this is the aligned, autograd-friendly form.
    """
    lt = torch.maximum(a[..., :2], b[..., :2])
    rb = torch.minimum(a[..., 2:], b[..., 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    area_a = (a[..., 2:] - a[..., :2]).clamp(min=0).prod(-1)
    area_b = (b[..., 2:] - b[..., :2]).clamp(min=0).prod(-1)
    return inter / (area_a + area_b - inter).clamp(min=1e-12)


def _centre_size(boxes: torch.Tensor) -> tuple[torch.Tensor, ...]:
    w, h = boxes[..., 2] - boxes[..., 0], boxes[..., 3] - boxes[..., 1]
    return boxes[..., 0] + w / 2, boxes[..., 1] + h / 2, w, h


def encode_2d(boxes: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Faster R-CNN deltas (..., 4) of boxes w.r.t. anchors."""
    gx, gy, gw, gh = _centre_size(boxes)
    ax, ay, aw, ah = _centre_size(anchors)
    return torch.stack([(gx - ax) / aw, (gy - ay) / ah, torch.log(gw / aw), torch.log(gh / ah)], -1)


def decode_2d(deltas: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Boxes (x1, y1, x2, y2) from Faster R-CNN deltas (inverse of `encode_2d`)."""
    ax, ay, aw, ah = _centre_size(anchors)
    cx, cy = ax + deltas[..., 0] * aw, ay + deltas[..., 1] * ah
    w, h = aw * torch.exp(deltas[..., 2]), ah * torch.exp(deltas[..., 3])
    return torch.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], -1)


def encode_3d(values: torch.Tensor, anchors: torch.Tensor, priors: torch.Tensor,
              log_depth: bool = False) -> torch.Tensor:
    """3D targets (..., 7) from values (..., 7) = [u, v, z, w3, h3, l3, alpha], anchors and priors (..., 5).
    dz is z - z_a (M3D-RPN), or log(z / z_a) with `log_depth` (`objects.depth_encoding: log`)."""
    ax, ay, aw, ah = _centre_size(anchors)
    u, v, z, w, h, l, alpha = values.unbind(-1)
    za, wa, ha, la, alpha_a = priors.unbind(-1)
    dz = torch.log(z / za) if log_depth else z - za
    d = [(u - ax) / aw, (v - ay) / ah, dz, torch.log(w / wa), torch.log(h / ha), torch.log(l / la)]
    return torch.stack(d + [wrap_angle(alpha - alpha_a)], -1)


def decode_3d(targets: torch.Tensor, anchors: torch.Tensor, priors: torch.Tensor,
              log_depth: bool = False) -> torch.Tensor:
    """[u, v, z, w3, h3, l3, alpha] (..., 7) from 3D targets (inverse of `encode_3d`; alpha in [-pi, pi))."""
    ax, ay, aw, ah = _centre_size(anchors)
    du, dv, dz, dw, dh, dl, dalpha = targets.unbind(-1)
    za, wa, ha, la, alpha_a = priors.unbind(-1)
    z = za * torch.exp(dz) if log_depth else za + dz
    out = [ax + du * aw, ay + dv * ah, z, wa * torch.exp(dw), ha * torch.exp(dh), la * torch.exp(dl)]
    return torch.stack(out + [wrap_angle(alpha_a + dalpha)], -1)


@dataclass
class LabelTargets:
    """One image's labels in ObjectNet input pixels: boxes (n, 4), class index (n,) (1..C, 0 = a class
    outside `classes`, which only marks an ignore region), and 3D values (n, 7) = [u, v, z, w, h, l, alpha]."""

    boxes: torch.Tensor
    classes: torch.Tensor
    values: torch.Tensor

    def to(self, device: torch.device | str) -> LabelTargets:
        return LabelTargets(self.boxes.to(device), self.classes.to(device), self.values.to(device))


def label_targets(
    objects: Iterable[ObjectBox],
    K: np.ndarray,
    image_size: tuple[int, int],
    input_size: tuple[int, int],
    classes: Sequence[str],
    ignore: IgnoreRule | None = None,
) -> LabelTargets:
    """Labels of an image of `image_size` (width, height) with intrinsics K, mapped to the network input.

    Objects with an empty 2D box are left out. An object whose centre is not in front of the camera
    (z < MIN_Z: a car beside the camera, partly in view) has no projected centre to learn; it becomes an
    ignore region, like objects of classes outside `classes` and those the `ignore` rule flags (a box
    with a handful of visible pixels would teach the network to find cars it cannot see).
    """
    objects = list(objects)
    sx, sy = input_size[0] / image_size[0], input_size[1] / image_size[1]
    Ks = scale_intrinsics(np.asarray(K, dtype=np.float64), sx, sy)
    ignored = np.zeros(len(objects), dtype=bool) if ignore is None else np.asarray(ignore(objects, image_size), bool)
    boxes, cls, values = [], [], []
    for ob, ign in zip(objects, ignored, strict=True):
        c = np.asarray(ob.center, dtype=np.float64)
        b = np.asarray(ob.box2d, dtype=np.float64) * [sx, sy, sx, sy]
        if b[2] - b[0] <= 0 or b[3] - b[1] <= 0:
            continue
        boxes.append(b)
        if c[2] < MIN_Z or ign:
            cls.append(0)
            values.append([0.0] * 7)
            continue
        p = Ks @ c
        l, h, w = (float(s) for s in ob.size)
        cls.append(classes.index(ob.class_name) + 1 if ob.class_name in classes else 0)
        values.append([p[0] / p[2], p[1] / p[2], c[2], w, h, l, ob.alpha])
    return LabelTargets(
        torch.tensor(np.array(boxes).reshape(-1, 4), dtype=torch.float64),
        torch.tensor(cls, dtype=torch.long),
        torch.tensor(np.array(values).reshape(-1, 7), dtype=torch.float64),
    )


class Anchors(nn.Module):
    """Anchor shapes, 3D priors and target statistics of one ObjectNet (buffers), and the coding rules."""

    def __init__(self, config: ObjectsConfig, input_size: tuple[int, int]):
        super().__init__()
        self.config = config
        self.input_size = tuple(input_size)
        shapes, offsets, shape_index = anchor_layout(self.input_size[1], config)
        self.register_buffer("shapes", shapes)
        # the config makes these again on loading: not in the state dict, so M3D-RPN-layout checkpoints load as before
        self.register_buffer("offsets", offsets, persistent=False)
        self.register_buffer("shape_index", shape_index, persistent=False)
        a = self.shapes.shape[0]
        self.register_buffer("priors", torch.zeros(a, 5, dtype=torch.float64))
        self.register_buffer("target_mean", torch.zeros(NUM_TARGETS, dtype=torch.float64))
        self.register_buffer("target_std", torch.ones(NUM_TARGETS, dtype=torch.float64))
        self.register_buffer("fitted", torch.tensor(False))

    @property
    def log_depth(self) -> bool:
        """Whether dz is log(z / z_a) (`objects.depth_encoding: log`) rather than M3D-RPN's z - z_a."""
        return self.config.depth_encoding == "log"

    @property
    def num_anchors(self) -> int:
        return int(self.shapes.shape[0])

    def require_fitted(self) -> None:
        if not bool(self.fitted):
            raise RuntimeError(
                "ObjectNet anchors have no 3D priors yet: call model.anchors.fit_anchors(samples) with the "
                "training labels, or load a checkpoint that was saved after fitting"
            )

    def grid(self, feat_h: int, feat_w: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Anchor boxes (L, 4) and their priors (L, 5) for a feature map, float64."""
        boxes = anchor_grid(self.shapes, feat_h, feat_w, offsets=self.offsets)
        return boxes, self.priors.repeat(feat_h * feat_w, 1)

    def standardise(self, targets: torch.Tensor) -> torch.Tensor:
        return (targets - self.target_mean) / self.target_std

    def destandardise(self, targets: torch.Tensor) -> torch.Tensor:
        return targets * self.target_std.to(targets.dtype) + self.target_mean.to(targets.dtype)

    def assign(self, anchors: torch.Tensor, labels: LabelTargets) -> tuple[torch.Tensor, torch.Tensor]:
        """M3D-RPN assignment: (class per anchor: 1..C foreground, 0 background, -1 ignored; matched label).

        Foreground: IoU >= fg_iou with a labelled box of a known class, or the best anchor of such a box
        if its IoU >= best_iou. Ignored: not foreground, and IoU >= fg_iou with an ignore region (class 0:
        unknown class, centre beside the camera, or flagged by the ignore rule), or IoU >= bg_iou with a
        known-class box (`bg_iou`; None: fg_iou, no such band). Else background.
        """
        n = anchors.shape[0]
        cls = torch.zeros(n, dtype=torch.long, device=anchors.device)
        match = torch.full((n,), -1, dtype=torch.long, device=anchors.device)
        if labels.boxes.shape[0] == 0:
            return cls, match
        iou = iou_2d(anchors, labels.boxes.to(anchors))
        known = labels.classes.to(anchors.device) > 0
        if bool((~known).any()):
            cls[(iou[:, ~known] >= self.config.fg_iou).any(1)] = -1
        if bool(known.any()):
            iou_k = iou[:, known]
            idx_k = torch.nonzero(known).squeeze(1)
            best_iou, best = iou_k.max(1)
            fg = best_iou >= self.config.fg_iou
            if self.config.bg_iou is not None:
                cls[best_iou >= self.config.bg_iou] = -1  # the band; foreground is set below, over it
            per_label_iou, per_label_best = iou_k.max(0)
            ok = per_label_iou >= self.config.best_iou
            fg[per_label_best[ok]] = True
            best[per_label_best[ok]] = torch.nonzero(ok).squeeze(1)
            match[fg] = idx_k[best[fg]]
            cls[fg] = labels.classes.to(anchors.device)[match[fg]]
        return cls, match

    def encode(self, anchors: torch.Tensor, priors: torch.Tensor, labels: LabelTargets, match: torch.Tensor):
        """Raw (unstandardised) 11 targets of the anchors `match` >= 0 points to, (n_fg, 11)."""
        fg = match >= 0
        a, p = anchors[fg], priors[fg]
        boxes, values = labels.boxes.to(a)[match[fg]], labels.values.to(a)[match[fg]]
        return torch.cat([encode_2d(boxes, a), encode_3d(values, a, p, self.log_depth)], -1)

    def decode(self, targets: torch.Tensor, anchors: torch.Tensor, priors: torch.Tensor):
        """(boxes (.., 4), values (.., 7)) from raw targets (.., 11): the exact inverse of `encode`."""
        return decode_2d(targets[..., :4], anchors), decode_3d(targets[..., 4:], anchors, priors, self.log_depth)

    def compute_priors(
        self, samples: Iterable[Sample], ignore: IgnoreRule | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-anchor mean [z, w, h, l, alpha] (A, 5) of the labels matched to its shape, and their counts (A,)
        (the sub-grid copies of a shape, `anchor_subgrid`, share both).

        Each label's 2D box is centred and matched to the most similar anchor shape (IoU > prior_iou);
        ignore regions (`label_targets`) take no part. alpha is the circular mean atan2(mean sin, mean cos):
        the linear mean of alphas near +pi and -pi would be 0, the opposite heading. An anchor no label
        matched takes the prior of the used anchor most similar in shape (it never becomes foreground on
        data like the training set, so its prior matters little).
        """
        shapes = anchor_shapes(self.input_size[1], self.config)  # one per shape: sub-grid copies share it
        sums = torch.zeros(shapes.shape[0], 6, dtype=torch.float64)  # z, w, h, l, sin alpha, cos alpha
        counts = torch.zeros(shapes.shape[0], dtype=torch.float64)
        for objects, K, image_size in samples:
            lab = label_targets(objects, K, image_size, self.input_size, self.config.classes, ignore)
            keep = lab.classes > 0
            if not bool(keep.any()):
                continue
            wh = lab.boxes[keep, 2:] - lab.boxes[keep, :2]
            iou = _centred_iou(wh, shapes)
            best_iou, best = iou.max(1)
            ok = best_iou > self.config.prior_iou
            v = lab.values[keep][ok]
            pooled = torch.stack([v[:, 2], v[:, 3], v[:, 4], v[:, 5], torch.sin(v[:, 6]), torch.cos(v[:, 6])], -1)
            sums.index_add_(0, best[ok], pooled)
            counts.index_add_(0, best[ok], torch.ones(int(ok.sum()), dtype=torch.float64))
        used = counts > 0
        if not bool(used.any()):
            raise ValueError(
                f"no label of classes {list(self.config.classes)} matched an anchor shape: check that the "
                "samples hold such objects with 2D boxes and that the anchor heights fit their sizes"
            )
        means = sums / counts.clamp(min=1)[:, None]
        priors = torch.cat([means[:, :4], torch.atan2(means[:, 4:5], means[:, 5:6])], 1)
        unused = torch.nonzero(~used).squeeze(1)
        if unused.numel():
            nearest = _centred_iou(shapes[unused], shapes[used]).argmax(1)
            priors[unused] = priors[used][nearest]
        return priors[self.shape_index], counts[self.shape_index]

    def compute_target_stats(
        self, samples: Iterable[Sample], ignore: IgnoreRule | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Mean and std (11,) of the raw targets over every foreground anchor of the samples, and their count."""
        w, h = self.input_size
        boxes, priors = self.grid(h // STRIDE, w // STRIDE)
        all_t = []
        for objects, K, image_size in samples:
            lab = label_targets(objects, K, image_size, self.input_size, self.config.classes, ignore)
            _, match = self.assign(boxes, lab)
            if bool((match >= 0).any()):
                all_t.append(self.encode(boxes, priors, lab, match))
        if not all_t:
            raise ValueError("no anchor was foreground for any label: the samples cannot train ObjectNet")
        t = torch.cat(all_t)
        return t.mean(0), t.std(0, correction=0).clamp(min=MIN_STD), int(t.shape[0])

    def fit_anchors(self, samples: Sequence[Sample], ignore: IgnoreRule | None = None) -> dict:
        """Compute and store the priors, then the target statistics (labels as `label_targets` with the
        `ignore` rule training uses); returns counts for a report."""
        samples = list(samples)
        priors, counts = self.compute_priors(samples, ignore)
        self.priors.copy_(priors)
        mean, std, n_fg = self.compute_target_stats(samples, ignore)
        self.target_mean.copy_(mean)
        self.target_std.copy_(std)
        self.fitted.fill_(True)
        return {"labels_per_anchor": counts.long().tolist(), "foreground_anchors": n_fg}


def _centred_iou(wh_a: torch.Tensor, wh_b: torch.Tensor) -> torch.Tensor:
    """IoU (n, m) of boxes with sizes wh_a (n, 2) and wh_b (m, 2) sharing one centre."""
    inter = torch.minimum(wh_a[:, None], wh_b[None]).prod(-1)
    return inter / (wh_a.prod(-1)[:, None] + wh_b.prod(-1)[None] - inter)


def compute_anchor_priors(
    samples: Iterable[Sample], anchors: Anchors, ignore: IgnoreRule | None = None
) -> torch.Tensor:
    """Per-anchor mean 3D priors [z, w, h, l, alpha] (A, 5) of the training labels (see `Anchors`)."""
    return anchors.compute_priors(samples, ignore)[0]
