"""ObjectNet: M3D-RPN monocular 3D region proposals on a stride-16 DenseNet, and decoding to cuboids.

Input: RGB float images in [0, 1], (N, 3, H, W), H and W multiples of 32 (normally `objects_input_size`,
which the anchors are sized for); the ImageNet normalisation is part of the network. The head has a
global branch (3x3 conv + ReLU, 1x1 outputs) and a depth-aware branch whose kernels differ per horizontal
row band (`bins`); each output quantity blends the two with a learned weight sigmoid(a) (a = 1e-4 at
start). `decode` turns the per-anchor outputs into `ObjectBox` cuboids and into differentiable tensors
of the same detections, so that a photometric loss can fine-tune the head through the decoded poses.

For fine-tuning the head only (paper Sec. IV-A), freeze `objectnet.backbone` and train `objectnet.head`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from ..geometry.angles import wrap_angle
from ..geometry.camera import scale_intrinsics
from ..geometry.cuboid import box_corners, project_points
from ..geometry.iou import iou_2d
from ..records import ObjectBox
from .anchors import DEPTH_TARGET, NUM_TARGETS, STRIDE, Anchors
from .backbones import DenseNet
from .config import ModelConfig
from .depth import check_input_size

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
REFINE_STEP = 0.3 * math.pi  # M3D-RPN's first step of the rotation search (rad)
REFINE_MIN_STEP = 0.01  # the search ends once the step is halved to this or below (rad)
REFINE_MAX_ROUNDS = 100  # a bound on the search rounds (it ends after about 10 on real boxes)
DEPTH_LOG_SCALE = NUM_TARGETS - 4  # with depth_uncertainty: box3d's eighth column, log b of the depth


class RowBinnedConv2d(nn.Module):
    """Convolution whose kernel depends on the output row's band (M3D-RPN's depth-aware convolution).

    Band of row i of an H-row map: floor((i + 0.5) * bins / H), so bands are fixed fractions of the
    image height at any input size. Implemented as im2col + one batched matmul over rows (no loop).
    """

    bf16_inference_weights = True  # precision.prepare_module may store its weights in bf16

    def __init__(self, in_ch: int, out_ch: int, kernel_size: int, bins: int):
        super().__init__()
        self.bins, self.kernel_size, self.out_ch = bins, kernel_size, out_ch
        conv = nn.Conv2d(in_ch, out_ch, kernel_size)  # one initial kernel shared by every band
        self.weight = nn.Parameter(conv.weight.detach().reshape(1, out_ch, -1).repeat(bins, 1, 1))
        self.bias = nn.Parameter(conv.bias.detach().reshape(1, out_ch).repeat(bins, 1))

    def band_of_rows(self, height: int, device: torch.device) -> torch.Tensor:
        rows = torch.arange(height, device=device, dtype=torch.float64)
        return ((rows + 0.5) * self.bins / height).floor().long().clamp(max=self.bins - 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        k = self.kernel_size
        cols = functional.unfold(x, k, padding=k // 2) if k > 1 else x.reshape(n, -1, h * w)
        cols = cols.reshape(n, cols.shape[1], h, w)
        if h == self.bins:  # one band per row: no gather of the (large) weights
            wr, br = self.weight, self.bias
        else:
            band = self.band_of_rows(h, x.device)
            wr, br = self.weight[band], self.bias[band]  # (H, out, in*k*k), (H, out)
        y = torch.einsum("hoc,nchw->nohw", wr.to(cols.dtype), cols)
        return y + br.t().to(y.dtype)[None, :, :, None]


class RPNHead(nn.Module):
    """Per anchor: class logits (C + 1), 2D deltas (4), 3D targets (7), all standardised targets; with
    `depth_uncertainty` an eighth 3D column, the log of the Laplace scale of dz (standardised units)."""

    def __init__(
        self, in_ch: int, channels: int, bins: int, num_anchors: int, num_classes: int, depth_uncertainty: bool = False
    ):
        super().__init__()
        self.num_anchors, self.num_classes = num_anchors, num_classes
        regressed = NUM_TARGETS + int(depth_uncertainty)
        per_anchor = num_classes + 1 + regressed
        self.glob_conv = nn.Conv2d(in_ch, channels, 3, padding=1)
        self.glob_out = nn.Conv2d(channels, num_anchors * per_anchor, 1)
        self.loc_conv = RowBinnedConv2d(in_ch, channels, 3, bins)
        self.loc_out = RowBinnedConv2d(channels, num_anchors * per_anchor, 1, bins)
        self.blend = nn.Parameter(torch.full((1 + regressed,), 1e-4))  # class scores share one weight

    def _per_anchor(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        return x.reshape(n, self.num_anchors, -1, h, w).permute(0, 3, 4, 1, 2).reshape(n, h * w * self.num_anchors, -1)

    def forward(self, feature: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        g = self._per_anchor(self.glob_out(functional.relu(self.glob_conv(feature))))
        loc = self._per_anchor(self.loc_out(functional.relu(self.loc_conv(feature))))
        a = torch.sigmoid(torch.cat([self.blend[:1].expand(self.num_classes + 1), self.blend[1:]]))
        o = g * a.to(g.dtype) + loc.to(g.dtype) * (1 - a).to(g.dtype)
        c = self.num_classes + 1
        return o[..., :c], o[..., c : c + 4], o[..., c + 4 :]


@dataclass
class ObjectOutputs:
    """Raw ObjectNet outputs over L = feat_h * feat_w * A anchors, ordered (row, column, shape)."""

    cls_logits: torch.Tensor  # (N, L, C + 1), index 0 = background
    box2d: torch.Tensor  # (N, L, 4) standardised 2D targets
    box3d: torch.Tensor  # (N, L, 7) standardised 3D targets; (N, L, 8) with depth_uncertainty: + log b of dz
    feature_size: tuple[int, int]  # (feat_h, feat_w)
    input_size: tuple[int, int]  # (width, height) of the network input


@dataclass
class Detections:
    """The kept detections of one image: tensors (differentiable in the head outputs) and ObjectBoxes.

    Geometry in the camera frame of the decoded image: `center` (n, 3) geometric box centre, `size`
    (n, 3) = (l, h, w), `rotation_y` (n,), `alpha` (n,), `box2d` (n, 4) in that image's pixels.
    """

    center: torch.Tensor
    size: torch.Tensor
    rotation_y: torch.Tensor
    alpha: torch.Tensor
    box2d: torch.Tensor
    score: torch.Tensor
    class_index: torch.Tensor  # (n,) 0-based into ObjectNet.classes
    anchor_index: torch.Tensor  # (n,) index into the L anchors
    objects: list[ObjectBox]


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou: float, max_keep: int | None = None) -> torch.Tensor:
    """Greedy non-maximum suppression; indices of kept boxes, best score first (at most `max_keep`).

    Computes overlaps only for kept boxes against the remaining ones: O(kept x n) memory and time.
    """
    order = scores.argsort(descending=True)
    boxes = boxes[order]
    remaining = torch.arange(len(order), device=boxes.device)
    kept = []
    while remaining.numel() and (max_keep is None or len(kept) < max_keep):
        i = remaining[:1]
        kept.append(i)
        rest = remaining[1:]
        remaining = rest[iou_2d(boxes[i], boxes[rest])[0] <= iou]
    return order[torch.cat(kept)] if kept else order[:0]


def cuboid_box_fit(
    center: torch.Tensor, size: torch.Tensor, ry: torch.Tensor, box2d: torch.Tensor, K: torch.Tensor,
    image_size: tuple[float, float],
) -> tuple[torch.Tensor, torch.Tensor]:
    """How well each cuboid's projection fits its 2D box: (-(L1 distance of the four edges), valid).

    Both boxes are clipped to the image (width, height) first, so that a truncated object is judged on
    its visible part whether its 2D label was clipped (KITTI) or not; `valid` is False where a corner is
    behind the camera (no tight box exists).
    """
    corners = box_corners(center, size, ry)  # (n, 8, 3)
    uv = project_points(corners, K)
    proj = torch.cat([uv.amin(1), uv.amax(1)], -1)
    hi = proj.new_tensor([image_size[0], image_size[1]] * 2)
    proj, box = torch.minimum(proj.clamp(min=0), hi), torch.minimum(box2d.clamp(min=0), hi)
    return -(proj - box).abs().sum(-1), (corners[..., 2] > 0).all(-1)


def refine_rotation(
    center: torch.Tensor, size: torch.Tensor, ry: torch.Tensor, box2d: torch.Tensor, K: torch.Tensor,
    image_size: tuple[float, float], step: float = REFINE_STEP, min_step: float = REFINE_MIN_STEP,
) -> torch.Tensor:
    """rotation_y (n,) adjusted so that the projected cuboids fit their 2D boxes (M3D-RPN's `hill_climb`).

    Coordinate search per box, all boxes at once: try ry +- step, move to the better one if it improves
    `cuboid_box_fit`, else halve the step, until the step is at most `min_step`; wrapped to [-pi, pi).
    Boxes with a corner behind the camera keep their rotation. Centre and size stay as predicted. K is
    (3, 3), or (n, 3, 3) for boxes of several images (`ObjectNet.decode` searches a batch's boxes at once).
    """
    ry = ry.clone()
    best, valid = cuboid_box_fit(center, size, ry, box2d, K, image_size)
    steps = torch.full_like(ry, step)
    for _ in range(REFINE_MAX_ROUNDS):
        active = valid & (steps > min_step)
        if not bool(active.any()):
            break
        fits = []
        for sign in (1.0, -1.0):
            fit, ok = cuboid_box_fit(center, size, ry + sign * steps, box2d, K, image_size)
            fits.append(torch.where(ok, fit, torch.full_like(fit, -math.inf)))
        pos, neg = fits
        up = active & (pos > best) & (pos > neg)
        down = active & ~up & (neg > best)
        ry = torch.where(up, ry + steps, torch.where(down, ry - steps, ry))
        best = torch.where(up, pos, torch.where(down, neg, best))
        steps = torch.where(active & ~up & ~down, steps / 2, steps)
    return wrap_angle(ry)


class ObjectNet(nn.Module):
    """DenseNet (stride 16) + M3D-RPN head + anchors; `forward` -> ObjectOutputs, `decode` -> Detections."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        config = config or ModelConfig()
        o = config.objects
        self.classes = list(o.classes)
        self.config = o
        self.input_size = config.objects_input_size
        self.backbone = DenseNet(o.growth_rate, o.block_config, o.num_init_features, o.bn_size, stride16=True)
        self.anchors = Anchors(o, self.input_size)
        bins = min(o.bins, self.input_size[1] // STRIDE)  # as M3D-RPN: at most one band per feature row
        self.head = RPNHead(
            self.backbone.out_channels, o.head_channels, bins, self.anchors.num_anchors, len(o.classes),
            o.depth_uncertainty,
        )
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor) -> ObjectOutputs:
        return self.from_features(self.features(image))

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """The backbone's stride-16 feature map (N, C, H / 16, W / 16) of RGB images in [0, 1]."""
        check_input_size(image, 32, "ObjectNet")
        if image.shape[1] != 3:
            raise ValueError(f"ObjectNet expects (N, 3, H, W) RGB images, got shape {tuple(image.shape)}")
        return self.backbone((image - self.mean) / self.std)

    def from_features(self, feature: torch.Tensor) -> ObjectOutputs:
        """The head on a feature map from `features`: `forward` in two steps, so that a frozen backbone's
        features can be computed once per frame (depth training caches them)."""
        cls, box2d, box3d = self.head(feature)
        h, w = feature.shape[-2:]
        return ObjectOutputs(cls, box2d, box3d, (int(h), int(w)), (int(w) * STRIDE, int(h) * STRIDE))

    def decode(
        self,
        outputs: ObjectOutputs,
        K: np.ndarray | torch.Tensor,
        image_size: tuple[int, int] | None = None,
        score_thresh: float | None = None,
        nms_iou: float | None = None,
        max_dets: int | None = None,
        rotation_refine: bool | None = None,
    ) -> list[Detections]:
        """Cuboids per image, for images of `image_size` (width, height; default the network input) with
        intrinsics K ((3, 3) or (N, 3, 3)) of that image; the network input is a resize of that image.

        centre = z K^-1 [u, v, 1] from the projected centre (u, v) and depth z; rotation_y = alpha +
        atan2(x, z); class-agnostic 2D NMS over the `pre_nms` best anchors. With `rotation_refine`,
        rotation_y (and alpha with it) is then hill-climbed so that the projected cuboid fits the
        predicted 2D box (`refine_rotation`); the correction is a constant for autograd, so gradients
        still reach the predicted alpha. Thresholds and the refinement default to the config.
        """
        self.anchors.require_fitted()
        cfg = self.config
        score_thresh = cfg.score_thresh if score_thresh is None else score_thresh
        nms_iou = cfg.nms_iou if nms_iou is None else nms_iou
        max_dets = cfg.max_dets if max_dets is None else max_dets
        refine = cfg.rotation_refine if rotation_refine is None else rotation_refine
        in_w, in_h = outputs.input_size
        image_size = tuple(image_size or outputs.input_size)
        sx, sy = in_w / image_size[0], in_h / image_size[1]
        n = outputs.cls_logits.shape[0]
        K = torch.as_tensor(K, dtype=torch.float64, device=outputs.cls_logits.device)
        K = K.expand(n, 3, 3) if K.dim() == 2 else K
        anchors, priors = self.anchors.grid(*outputs.feature_size)
        anchors, priors = anchors.to(K.device), priors.to(K.device)
        kept = []
        for b in range(n):
            probs = torch.softmax(outputs.cls_logits[b].float(), -1)
            score, cls = probs[:, 1:].max(-1)
            if cfg.depth_uncertainty:
                score = score * self.depth_confidence(outputs.box3d[b]).to(score.dtype)
            with torch.no_grad():
                cand = torch.nonzero(score >= score_thresh).squeeze(1)
                cand = cand[score[cand].argsort(descending=True)[: cfg.pre_nms]]
                boxes2d = self._decode_targets(outputs, b, cand, anchors, priors)[0]
                keep = cand[nms(boxes2d, score[cand], nms_iou, max_dets)]
            kept.append((keep, score, cls, self._geometry(outputs, b, keep, anchors, priors, K[b], (sx, sy))))
        if refine:  # one search over every image's boxes: each box's search is independent of the others
            self._refine_all([g for _, _, _, g in kept], outputs.input_size)
        return [self._detections(outputs, keep, score, cls, g, (sx, sy)) for keep, score, cls, g in kept]

    def depth_confidence(self, box3d: torch.Tensor) -> torch.Tensor:
        """exp(-b) (...,) of box3d (..., 8): b is the predicted Laplace scale of the depth in metres, the
        expected |z error| (GUPNet's depth score); it multiplies the class probability."""
        b_metres = torch.exp(box3d[..., DEPTH_LOG_SCALE].double()) * self.anchors.target_std[DEPTH_TARGET]
        return torch.exp(-b_metres)

    def _decode_targets(self, outputs, b, idx, anchors, priors):
        raw = torch.cat([outputs.box2d[b, idx], outputs.box3d[b, idx, :7]], -1).to(torch.float64)
        return self.anchors.decode(self.anchors.destandardise(raw), anchors[idx], priors[idx])

    def _geometry(self, outputs, b, keep, anchors, priors, K, scale) -> dict[str, torch.Tensor]:
        """The kept anchors' boxes (network input pixels) and cuboids (centre, size, rotation_y, alpha)."""
        boxes, values = self._decode_targets(outputs, b, keep, anchors, priors)
        Kin = scale_intrinsics(K, *scale)
        u, v, z = values[:, 0], values[:, 1], values[:, 2]
        rays = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(Kin).T
        center = rays * z[:, None]
        alpha = values[:, 6]
        ry = alpha + torch.atan2(center[:, 0], center[:, 2])
        ry = torch.atan2(torch.sin(ry), torch.cos(ry))  # wrapped to [-pi, pi]
        size = torch.stack([values[:, 5], values[:, 4], values[:, 3]], -1)  # (l, h, w)
        return {"boxes": boxes, "center": center, "size": size, "ry": ry, "alpha": alpha, "K": Kin}

    @staticmethod
    def _refine_all(geometries: list[dict[str, torch.Tensor]], input_size: tuple[int, int]) -> None:
        """`refine_rotation` of all images' cuboids in one search (in place: ry and alpha of each)."""
        counts = [len(g["ry"]) for g in geometries]
        if not sum(counts):
            return
        cat = {k: torch.cat([g[k].detach() for g in geometries]) for k in ("center", "size", "ry", "boxes")}
        Ks = torch.cat([g["K"].expand(c, 3, 3) for g, c in zip(geometries, counts)])
        with torch.no_grad():
            fitted = refine_rotation(cat["center"], cat["size"], cat["ry"], cat["boxes"], Ks, input_size)
        for g, delta in zip(geometries, wrap_angle(fitted - cat["ry"]).split(counts)):
            g["ry"], g["alpha"] = wrap_angle(g["ry"] + delta), wrap_angle(g["alpha"] + delta)

    def _detections(self, outputs, keep, score, cls, geometry, scale) -> Detections:
        boxes, center, size, ry, alpha = (geometry[k] for k in ("boxes", "center", "size", "ry", "alpha"))
        sx, sy = scale
        box2d = boxes / boxes.new_tensor([sx, sy, sx, sy])
        iw, ih = outputs.input_size[0] / sx, outputs.input_size[1] / sy
        box2d = torch.stack([box2d[:, i].clamp(0, iw if i % 2 == 0 else ih) for i in range(4)], -1)
        s, c = score[keep], cls[keep]
        np_c, np_s, np_r, np_ry, np_b = (
            t.detach().cpu().to(torch.float64).numpy() for t in (center, size, s.reshape(-1, 1), ry, box2d)
        )
        objects = [
            ObjectBox(self.classes[int(c[i])], -1, np_c[i], np_s[i], float(np_ry[i]), np_b[i], score=float(np_r[i, 0]))
            for i in range(len(keep))
        ]
        return Detections(center, size, ry, alpha, box2d, s, c, keep, objects)
