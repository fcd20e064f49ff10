"""ModelConfig: the one place where every network hyper-parameter is defined, with its default and meaning.

A YAML file (config/model_paper.yaml, config/model_lite.yaml) overrides any subset of the keys; unknown
keys are errors, so a typo never silently falls back to a default. The defaults are the paper's
architectures (ResNet18 DepthNet/PoseNet at 640x192, DenseNet121 M3D-RPN ObjectNet), with two deviations
that config/model_paper.yaml comments: `max_depth` 100 (Monodepth2's code; the paper writes [0.1, 80]) and
`pose.forward_init` 0.05 (the paper and Monodepth2 start PoseNet at ~0). The config is stored in every
checkpoint, which is how a checkpoint rebuilds its networks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config_io import dataclass_from_dict, read_yaml_mapping, to_plain

PRECISIONS = ("fp32", "bf16")  # the arithmetic a network runs in
PRECISION_CHOICES = ("auto", *PRECISIONS)  # what a config may say; auto: see model.precision.resolve_precision
# inference may also run in fp16 autocast (a GPU's fastest; training in fp16 would need loss scaling)
INFERENCE_PRECISIONS = (*PRECISIONS, "fp16")
INFERENCE_PRECISION_CHOICES = ("auto", *INFERENCE_PRECISIONS)
ENCODERS = ("resnet18", "resnet34")
DEPTH_ENCODINGS = ("linear", "log")  # ObjectNet's depth target: z - z_a (M3D-RPN) or log(z / z_a)
BOX_LOSS_MEANS = ("anchor", "object")  # objects.box_loss_mean: over foreground anchors (M3D-RPN) or objects


@dataclass
class DepthConfig:
    """DepthNet (Monodepth2): ResNet encoder + 4-stage up-sampling decoder with skips, sigmoid disparity."""

    encoder: str = "resnet18"  # resnet18 | resnet34
    width: float = 1.0  # channel multiplier of the encoder (1.0 = torchvision, loads ImageNet weights)
    decoder_channels: tuple[int, ...] = (16, 32, 64, 128, 256)  # decoder stages, full resolution first


@dataclass
class PoseConfig:
    """PoseNet (Monodepth2 'separate_resnet'): ResNet on 2 stacked frames, 6-DoF output."""

    encoder: str = "resnet18"  # resnet18 | resnet34
    width: float = 1.0  # channel multiplier of the encoder
    decoder_channels: int = 256  # channels of the squeeze and the two 3x3 convolutions
    rotation_scale: float = 0.01  # the raw axis-angle is multiplied by this (Monodepth2: 0.01)
    translation_scale: float = 0.01  # the raw translation is multiplied by this (Monodepth2: 0.01)
    forward_init: float = 0.05  # initial forward translation per frame, as a fraction of DepthNet's initial
    # depth (0: Monodepth2's ~zero start; 0.05 = 1 m per frame at 20 m, for forward-facing vehicle cameras)


@dataclass
class ObjectsConfig:
    """ObjectNet (M3D-RPN): DenseNet at stride 16, global + row-binned RPN head, 3D anchors."""

    input_size: tuple[int, int] | None = None  # (width, height) of its input; None = the depth input_size
    growth_rate: int = 32  # DenseNet growth rate (densenet121: 32)
    block_config: tuple[int, ...] = (6, 12, 24, 16)  # layers per dense block (densenet121)
    num_init_features: int = 64  # channels of the stem convolution
    bn_size: int = 4  # bottleneck width factor of the dense layers
    head_channels: int = 512  # channels of the RPN head's 3x3 convolution (both branches)
    bins: int = 32  # row bands of the depth-aware branch (capped at the input feature height, H / 16)
    classes: tuple[str, ...] = ("Car", "Pedestrian", "Cyclist")  # foreground classes; others are ignored
    anchor_min_height: float = 0.0625  # smallest anchor height, as a fraction of the input height
    anchor_max_height: float = 0.75  # largest anchor height, as a fraction of the input height
    anchor_count: int = 12  # anchor heights, spaced geometrically between min and max
    anchor_ratios: tuple[float, ...] = (0.5, 1.0, 1.5)  # anchor width / height
    anchor_subgrid: int = 1  # anchors shorter than anchor_subgrid_below sit at k x k places in each stride-16
    # cell (offsets of stride / k), each with its own outputs; 1 = M3D-RPN, one place per cell. A car 14 px
    # tall between two cell centres overlaps no stride-16 anchor by IoU 0.5 (docs/models.md)
    anchor_subgrid_below: float = 0.125  # a fraction of the input height (0.125 x 192 = 24 px, 1.5 strides)
    prior_iou: float = 0.2  # a label joins its best anchor's 3D prior pool above this (centred) IoU
    fg_iou: float = 0.5  # anchors with IoU >= this to a label are foreground, below are background
    best_iou: float = 0.35  # each label's best anchor is also foreground when its IoU >= this
    bg_iou: float | None = None  # not foreground, IoU with a label in [bg_iou, fg_iou): ignored, neither
    # foreground nor background (Faster R-CNN's RPN: 0.3). None = fg_iou, M3D-RPN's: every other anchor is
    # background, which at stride 16 teaches a 640x192 ObjectNet that a car 15 px tall is road (docs/models.md)
    box_samples: float = 0.2  # share of a picture's anchors drawn for the classification loss
    fg_fraction: float = 0.2  # share of those samples (and of the loss weight) given to foreground
    weight_2d: float = 1.0  # weight of the -log(IoU) 2D box loss
    weight_3d: float = 1.0  # weight of the smooth-L1 loss on the standardised 3D targets
    box_loss_mean: str = "anchor"  # the 2D and 3D box losses' mean: over foreground anchors (M3D-RPN), or
    # "object": each labelled object weighs alike, its anchors share its weight (a near car overlaps 10-20
    # anchors at IoU 0.5, a far one 1-2, so the anchor mean is mostly the near cars)
    depth_uncertainty: bool = False  # M3D-RPN: False. True: each anchor also predicts how far off its depth
    # is (a Laplace scale b, as GUPNet / MonoFlex); dz is learnt by the Laplace likelihood, and a detection's
    # score is p(class) * exp(-b in metres), so a box whose place is unsure ranks and publishes lower
    depth_encoding: str = "linear"  # M3D-RPN: linear, the depth target dz = z - z_a in metres. log: dz =
    # log(z / z_a), so that the loss weighs a depth's relative error alike near and far (docs/models.md)
    score_thresh: float = 0.75  # decode: keep detections scoring at least this
    nms_iou: float = 0.4  # decode: 2D non-maximum suppression IoU
    max_dets: int = 40  # decode: detections kept per image after NMS
    pre_nms: int = 3000  # decode: best-scoring anchors considered by NMS
    rotation_refine: bool = True  # decode: hill-climb rotation_y so that the projected cuboid's 2D box fits
    # the predicted 2D box (M3D-RPN's post-optimisation)


@dataclass
class ModelConfig:
    """All three networks and how they run."""

    input_size: tuple[int, int] = (640, 192)  # (width, height) of DepthNet/PoseNet input, multiples of 32
    min_depth: float = 0.1  # metres: depth at disparity 1
    max_depth: float = 100.0  # metres: depth at disparity 0 (Monodepth2's code; the paper 80; evaluation caps at 80)
    precision: str = "fp32"  # inference arithmetic: auto | fp32 | bf16 (autocast; auto: bf16 where native and faster)
    channels_last: bool = False  # run convolutions in channels-last (NHWC) memory format
    imagenet_weights: tuple[str, ...] = ()  # torchvision ImageNet files loaded into the encoders before training
    # (resnet18/34 -> DepthNet and PoseNet, densenet121 -> ObjectNet; routed by their keys; width 1.0 only)
    require_imagenet: bool = False  # training refuses to start a network from scratch that these files should
    # initialise (the paper starts from ImageNet; `--from-scratch` turns it off); inference ignores it
    depth: DepthConfig = field(default_factory=DepthConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)

    @property
    def objects_input_size(self) -> tuple[int, int]:
        return tuple(self.objects.input_size or self.input_size)

    def validate(self) -> ModelConfig:
        """Raise ValueError naming the key and the allowed values when a setting cannot work."""
        for name, (w, h) in (("input_size", self.input_size), ("objects.input_size", self.objects_input_size)):
            if w <= 0 or h <= 0 or w % 32 or h % 32:
                raise ValueError(f"{name} must be positive multiples of 32 (width, height), got {(w, h)}")
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if self.precision not in PRECISION_CHOICES:
            raise ValueError(f"precision must be one of {PRECISION_CHOICES}, got '{self.precision}'")
        for name, enc in (("depth.encoder", self.depth.encoder), ("pose.encoder", self.pose.encoder)):
            if enc not in ENCODERS:
                raise ValueError(f"{name} must be one of {ENCODERS}, got '{enc}'")
        if len(self.depth.decoder_channels) != 5:
            raise ValueError(f"depth.decoder_channels needs 5 entries, got {list(self.depth.decoder_channels)}")
        o = self.objects
        if not o.classes:
            raise ValueError("objects.classes must name at least one class")
        if o.anchor_count < 1 or not 0 < o.anchor_min_height <= o.anchor_max_height:
            raise ValueError("need objects.anchor_count >= 1 and 0 < anchor_min_height <= anchor_max_height")
        if not o.anchor_ratios or min(o.anchor_ratios) <= 0:
            raise ValueError(f"objects.anchor_ratios must be positive, got {list(o.anchor_ratios)}")
        if self.pose.rotation_scale <= 0 or self.pose.translation_scale <= 0:
            raise ValueError("pose.rotation_scale and pose.translation_scale must be positive")
        if not 0 <= self.pose.forward_init < 1:
            raise ValueError(f"pose.forward_init must be in [0, 1) (a fraction of the initial depth), got "
                             f"{self.pose.forward_init}")
        bg_iou = o.fg_iou if o.bg_iou is None else o.bg_iou
        if not 0 <= o.best_iou <= o.fg_iou <= 1 or not 0 <= bg_iou <= o.fg_iou:
            raise ValueError(f"need 0 <= objects.best_iou <= fg_iou <= 1 and 0 <= bg_iou <= fg_iou, got best_iou "
                             f"{o.best_iou}, fg_iou {o.fg_iou}, bg_iou {o.bg_iou}")
        if o.anchor_subgrid < 1 or not 0 <= o.anchor_subgrid_below <= 1:
            raise ValueError(f"objects.anchor_subgrid must be >= 1 and anchor_subgrid_below in [0, 1], got "
                             f"{o.anchor_subgrid} and {o.anchor_subgrid_below}")
        if o.box_loss_mean not in BOX_LOSS_MEANS:
            raise ValueError(f"objects.box_loss_mean must be one of {BOX_LOSS_MEANS}, got '{o.box_loss_mean}'")
        if o.bins < 1:
            raise ValueError(f"objects.bins must be >= 1, got {o.bins}")
        if o.depth_encoding not in DEPTH_ENCODINGS:
            raise ValueError(f"objects.depth_encoding must be one of {DEPTH_ENCODINGS}, got '{o.depth_encoding}'")
        if o.depth_encoding == "log" and o.depth_uncertainty:
            raise ValueError("objects.depth_uncertainty needs objects.depth_encoding linear (its scale b is in "
                             "metres); turn one of them off")
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of built-in types (lists, not tuples), for YAML and for checkpoints."""
        return to_plain(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> ModelConfig:
        return dataclass_from_dict(cls, _upgrade(data)).validate()

    @classmethod
    def from_yaml(cls, path: str | Path) -> ModelConfig:
        data = read_yaml_mapping(path, "model config")
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"model config {path}: {exc}") from exc


def _upgrade(data: dict[str, Any] | None) -> dict[str, Any] | None:
    """Checkpoints written before the split of `pose.output_scale` (one factor on rotation and translation)
    load with that factor on both, which is what they were trained with."""
    pose = (data or {}).get("pose")
    if isinstance(pose, dict) and "output_scale" in pose:
        pose = dict(pose)
        scale = pose.pop("output_scale")
        pose.setdefault("rotation_scale", scale)
        pose.setdefault("translation_scale", scale)
        data = {**data, "pose": pose}
    return data
