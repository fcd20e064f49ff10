"""Training configuration: the one place where every training key is defined, with its default and meaning.

A YAML file (config/train_kitti.yaml, config/train_synth_cpu.yaml) overrides any subset; unknown keys are
errors. The defaults follow the paper's schedule (Sec. IV-A: 20 epochs, lr 1e-4 dropping to 1e-5 for the
last 5, ObjectNet frozen for the first 15 and its head fine-tuned jointly in the last 5), but several are
not the paper's: batch 12 (Monodepth2; the paper 6), `loss.object_warp: moving`, `loss.scale_target:
centre`, `loss.scale_reduce: median` and the detached scale targets, which were measured better on the
CPU recipe's noisy detections (docs/training.md). config/train_kitti.yaml writes every key out with the
paper's values, and a comment with the reason wherever it keeps a deviation;
test/test_train_paper_config.py checks it against a table written from the paper.

Modes (the rows of the paper's Table II):

| mode       | objects in the warp | scale loss | ObjectNet head trained in the last stage |
| ---------- | ------------------- | ---------- | ---------------------------------------- |
| `baseline` | no (Monodepth2)     | no         | no                                       |
| `no-scale` | yes (their detected, fixed metric scale) | no | no                             |
| `no-joint` | yes                 | yes        | no (frozen throughout)                   |
| `full`     | yes                 | yes        | yes (not its feature extractor)          |
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..config_io import dataclass_from_dict, read_yaml_mapping, to_plain
from ..evaluation.detection import DIFFICULTIES
from ..model.config import PRECISION_CHOICES, ModelConfig
from ..resources import ResourceError, config_file
from ..selfsup.association import ASSOCIATIONS, MIN_SCORE
from ..selfsup.losses import PhotometricConfig
from ..selfsup.motion import SCALE_LOSS_WEIGHT, SCALE_PUSHES, SCALE_REDUCES, SCALE_TARGETS, StaticTestConfig
from .augment import AugmentConfig
from .modes import MODES, OBJECT_SOURCES
from .windows import WindowConfig

PRETRAIN_IGNORE = (*reversed(DIFFICULTIES), "none")  # KITTI difficulties (evaluation.detection), or none
UNITS = ("epoch", "step")


@dataclass
class ScheduleConfig:
    """Length and stage boundaries, in `unit`s (epochs or optimisation steps)."""

    unit: str = "epoch"  # epoch | step
    length: float = 20  # total training length
    lr_drop: float = 15  # from here the learning rate is lr * optim.lr_factor
    joint_start: float = 15  # mode `full`: from here the ObjectNet head trains with the photometric loss


@dataclass
class OptimConfig:
    lr: float = 1e-4  # Adam learning rate of DepthNet, PoseNet (and the ObjectNet head when joint)
    lr_factor: float = 0.1  # multiplier after schedule.lr_drop (1e-4 -> 1e-5)
    batch_size: int = 12  # global batch: split over DDP processes
    weight_decay: float = 0.0
    head_lr_scale: float = 1.0  # mode full, joint stage: the ObjectNet head learns at lr * this


@dataclass
class RunConfig:
    precision: str = "auto"  # auto | fp32 | bf16: autocast of the network forwards (losses stay float32);
    # auto: bf16 only where the hardware computes it natively and a probe finds it faster (model.precision)
    num_workers: int = 4  # DataLoader worker processes per rank
    seed: int = 0  # sampling, augmentation and initialisation
    threads: int = 0  # torch intra-op threads per process; 0 = torch's default
    log_every: int = 10  # steps between TensorBoard scalar writes
    image_every: int = 500  # steps between sample images (TensorBoard and RUN_DIR/samples/)
    checkpoint_every: int = 500  # steps between checkpoints (last.pt; best.pt when better)
    val_every: int = 500  # steps between validations (with --val bags)
    val_batches: int = 20  # batches per validation


@dataclass
class LossConfig:
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)
    static_test: StaticTestConfig = field(default_factory=StaticTestConfig)
    scale_weight: float = SCALE_LOSS_WEIGHT  # beta of the scale loss in the paper's units (paper 0.05)
    scale_pooling: str = "pair"  # pair: a target per (sample, source), the paper; batch: one scale per batch.
    # scale_target centre | pose only: depth has its own pooling (one factor per batch), so batch is refused there
    scale_target: str = "centre"  # what the static objects say the camera did: centre (c_s - R c_t), pose (the
    # paper's tran(L_s L_t^-1)); or depth: one factor k per batch from the boxes' depth against the predicted
    # depth on their pixels, every object, and the loss beta |log D - log(k D.detach())| on the log depth
    # (docs/training.md); scale_reduce, scale_pooling and scale_detach_objects then do not apply
    scale_reduce: str = "median"  # centre | pose: how the static objects' implied translations are pooled:
    # mean (the paper's (1/N) sum) or median (per axis: robust to a slow mover that passed the static test)
    scale_detach_objects: bool = True  # centre | pose: the scale target carries no gradient (the metric scale
    # flows detector -> camera only); false: the paper's L_final as written, so in `full`'s joint stage the
    # scale loss also reaches the ObjectNet head
    scale_push: str = "depth"  # scale_target depth only: depth (the loss moves the depth) or both (depth and
    # PoseNet's translation together, the direction the photometric loss is blind to; selfsup.motion.depth_scale_loss)
    scale_objects: str = "all"  # scale_target depth only: whose boxes give k. all: every detection (a box's depth
    # needs no static world); static: those the static test passes from both sources, the paper's "static objects"
    object_warp: str = "moving"  # moving: only objects the static test finds moving take their own warp;
    # all: every associated object (the paper's Eq. 7 "applied to all the associated objects"; exact for exact
    # boxes, and the path by which the joint stage reaches the head through parked cars too)
    object_depth_weight: float = 0.0  # not the paper's (0: no such term): weight of w |log D - log D_box| on the
    # pixels of the objects that take their own warp, D_box where the pixel's ray enters the detected cuboid.
    # A mover's depth is seen only through its motion relative to the camera, none for one at the ego speed;
    # the box gives it (selfsup.motion.object_depth_loss, docs/training.md)
    object_depth_from_scratch: bool = False  # false: that term only in runs whose DepthNet starts from a trained
    # run (`init`, the demo's fine-tuning). From scratch on detections it made the depth run away on 4 of 4 runs
    # (from step 0 and from the joint stage; docs/training.md "Table II's full runs at today's defaults")
    init_anchor_weight: float = 0.0  # not the paper's (0: no such term): runs that start from another (`init`)
    # add w mean max(0, |log D - log D_init| - init_anchor_margin) over the pixels without a box-depth target,
    # D_init the starting DepthNet's (frozen) depth of the same input. It holds the depth where the photometric
    # loss cannot (the sky, facades near infinity): with the box-depth term the fine-tuning's depth ran there to
    # max_depth (selfsup.losses.init_anchor_loss, docs/training.md "The box-depth run-away")
    init_anchor_margin: float = 0.25  # the free band of that hinge, in log depth (0.25: within 28 % of D_init)
    box_depth_in_view: bool = False  # not the paper's (false: every box): only boxes the image border does not
    # cut give depth targets, to the scale factor of `scale_target: depth` and to object_depth_weight's term.
    # ObjectNet places cut boxes too far, but DepthNet farther still: on validation drives worse (median-scaled
    # 0.162 against 0.138; selfsup.motion.cuboids_in_view, docs/training.md "Boxes cut by the image border")


@dataclass
class ObjectsTrainConfig:
    """Where object poses come from during depth training, and how detections meet the instance masks."""

    source: str = "objectnet"  # objectnet: detections (the paper); gt: ground-truth boxes (oracle)
    pretrained: str | None = None  # checkpoint from `objdepth train-objects` whose ObjectNet is loaded
    min_mask_fraction: float = 0.2  # a detection owns the instance covering >= this share of its 2D box
    max_objects: int = 16  # object slots per frame (highest scores first)
    scale: float = 0.02  # the paper's object scaling (Sec. IV-C), object modes only; see TrainConfig.model_config
    association: str = "one_to_one"  # one_to_one: greedy by descending score (selfsup.association); best: each
    # target takes its best-scoring source object, as the paper writes it (two targets may share one)
    association_min_score: float = MIN_SCORE  # pairs scoring below this stay unassociated (the paper: none, 0)


@dataclass
class PretrainConfig:
    """`objdepth train-objects`: supervised ObjectNet pretraining on the bags' ground-truth boxes."""

    steps: int = 50000  # M3D-RPN: 50k iterations per stage
    batch_size: int = 2
    optimizer: str = "sgd"  # sgd (M3D-RPN, momentum) | adamw (faster from scratch on short CPU budgets)
    lr: float = 0.004  # with polynomial decay (power 0.9), as M3D-RPN
    momentum: float = 0.9  # sgd only
    weight_decay: float = 5e-4
    flip_p: float = 0.5  # mirror augmentation (boxes mirrored with it)
    # beyond M3D-RPN: the `augment` section's colour jitter and camera appearance on the pretraining images
    # too (sim-to-real: a detector trained on rendered drives that must also work on a real camera)
    appearance: bool = False
    # beyond M3D-RPN: each training image is a random horizontal crop this many pixels wide (of the frames
    # decoded at ObjectNet's input size; a multiple of 32), K and boxes cut to match; 0 = whole frames. The
    # rows, which the depth-aware head bins, are all kept. Half the width is about half a step's time
    crop_width: int = 0
    ignore: str = "hard"  # labels failing this KITTI difficulty are ignore regions: hard | moderate | easy | none


