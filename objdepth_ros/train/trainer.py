"""Self-supervised training of DepthNet + PoseNet with object-aware view synthesis (paper Sec. III, IV-A).

One step on a batch of windows (t-1, t, t+1):

1. DepthNet on the augmented target, PoseNet on (augmented) target/source pairs -> T_t->s (both sources).
2. Object modes: ObjectNet on the *unflipped*, un-jittered frames (as it was pretrained), decoded with the
   unflipped K and mirrored to the flipped view where the window was flipped (or ground-truth boxes,
   `objects.source: gt`);
   association, instance masks and padding in `train.objects`.
3. The static test per source (current depth and camera motion, no gradient; its pe weight follows
   `loss.photometric.ssim_weight` unless `loss.static_test.ssim_weight` is set); `photometric_loss` on the
   un-augmented frames, where the associated objects take their own warp L_s L_t^-1 and every other pixel
   the camera's: with `loss.object_warp: all` (the paper's Eq. 7, config/train_kitti.yaml) every associated
   object, with `moving` (the CPU recipe) only those the test finds moving. In scale-loss modes the scale
   loss: `scale_loss` over the static objects (`loss.scale_target` centre | pose, `loss.scale_reduce` mean |
   median, `loss.scale_pooling`) or `depth_scale_loss` (`scale_target: depth`), beta in the paper's units,
   i.e. times `objects.scale` in metres; total = photometric + scale.
4. Adam step; lr from the schedule (1e-4, then 1e-5). In mode `full` the ObjectNet head joins the
   optimiser at `schedule.joint_start` (its feature extractor stays frozen and in eval mode); its outputs
   are then decoded every step with their autograd graph, so the photometric loss reaches the head through
   the pose L of every object that takes its own warp (with `object_warp: all`: every associated object,
   parked ones included; with `moving`: movers only), and the scale loss too when
   `loss.scale_detach_objects` is false.

Logged per step: the losses, lr, objects per frame, the scale med(D*)/med(D) over the batch (paper
Fig. 5) when the bags have depth ground truth, and the prediction's spread (`depth/log_std`, the std of
log depth, and `depth/saturated`, the share of disparities within 1e-3 of 0 or 1): a depth network that
collapses to a constant is reported on the console (`collapse_warning`). The networks' forwards run under
bf16 autocast when `run.precision` resolves to bf16; the disparity heads, pose construction and losses
always run in float32.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from ..geometry.cuboid import object_pose
from ..model.checkpoint import read_checkpoint
from ..model.networks import Models
from ..model.objects import ObjectOutputs
from ..model.precision import autocast
from ..selfsup.losses import init_anchor_loss, photometric_loss
from ..selfsup.motion import (
    cuboid_depth,
    cuboids_in_view,
    depth_scale_factor,
    depth_scale_loss,
    object_depth_loss,
    scale_loss,
    select_slots,
    static_test,
)
from . import distributed as dist_utils
from .augment import flip_boxes2d, mirror_pose
from .config import Schedule, TrainConfig
from .frame_cache import load_bag_store
from .loop import TrainingLoop
from .objects import FrameObjects, build_object_inputs
from .run import load_network, load_weights
from .visual import sample_panel
from .windows import WindowDataset, collate_windows, object_net_inputs

COLLAPSE_LOG_STD = 0.05  # a batch whose log depth varies less than this is (nearly) one constant depth
# ... or one whose disparities sit at the sigmoid's ends for more than this share. The demo's healthy full stage
# sits at 12-19 % (its sky, at max_depth); a joint stage that dug the facades as far as the sky reached 44 %, which
# the earlier 0.5 missed (docs/demo.md, the ObjectNet learning-rate trial)
COLLAPSE_SATURATED = 0.3


def depth_spread(disp: torch.Tensor, depth: torch.Tensor) -> dict[str, float]:
    """`depth/log_std` (std of log depth over the batch) and `depth/saturated` (share of disparities within
    1e-3 of 0 or 1): the two signs of a collapsed depth network, which median-scaled metrics hide."""
    d = disp.detach().float()
    return {
        "depth/log_std": float(torch.log(depth.detach().float()).std()),
        "depth/saturated": float(((d < 1e-3) | (d > 1 - 1e-3)).float().mean()),
    }


def collapse_warning(logs: dict[str, float], step: int, total: int) -> str | None:
    """A console warning when the prediction is nearly constant, or mostly at min_depth / max_depth (a run
    that digs everything far), after the first 5 % of training (every network starts nearly constant)."""
    if step < max(50, total // 20):
        return None
    std, sat = logs.get("depth/log_std", 1.0), logs.get("depth/saturated", 0.0)
    if std < COLLAPSE_LOG_STD:
        what = f"the depth prediction is nearly constant (std of log depth {std:.3f})"
    elif sat > COLLAPSE_SATURATED:
        what = (f"{100 * sat:.0f} % of disparities sit at the ends of the depth range (std of log depth "
                f"{std:.3f})")
    else:
        return None
    return f"step {step}: {what}: the depth network has collapsed; see docs/training.md 'Collapse'"


def depth_errors(depth: torch.Tensor, gt: torch.Tensor) -> dict[str, float]:
    """Mean per-image abs rel (unscaled and median-scaled) and d < 1.25 (median-scaled) at the network size,
    depth in (1e-3, 80) m, no crop: the learning curve of `objdepth train --val` on bags with depth."""
    from ..evaluation.depth import compute_errors

    rows = []
    for d, g in zip(depth.detach().float().cpu().numpy()[:, 0], gt.cpu().numpy()):
        m = np.isfinite(g) & (g > 1e-3) & (g < 80.0)
        if m.sum() < 10:
            continue
        gm, dm = g[m], d[m]
        scaled = np.clip(dm * np.median(gm) / np.median(dm), 1e-3, 80.0)
        rows.append((compute_errors(gm, np.clip(dm, 1e-3, 80.0))["abs_rel"], *(
            compute_errors(gm, scaled)[k] for k in ("abs_rel", "a1"))))
    if not rows:
        return {}
    mean = np.mean(rows, axis=0)
    return {"depth/abs_rel": float(mean[0]), "depth/abs_rel_median_scaled": float(mean[1]),
            "depth/a1_median_scaled": float(mean[2])}


def median_scale(depth: torch.Tensor, gt: torch.Tensor, max_depth: float = 80.0) -> float:
    """med(D*) / med(D) over every valid ground-truth pixel of the batch (paper Fig. 5); NaN without any."""
    d = depth.detach().float().reshape(gt.shape)
    valid = torch.isfinite(gt) & (gt > 1e-3) & (gt < max_depth)
    if not bool(valid.any()):
        return float("nan")
    return float(gt[valid].median() / d[valid].median())


def frame_ids(keys: torch.Tensor) -> list[tuple[int, int]]:
    """The (bag, frame) key of each image of a batch, from its `frames` tensor (..., 2)."""
    return [tuple(int(v) for v in k) for k in keys.reshape(-1, 2).tolist()]


def first_missing(ids: list[tuple[int, int]], present: dict) -> list[int]:
    """Index of the first image of every frame not in `present` (a frame twice in a batch: once)."""
    first = {k: i for i, k in reversed(list(enumerate(ids)))}
    return [i for k, i in first.items() if k not in present]


class FeatureCache:
    """ObjectNet's backbone features per frame, computed once: the backbone is frozen (and in eval mode) in
    depth training and sees every frame unflipped and un-jittered, so a frame's features never change. At
    640x192 the backbone is most of an object-mode step (12 passes a step for batch 4); with the cache a
    frame costs one pass per run. Up to `max_mb` of features are kept (float32); beyond that frames are
    computed at every visit."""

    def __init__(self, max_mb: float = 2048.0):
        self.max_bytes = max_mb * 2**20
        self.used = 0
        self.features: dict[tuple[int, int], torch.Tensor] = {}

    def __call__(self, net: nn.Module, images: torch.Tensor, keys: torch.Tensor, precision: str) -> torch.Tensor:
        """Features (B * F, C, h, w) of images (B * F, 3, H, W) whose frames are `keys` (B * F, 2)."""
        ids = frame_ids(keys)
        missing = first_missing(ids, self.features)
        fresh = {}
        if missing:
            with torch.no_grad(), autocast(precision, images.device):
                out = net.features(images[missing]).float()
            for j, i in enumerate(missing):
                fresh[ids[i]] = out[j]
                if self.used + out[j].numel() * 4 <= self.max_bytes:
                    self.features[ids[i]] = out[j]
                    self.used += out[j].numel() * 4
        return torch.stack([self.features.get(k, fresh.get(k)) for k in ids])


class DetectionCache:
    """ObjectNet's decoded detections per frame (unflipped, in the depth input's pixels) while its head is
    frozen: before `full`'s joint stage, and in the other object modes, a frame's detections never change,
    so decoding (NMS, rotation hill-climb) and the head run once per frame instead of 12 times a step.
    Cleared when the head starts training (`Trainer.before_step`)."""

    def __init__(self) -> None:
        self.frames: dict[tuple[int, int], FrameObjects] = {}

    def __call__(self, keys: torch.Tensor, decode: Callable[[list[int]], list[FrameObjects]]) -> list[FrameObjects]:
        """Detections of the images whose frames are `keys` (B * F, 2); `decode(indices)` gives those of the
        images at `indices` whose frames are not cached yet."""
        ids = frame_ids(keys)
        missing = first_missing(ids, self.frames)
        if missing:
            for i, fo in zip(missing, decode(missing)):
                self.frames[ids[i]] = fo
        return [self.frames[k] for k in ids]

    def clear(self) -> None:
        self.frames.clear()


class StepNetworks(nn.Module):
    """The network forwards of one step in one module, so that DDP wraps all trainable parts at once."""

    def __init__(self, models: Models, use_objectnet: bool, precision: str):
        super().__init__()
        self.models = models
        self.use_objectnet = use_objectnet
        self.precision = precision

    def forward(self, color_aug: torch.Tensor, object_features: torch.Tensor | None):
        """Disparities, T_t->s of both sources, and ObjectNet's head on the (cached) backbone features."""
        m = self.models
        target = color_aug[:, 1]
        with autocast(self.precision, color_aug.device):
            disps = m.depth(target)
            T_prev = m.pose.target_to_source(target, color_aug[:, 0], source_is_later=False)
            T_next = m.pose.target_to_source(target, color_aug[:, 2], source_is_later=True)
            objects = None
            if self.use_objectnet and object_features is not None:
                objects = m.objects.from_features(object_features)
        disps = [d.float() for d in disps]
        T = torch.stack([T_prev, T_next], 1).float()
        return disps, T, objects


class Trainer(TrainingLoop):
    """`objdepth train`: windows, the three networks, Adam, the paper's schedule and modes."""

    name = "train"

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
        data_cfg = replace(config.data, size=tuple(self.model_cfg.input_size))
        self.cfg = config = replace(config, data=data_cfg)

        def stores(paths: list[str], size: tuple[int, int] = data_cfg.size) -> list:
            return [load_bag_store(b, size, data_cfg.cache_dir, data_cfg.max_memory_mb) for b in paths]

        # ObjectNet at its own input size sees frames decoded at that size, not the depth input enlarged
        obj_size = tuple(self.model_cfg.objects_input_size)
        own_size = config.uses_objects and config.objects.source == "objectnet" and obj_size != data_cfg.size

        def object_stores(paths: list[str]) -> list | None:
            return stores(paths, obj_size) if own_size else None

        self.dataset = WindowDataset(stores(bags), data_cfg, config.augment, config.run.seed, object_stores(bags))
        if config.uses_objects and not self.dataset.has_objects:
            raise ValueError(
                f"mode '{config.mode}' needs instance masks and object boxes in every bag (topics /camera/instances "
                "and /gt/objects); use --mode baseline for bags without them"
            )
        if val_bags:
            no_aug = replace(config.augment, enabled=False)
            self.val = WindowDataset(stores(val_bags), data_cfg, no_aug, config.run.seed, object_stores(val_bags))
        self.collate = collate_windows
        self.batch_size = config.optim.batch_size
        self.steps_per_epoch = max(1, len(self.dataset) // self.batch_size)
        self.schedule = Schedule.build(config, self.steps_per_epoch, steps)
        self.total_steps = self.schedule.total
        self.models = self.build_networks()
        if config.init and not resume:
            self._load_init(config.init)
        if config.uses_objects and config.loss.object_depth_weight > 0 and not self.object_depth_on:
            self.warn(f"loss.object_depth_weight {config.loss.object_depth_weight:g} is off: this run starts from "
                      "scratch, where the box depth on the movers made the depth run away "
                      "(loss.object_depth_from_scratch: true applies it anyway; docs/training.md)")
        self.anchor_depth = self._anchor_network()
        self.use_objectnet = config.uses_objects and config.objects.source == "objectnet"
        if self.use_objectnet:
            self._load_pretrained_objects()
        self.joint = False
        self.optimizer = self._make_optimizer(joint=False)
        self.precision = self.choose_precision(config.run.precision)
        self.feature_cache, self.val_feature_cache = FeatureCache(), FeatureCache()  # frames of train / val bags
        self.detection_cache, self.val_detection_cache = DetectionCache(), DetectionCache()
        self.nets = StepNetworks(self.models, self.use_objectnet, self.precision)
        self.wrapped: nn.Module = self.nets
        self._wrapped_once = False

    # -- setup ------------------------------------------------------------------------------------------

    def fresh_networks(self) -> tuple[str, ...]:
        """DepthNet and PoseNet, unless `init` starts them from another run (ObjectNet always comes from its
        pretraining checkpoint, or is not used)."""
        return () if self.cfg.init else super().fresh_networks()

    def _load_init(self, path: str) -> None:
        """DepthNet and PoseNet weights from another run's checkpoint (`init`); their outputs take this run's
        depth range and translation scale (in the object modes 1 / objects.scale times the baseline's)."""
        load_weights(self.models, read_checkpoint(path), ("depth", "pose"))
        self.warn(f"DepthNet and PoseNet start from {path}")

    def _anchor_network(self) -> nn.Module | None:
        """The frozen DepthNet of `init` that loss.init_anchor_weight's term holds the depth near; None without
        the weight or without `init`. Read from the checkpoint, not copied from the live network, so that a
        resumed run anchors to the same start."""
        weight = self.cfg.loss.init_anchor_weight
        if not weight > 0:
            return None
        if not self.cfg.init:  # said in the object modes, whose box-depth term it guards; a baseline has neither
            if self.cfg.uses_objects:
                self.warn(f"loss.init_anchor_weight {weight:g} is off: it holds the depth near the run this one "
                          "starts from, and there is none (give --init)")
            return None
        net = copy.deepcopy(self.models.depth)
        load_network(net, read_checkpoint(self.cfg.init), "depth")
        for p in net.parameters():
            p.requires_grad_(False)
        return net.eval()

    @property
    def object_depth_on(self) -> bool:
        """Whether loss.object_depth_weight's term (the warped objects' pixels toward their boxes) applies: with a
        weight, and when DepthNet starts from a trained run (`init`) or `loss.object_depth_from_scratch` says so."""
        loss = self.cfg.loss
        return loss.object_depth_weight > 0 and bool(self.cfg.init or loss.object_depth_from_scratch)

    def _load_pretrained_objects(self) -> None:
        path = self.cfg.objects.pretrained
        if path is None:
            raise ValueError(
                f"mode '{self.cfg.mode}' uses ObjectNet detections: give a pretrained ObjectNet with "
                "--objects-checkpoint (from `objdepth train-objects`) or objects.pretrained in the config, "
                "or set objects.source: gt to use the ground-truth boxes"
            )
        payload = read_checkpoint(path)
        load_weights(self.models, payload, ("objects",))
        self.models.objects.anchors.require_fitted()
        self.warn(f"ObjectNet starts from {path}")

    def _trainable(self, joint: bool) -> list[list[nn.Parameter]]:
        m = self.models
        for p in m.objects.parameters():
            p.requires_grad_(False)
        groups = [list(m.depth.parameters()) + list(m.pose.parameters())]
        if joint:
            head = list(m.objects.head.parameters())
            for p in head:
                p.requires_grad_(True)
            groups.append(head)
        return groups

    def _param_groups(self, joint: bool) -> list[dict[str, Any]]:
        """Depth + pose at the schedule's lr, then (joint stage) the ObjectNet head at `optim.head_lr_scale` x it."""
        scales = [1.0, self.cfg.optim.head_lr_scale]
        return [{"params": g, "lr_scale": k} for g, k in zip(self._trainable(joint), scales)]

    def _make_optimizer(self, joint: bool) -> torch.optim.Optimizer:
        o = self.cfg.optim
        return torch.optim.Adam(self._param_groups(joint), lr=o.lr, weight_decay=o.weight_decay)

    def before_step(self) -> None:
        """Enter the joint stage when the schedule says so (mode full); (re)wrap for DDP when needed."""
        joint = self.cfg.joint and self.schedule.joint_at(self.step)
        if joint and not self.joint:
            head = self._param_groups(True)[1]
            head["lr"] = head["lr_scale"] * self.optimizer.param_groups[0]["lr"]
            self.optimizer.add_param_group(head)
            self.joint = True
            self.detection_cache.clear()
            self.val_detection_cache.clear()
            self._wrapped_once = False
        if not self._wrapped_once:
            self.wrapped = dist_utils.wrap(self.nets, self.dist, find_unused=self.use_objectnet)
            self._wrapped_once = True

    def state_extra(self) -> dict[str, Any]:
        return {"mode": self.cfg.mode, "joint": self.joint}

    def restore_extra(self, state: dict[str, Any]) -> None:
        if state.get("mode") != self.cfg.mode:
            raise ValueError(f"{self.run_dir.last} was trained in mode '{state.get('mode')}', not '{self.cfg.mode}'")
        if state["joint"]:
            self.joint = True
            self.optimizer = self._make_optimizer(joint=True)

    # -- one step ---------------------------------------------------------------------------------------

    def _decode(self, out: ObjectOutputs, Ks: torch.Tensor, size: tuple[int, int]) -> list[FrameObjects]:
        """ObjectNet outputs of N images -> N unflipped FrameObjects in the pixels of the depth input (`size`,
        width x height: where the instance masks and the warps live), with intrinsics Ks (N, 3, 3)."""
        dets = self.models.objects.decode(out, Ks, image_size=size)
        return [FrameObjects(object_pose(d.center.float(), d.rotation_y.float()), d.box2d.float(), d.size.float(),
                             d.score.float()) for d in dets]

    @staticmethod
    def _frame_intrinsics(batch: dict) -> torch.Tensor:
        """The unflipped K of each of the B * F frames of a batch (B * F, 3, 3), as ObjectNet sees them."""
        _, K = object_net_inputs(batch)
        B, F_ = batch["color"].shape[:2]
        return K[:, None].expand(B, F_, 3, 3).reshape(B * F_, 3, 3)

    def _frozen_detections(self, batch: dict, train: bool) -> list[FrameObjects]:
        """Detections of the B * F frames of a batch while the head is frozen: decoded once per frame."""
        H, W = batch["color"].shape[-2:]
        features = self.feature_cache if train else self.val_feature_cache
        obj = self.models.objects
        keys = batch["frames"].reshape(-1, 2)

        def decode(missing: list[int]) -> list[FrameObjects]:
            feats = features(obj, self._object_images(batch)[missing], keys[missing], self.precision)
            with torch.no_grad():
                with autocast(self.precision, feats.device):
                    out = obj.from_features(feats)
                return self._decode(out, self._frame_intrinsics(batch)[missing], (W, H))

        return (self.detection_cache if train else self.val_detection_cache)(keys, decode)

    def _detections(self, out: ObjectOutputs | None, batch: dict, train: bool) -> list[list[FrameObjects]]:
        """FrameObjects of the 3 frames per window in the (flipped) view of the depth input: from the head's
        outputs `out` (joint stage: they carry its gradients), else from the frozen head's cache."""
        B, F_, _, H, W = batch["color"].shape
        if out is None:
            flat = self._frozen_detections(batch, train)
        else:
            flat = self._decode(out, self._frame_intrinsics(batch), (W, H))
        frames: list[list[FrameObjects]] = []
        for b in range(B):
            row = []
            for f in range(F_):
                d = flat[b * F_ + f]
                if bool(batch["flipped"][b]):
                    d = FrameObjects(mirror_pose(d.pose), flip_boxes2d(d.box2d, W), d.size, d.score)
                row.append(d)
            frames.append(row)
        return frames

    def _object_images(self, batch: dict) -> torch.Tensor:
        images, _ = object_net_inputs(batch)
        B, F_, C, H, W = images.shape
        w_in, h_in = self.models.objects.input_size
        x = images.reshape(B * F_, C, H, W)
        if (w_in, h_in) != (W, H):
            x = functional.interpolate(x, size=(h_in, w_in), mode="bilinear", align_corners=False, antialias=True)
        return x

    def compute(self, batch: dict, train: bool = True) -> tuple[torch.Tensor, dict[str, float], dict]:
        """Loss, scalar logs and scale-0 maps of one batch (forward only; the caller steps)."""
        cfg = self.cfg
        color = batch["color"]
        obj_in = None
        if self.use_objectnet and self.joint:  # the head trains: its outputs on every frame, every step
            cache = self.feature_cache if train else self.val_feature_cache
            obj_in = cache(self.models.objects, self._object_images(batch), batch["frames"], self.precision)
        net = self.wrapped if train else self.nets
        disps, T, detected = net(batch["color_aug"], obj_in)
        depths = [self.models.depth.to_depth(d) for d in disps]
        target, sources = color[:, 1], color[:, [0, 2]]
        K = batch["K"]
        logs: dict[str, float] = {}
        objs = None
        if cfg.uses_objects:
            if self.use_objectnet:
                frames = self._detections(detected, batch, train)
            else:
                frames = [[FrameObjects.from_boxes(fr) for fr in win] for win in batch["boxes"]]
            objs = build_object_inputs(frames, batch["instances"], cfg.objects.max_objects,
                                       cfg.objects.min_mask_fraction, association=cfg.objects.association,
                                       min_score=cfg.objects.association_min_score)
            logs.update({f"objects/{k}": v for k, v in objs.counts.items()})
        pcfg = cfg.loss.photometric if train else replace(cfg.loss.photometric, identity_noise=0.0)
        static = None
        if objs is not None and (cfg.uses_scale_loss or cfg.loss.object_warp == "moving"):
            st = cfg.static_test_config()
            static = torch.stack([
                static_test(target, sources[:, j], depths[0].detach(), K, T[:, j].detach(), objs.L_t.detach(),
                            objs.L_s[:, j].detach(), objs.valid[:, j], objs.slot_map, st).static
                for j in range(2)
            ], 1)
        if objs is None:
            photo = photometric_loss(target, sources, depths, K, T, config=replace(pcfg, use_objects=False),
                                     disps=disps)
        else:
            warped = objs.valid & ~static if cfg.loss.object_warp == "moving" else objs.valid
            photo = photometric_loss(target, sources, depths, K, T, objs.L_t, objs.L_s, warped, objs.slot_map,
                                     config=pcfg, disps=disps)
        total = photo.total
        box_depth = None  # where each object pixel's ray enters its box: once, for the scale loss and the movers
        movers_depth = self.object_depth_on
        if objs is not None and (movers_depth or
                                 (cfg.uses_scale_loss and cfg.loss.scale_target == "depth")):
            box_depth = cuboid_depth(objs.L_t.detach(), objs.size, K, objs.slot_map)
            if cfg.loss.box_depth_in_view:  # boxes the image border cuts give no depth target
                H, W = objs.slot_map.shape[-2:]
                in_view = cuboids_in_view(objs.L_t.detach(), objs.size, K, H, W)
                box_depth = torch.where(select_slots(objs.slot_map, in_view)[:, None] > 0, box_depth, torch.nan)
        held = torch.ones_like(depths[0], dtype=torch.bool)  # the pixels without a box-depth target
        if objs is not None and movers_depth:  # the warped objects' pixels, toward their boxes
            on_movers = (select_slots(objs.slot_map, warped.any(1)) > 0)[:, None]
            movers_target = torch.where(on_movers, box_depth, torch.nan)
            od = object_depth_loss(depths[0], movers_target, cfg.loss.object_depth_weight)
            total = total + od
            logs["loss/object_depth"] = float(od.detach())
            held = ~torch.isfinite(movers_target)
        if self.anchor_depth is not None:  # everything else near where the --init run put it
            with torch.no_grad(), autocast(self.precision, color.device):
                start_disp = self.anchor_depth(batch["color_aug"][:, 1])[0]
            reference = self.models.depth.to_depth(start_disp.float())
            anchor = init_anchor_loss(depths[0], reference, held, cfg.loss.init_anchor_margin,
                                      cfg.loss.init_anchor_weight)
            total = total + anchor
            logs["loss/init_anchor"] = float(anchor.detach())
        logs.update(depth_spread(disps[0], depths[0]))
        logs["loss/appearance"] = float(photo.parts["appearance"].detach())
        logs["loss/smoothness"] = float(photo.parts["smoothness"].detach())
        if objs is not None and cfg.uses_scale_loss:
            weight = cfg.loss.scale_weight * cfg.objects.scale
            if cfg.loss.scale_target == "depth":
                slots = objs.slot_map if cfg.loss.scale_objects == "all" else select_slots(objs.slot_map,
                                                                                            static.all(1))
                k, n = depth_scale_factor(depths[0], box_depth, slots, objs.L_t.shape[1],
                                          cfg.loss.static_test.min_pixels)
                sl = (depth_scale_loss(depths[0], T[..., :3, 3], k, weight, cfg.loss.scale_push) if n
                      else (depths[0] * 0.0).sum())
                logs["scale/depth_factor"] = float(k)
            else:
                L_t = objs.L_t[:, None].expand_as(objs.L_s)
                sl = scale_loss(T, L_t, objs.L_s, static, weight=weight, pooling=cfg.loss.scale_pooling,
                                target=cfg.loss.scale_target, reduce=cfg.loss.scale_reduce,
                                detach_objects=cfg.loss.scale_detach_objects)
            total = total + sl
            logs["loss/scale"] = float(sl.detach())
        if static is not None:
            logs["objects/static"] = float(static.float().sum() / max(1, static.shape[0] * 2))
        logs["loss/total"] = float(total.detach())
        if "depth" in batch:
            logs["scale/median_ratio"] = median_scale(depths[0], batch["depth"])
        if "T_gt" in batch:
            t_pred = torch.linalg.vector_norm(T[..., :3, 3].detach(), dim=-1)
            t_gt = torch.linalg.vector_norm(batch["T_gt"][..., :3, 3], dim=-1)
            logs["scale/translation_ratio"] = float(t_gt.sum() / t_pred.sum().clamp(min=1e-9))
        visuals = {"target": target, "disp": disps[0].detach(), "synth": photo.synthesized, "error": photo.min_loss}
        return total, logs, visuals

    def train_step(self, batch: dict) -> dict[str, float]:
        lr = self.schedule.lr_at(self.step)
        for g in self.optimizer.param_groups:
            g["lr"] = lr * g.setdefault("lr_scale", 1.0)  # checkpoints from before head_lr_scale: 1
        self.models.depth.train()
        self.models.pose.train()
        self.models.objects.eval()
        total, logs, visuals = self.compute(batch)
        if not torch.isfinite(total):
            raise FloatingPointError(
                f"loss is {float(total)} at step {self.step}; lower optim.lr or use run.precision fp32"
            )
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        logs["lr"] = lr
        self._last_visuals = visuals
        if self.step % self.log_every == 0 and self.dist.is_main:
            warning = collapse_warning(logs, self.step, self.total_steps)
            if warning:
                self.warn(warning)
        return logs

    # -- validation -------------------------------------------------------------------------------------

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        assert self.val is not None
        self.models.eval()
        bs = self.cfg.optim.batch_size
        n = min(len(self.val), self.cfg.run.val_batches * bs)
        idx = np.linspace(0, len(self.val) - 1, n).round().astype(int).tolist() if n else []
        sums: dict[str, float] = {}
        count = 0
        for start in range(0, len(idx), bs):
            batch = self.to_device(collate_windows([self.val[i] for i in idx[start : start + bs]]))
            _, logs, visuals = self.compute(batch, train=False)
            if "depth" in batch:
                logs.update(depth_errors(self.models.depth.to_depth(visuals["disp"]), batch["depth"]))
            for k, v in logs.items():
                if math.isfinite(v):
                    sums[k] = sums.get(k, 0.0) + v
            count += 1
        return {f"val/{k}": v / max(1, count) for k, v in sums.items()}

    def sample_image(self) -> np.ndarray | None:
        return None if self._last_visuals is None else sample_panel(self._last_visuals)


def train(config: TrainConfig, bags: list[str], out: str | Path, **kwargs) -> int:
    """Run `objdepth train`; see `Trainer` for the keyword arguments."""
    trainer = Trainer(config, bags, out, **kwargs)
    try:
        return trainer.run()
    finally:
        dist_utils.cleanup()