@dataclass
class TrainConfig:
    model: Any = "model_paper.yaml"  # model config: path (relative to this file, else config/) or mapping
    model_overrides: dict = field(default_factory=dict)  # merged into the model config (nested keys), e.g. min_depth
    mode: str = "full"  # baseline | no-scale | no-joint | full (see the module docstring)
    data: WindowConfig = field(default_factory=WindowConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    objects: ObjectsTrainConfig = field(default_factory=ObjectsTrainConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    init: str | None = None  # checkpoint whose DepthNet and PoseNet start a new run, e.g. a baseline run to
    # fine-tune with objects (`objdepth train --init`): in the object modes its depth and translation come out
    # 1 / objects.scale times larger, the paper's "right scale to be 50" (docs/training.md)
    base_dir: str = "."  # folder the model path is resolved against (the YAML's folder)

    @property
    def uses_objects(self) -> bool:
        return self.mode != "baseline"

    @property
    def uses_scale_loss(self) -> bool:
        return self.mode in ("no-joint", "full")

    @property
    def joint(self) -> bool:
        return self.mode == "full"

    def model_config(self) -> ModelConfig:
        """The ModelConfig this run builds: `base_model_config()`, in the object modes with the paper's object
        scaling.

        The paper (Sec. IV-C): "To ease the numerical convergence of the network, we scale the detected
        objects with 0.02, which constrains the right scale to be 50." Scaling the object translations by
        s = `objects.scale` while the networks keep Monodepth2's units (depth in [0.1, 100], translation
        0.01 x the raw output) is the same as keeping the objects metric and dividing the networks' depth
        range and translation output scale by s (rotations untouched): every warp is then identical and
        the networks output metric depth and motion directly (test/test_train_config.py checks the warps).
        The scale loss, measured in metres here, is multiplied by s to stay the paper's loss in its units.
        """
        model = self.base_model_config()
        s = self.objects.scale
        if not self.uses_objects or s == 1.0:
            return model
        pose = replace(model.pose, translation_scale=model.pose.translation_scale / s)
        return replace(model, min_depth=model.min_depth / s, max_depth=model.max_depth / s, pose=pose).validate()

    def base_model_config(self) -> ModelConfig:
        """The ModelConfig named by `model` (path resolved against the YAML's folder, then `config/`), with
        `model_overrides` merged in: what the run folder's config.yaml stores."""
        if isinstance(self.model, dict):
            data = self.model
        else:
            p = Path(self.model)
            path = next((c for c in (p, Path(self.base_dir) / p) if c.is_file()), None)
            if path is None:
                try:
                    path = config_file(p.name)  # the installed share/objdepth_ros/config
                except ResourceError:
                    raise FileNotFoundError(
                        f"model config '{self.model}' not found (looked next to the training config and in the "
                        "installed config/)"
                    ) from None
            data = read_yaml_mapping(path, "model config")
        try:
            return ModelConfig.from_dict(_merge(data, self.model_overrides))
        except ValueError as exc:
            raise ValueError(f"model config '{self.model}' (with model_overrides): {exc}") from exc

    def static_test_config(self) -> StaticTestConfig:
        """`loss.static_test` with its pe weight resolved: `ssim_weight: null` follows the photometric loss's
        alpha, so that the test compares the errors the loss minimises."""
        st = self.loss.static_test
        return st if st.ssim_weight is not None else replace(st, ssim_weight=self.loss.photometric.ssim_weight)

    def resolved_dict(self) -> dict[str, Any]:
        """Every training key with the model config inlined (before the object scaling, which `model_config`
        applies): what RUN_DIR/config.yaml stores and `objdepth train --print-config` prints; loads back with
        `from_dict`."""
        out = {**self.to_dict(), "model": self.base_model_config().to_dict()}
        out.pop("base_dir", None)
        return out

    def validate(self) -> TrainConfig:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got '{self.mode}'")
        s = self.schedule
        if s.unit not in UNITS:
            raise ValueError(f"schedule.unit must be one of {UNITS}, got '{s.unit}'")
        if s.length <= 0 or not 0 <= s.lr_drop <= s.length or not 0 <= s.joint_start <= s.length:
            raise ValueError(f"need 0 < schedule.length and lr_drop, joint_start in [0, length]; got {s}")
        if not self.optim.head_lr_scale > 0:
            raise ValueError(f"optim.head_lr_scale must be > 0 (1: the head learns at optim.lr), "
                             f"got {self.optim.head_lr_scale}")
        if self.run.precision not in PRECISION_CHOICES:
            raise ValueError(f"run.precision must be one of {PRECISION_CHOICES}, got '{self.run.precision}'")
        if not 0 < self.objects.scale <= 1:
            raise ValueError(f"objects.scale must be in (0, 1] (the paper: 0.02), got {self.objects.scale}")
        if self.loss.object_warp not in ("moving", "all"):
            raise ValueError(f"loss.object_warp must be moving or all, got '{self.loss.object_warp}'")
        if not self.loss.object_depth_weight >= 0:
            raise ValueError(f"loss.object_depth_weight must be >= 0 (0: off, the paper), "
                             f"got {self.loss.object_depth_weight}")
        if not self.loss.init_anchor_weight >= 0:
            raise ValueError(f"loss.init_anchor_weight must be >= 0 (0: off, the paper), "
                             f"got {self.loss.init_anchor_weight}")
        if not self.loss.init_anchor_margin >= 0:
            raise ValueError(f"loss.init_anchor_margin must be >= 0 (log depth), got {self.loss.init_anchor_margin}")
        if self.loss.scale_target not in (*SCALE_TARGETS, "depth"):
            raise ValueError(f"loss.scale_target must be centre, pose or depth, got '{self.loss.scale_target}'")
        if self.loss.scale_reduce not in SCALE_REDUCES:
            raise ValueError(f"loss.scale_reduce must be one of {SCALE_REDUCES}, got '{self.loss.scale_reduce}'")
        if self.loss.scale_push not in SCALE_PUSHES:
            raise ValueError(f"loss.scale_push must be one of {SCALE_PUSHES}, got '{self.loss.scale_push}'")
        if self.loss.scale_objects not in ("all", "static"):
            raise ValueError(f"loss.scale_objects must be all or static, got '{self.loss.scale_objects}'")
        if self.loss.scale_pooling not in ("pair", "batch"):
            raise ValueError(f"loss.scale_pooling must be pair or batch, got '{self.loss.scale_pooling}'")
        if self.loss.scale_pooling == "batch" and self.loss.scale_target == "depth":
            raise ValueError("loss.scale_pooling: batch applies to scale_target centre or pose; scale_target depth "
                             "always pools one factor per batch (set scale_pooling: pair)")
        if self.objects.association not in ASSOCIATIONS:
            raise ValueError(f"objects.association must be one of {ASSOCIATIONS}, got '{self.objects.association}'")
        if self.mode == "baseline":
            _check_baseline_overrides(self.model_overrides)
        if self.objects.source not in OBJECT_SOURCES:
            raise ValueError(f"objects.source must be one of {OBJECT_SOURCES}, got '{self.objects.source}'")
        if crop := self.pretrain.crop_width:  # the model config is read only where a crop asks for it
            obj_w = self.model_config().objects_input_size[0]
            if not (crop > 0 and crop % 32 == 0 and crop < obj_w):
                raise ValueError(f"pretrain.crop_width must be 0 or a multiple of 32 below ObjectNet's input width "
                                 f"{obj_w}, got {crop}")
        if self.pretrain.optimizer not in ("sgd", "adamw"):
            raise ValueError(f"pretrain.optimizer must be sgd or adamw, got '{self.pretrain.optimizer}'")
        if self.pretrain.ignore not in PRETRAIN_IGNORE:
            raise ValueError(f"pretrain.ignore must be one of {PRETRAIN_IGNORE}, got '{self.pretrain.ignore}'")
        if not (self.optim.lr > 0 and self.pretrain.lr > 0):
            raise ValueError(f"optim.lr and pretrain.lr must be > 0 (--lr sets the one of the command), got "
                             f"{self.optim.lr:g} and {self.pretrain.lr:g}")
        if self.optim.batch_size < 1 or self.pretrain.batch_size < 1:
            raise ValueError("optim.batch_size and pretrain.batch_size must be >= 1")
        return self

    def to_dict(self) -> dict[str, Any]:
        return to_plain(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None, base_dir: str | Path = ".") -> TrainConfig:
        cfg = dataclass_from_dict(cls, data)
        cfg.base_dir = str(base_dir)
        return cfg.validate()

    @classmethod
    def from_yaml(cls, path: str | Path) -> TrainConfig:
        path = Path(path)
        data = read_yaml_mapping(path, "training config", see="config/train_*.yaml")
        try:
            return cls.from_dict(data, base_dir=path.resolve().parent)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"training config {path}: {exc}") from exc


@dataclass
class Schedule:
    """The schedule in optimisation steps: learning rate and training stage at any step."""

    total: int
    lr_drop: int
    joint_start: int
    lr: float
    lr_factor: float

    @classmethod
    def build(cls, cfg: TrainConfig, steps_per_epoch: int, steps_override: int | None = None) -> Schedule:
        """Convert epochs to steps; `steps_override` (--steps) rescales both boundaries proportionally."""
        s = cfg.schedule
        per = steps_per_epoch if s.unit == "epoch" else 1
        total = max(1, int(round(s.length * per)))
        drop, joint = s.lr_drop * per, s.joint_start * per
        if steps_override is not None:
            if steps_override < 1:
                raise ValueError(f"--steps must be >= 1, got {steps_override}")
            ratio = steps_override / total
            total, drop, joint = steps_override, drop * ratio, joint * ratio
        return cls(total, int(round(drop)), int(round(joint)), cfg.optim.lr, cfg.optim.lr_factor)

    def lr_at(self, step: int) -> float:
        return self.lr * (self.lr_factor if step >= self.lr_drop else 1.0)

    def joint_at(self, step: int) -> bool:
        return step >= self.joint_start


def _merge(base: dict, over: dict) -> dict:
    """`base` with `over` merged in, recursively for nested mappings."""
    out = dict(base)
    for k, v in (over or {}).items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out



OBJECT_SCALING_KEYS = ("min_depth", "max_depth", "pose.translation_scale", "pose.rotation_scale", "pose.output_scale")


def _check_baseline_overrides(overrides: dict) -> None:
    """`baseline` is plain Monodepth2: a depth floor or pose scaling in model_overrides is object-derived."""
    for key in OBJECT_SCALING_KEYS:
        node: Any = overrides or {}
        for part in key.split("."):
            node = node.get(part) if isinstance(node, dict) else None
        if node is not None:
            raise ValueError(
                f"mode 'baseline' trains with Monodepth2's depth range and pose scales, but model_overrides.{key} "
                f"is set ({node}); remove it (object modes get the paper's scaling from objects.scale)"
            )
