"""config/train_kitti.yaml is the paper: every setting the paper states (Sec. III-IV), resolved the way a run
resolves it (`objdepth train --print-config`), against a table written from the paper's text; every key
written out in the file; each remaining deviation commented, and its paper value accepted by the same key."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from objdepth_ros.cli import main
from objdepth_ros.selfsup import association
from objdepth_ros.train.config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT / "config" / "train_kitti.yaml"

# (paper section, resolved key, value): what the paper states, in its words where they are short.
PAPER = [
    ("III-B Eq. 10: pe = alpha/2 (1 - SSIM) + (1 - alpha) L1, alpha", "loss.photometric.ssim_weight", 0.85),
    ("III-B Eq. 8: pixels of associated objects warped with L_s L_t^-1", "loss.photometric.use_objects", True),
    ("III-B Eq. 9: the min over the source views only", "loss.photometric.camera_candidates", False),
    ("III-C: Eq. 7 'can be applied to all the associated objects'", "loss.object_warp", "all"),
    ("III-C Eq. 13: score = IoU2D + D + alpha S, alpha = 0.5", "association.SHAPE_WEIGHT", 0.5),
    ("III-C: panoptic instance masks decide the object pixels (mask share of the 2D box)",
     "objects.min_mask_fraction", 0.2),
    ("III-D Eq. 16: tran(L_s^i (L_t^i)^-1) of the static objects", "loss.scale_target", "pose"),
    ("III-D Eq. 16: (1/N) sum_i, 'averaged over all static objects'", "loss.scale_reduce", "mean"),
    ("III-D Eq. 16: one target per T_t->s", "loss.scale_pooling", "pair"),
    ("III-D Eq. 17: L_final = L_photo + beta L_scale, beta = 0.05", "loss.scale_weight", 0.05),
    ("III-D Eq. 17: L_final differentiated as written (no stop-gradient)", "loss.scale_detach_objects", False),
    ("III-D / IV-A: the scale loss and the joint stage are on: the full method", "mode", "full"),
    ("IV-A: DepthNet depth from 1 / (a Disp + b), range starting at 0.1", "model.min_depth", 0.1),
    ("IV-A: ResNet18 encoder", "model.depth.encoder", "resnet18"),
    ("IV-A: ResNet18 at torchvision's width (ImageNet weights fit)", "model.depth.width", 1.0),
    ("IV-A: PoseNet similar to Zhou et al. / Monodepth2 (ResNet18)", "model.pose.encoder", "resnet18"),
    ("IV-A: pre-trained weights on ImageNet", "model.require_imagenet", True),
    ("IV-A: DenseNet121 ObjectNet, growth 32", "model.objects.growth_rate", 32),
    ("IV-A: DenseNet121 blocks", "model.objects.block_config", [6, 12, 24, 16]),
    ("IV-A: DenseNet121 stem", "model.objects.num_init_features", 64),
    ("IV-A: ObjectNet pretrained on KITTI object, its detections used", "objects.source", "objectnet"),
    ("IV-A: random horizontal flips", "augment.enabled", True),
    ("IV-A: brightness +-0.2", "augment.brightness", 0.2),
    ("IV-A: contrast +-0.2", "augment.contrast", 0.2),
    ("IV-A: saturation +-0.2", "augment.saturation", 0.2),
    ("IV-A: hue +-0.1 (Godard et al.)", "augment.hue", 0.1),
    ("IV-A: 15 + 5 epochs", "schedule.unit", "epoch"),
    ("IV-A: 15 + 5 epochs", "schedule.length", 20),
    ("IV-A: lr 0.0001, dropping to 0.00001 for the last 5 epochs", "schedule.lr_drop", 15),
    ("IV-A: lr 0.0001", "optim.lr", 1e-4),
    ("IV-A: ... drops to 0.00001", "optim.lr_factor", 0.1),
    ("IV-A: ObjectNet frozen for the first 15 epochs, fine-tuned in the last 5", "schedule.joint_start", 15),
    ("IV-A: fine-tuned together with DepthNet and PoseNet (same lr)", "optim.head_lr_scale", 1.0),
    ("IV-B: static frames removed", "data.min_translation", 0.05),
    ("IV-B: consecutive frames {I_t-1, I_t, I_t+1} (Sec. III-A)", "data.frame_step", 1),
    ("IV-C: batch size 6", "optim.batch_size", 6),
    ("IV-C: detected objects scaled with 0.02", "objects.scale", 0.02),
    ("IV-A: DepthNet and PoseNet train from ImageNet, not from another run", "init", None),
]

# (key, value in the file, the paper's value, why the file deviates is commented on the key's line or below)
DEVIATIONS = [
    ("model.max_depth", 100.0, 80.0),  # IV-A: [0.1, 80]; Monodepth2's code uses 100
    ("model.pose.forward_init", 0.05, 0.0),  # Monodepth2's ~zero start locked onto a sideways motion
    ("loss.photometric.mask_out_of_view", True, False),  # Monodepth2 lets out-of-view samples compete
    ("loss.static_test.two_sided", False, True),  # III-D "close enough", read two-sided
    ("loss.static_test.max_background_ratio", 3.0, None),  # not in the paper
    ("objects.association", "one_to_one", "best"),  # III-C: each target takes its best-scoring source
    ("objects.association_min_score", 1.75, 0.0),  # III-C: no threshold
]

# where a deviation's key and comment live: the model keys in config/model_paper.yaml
FILE_OF = {"model.max_depth": ROOT / "config" / "model_paper.yaml"}


def resolved(capsys) -> dict[str, Any]:
    """The configuration a run of config/train_kitti.yaml uses, as `objdepth train --print-config` prints it."""
    assert main(["train", "--config", str(KITTI), "--print-config"]) == 0
    return yaml.safe_load(capsys.readouterr().out)


def lookup(data: dict[str, Any], key: str) -> Any:
    if key.startswith("association."):
        return getattr(association, key.split(".", 1)[1])
    for part in key.split("."):
        data = data[part]
    return data


def leaves(data: dict[str, Any], prefix: str = "") -> set[str]:
    out = set()
    for k, v in data.items():
        out |= leaves(v, f"{prefix}{k}.") if isinstance(v, dict) and v else {prefix + k}
    return out


def test_done_when_of_issue_27():
    cfg = TrainConfig.from_yaml(KITTI)
    assert (cfg.loss.object_warp, cfg.loss.scale_target, cfg.loss.scale_reduce) == ("all", "pose", "mean")
    assert (cfg.loss.scale_weight, cfg.objects.scale, cfg.optim.batch_size) == (0.05, 0.02, 6)


@pytest.mark.parametrize("section, key, value", PAPER, ids=[f"{k}" for _, k, _ in PAPER])
def test_every_setting_the_paper_states(section, key, value, capsys):
    assert lookup(resolved(capsys), key) == value, section


def test_print_config_is_the_whole_resolved_configuration_and_loads_back(capsys):
    printed = resolved(capsys)
    cfg = TrainConfig.from_yaml(KITTI)
    assert printed["model"] == cfg.base_model_config().to_dict()  # the model config inlined
    again = TrainConfig.from_dict(printed)
    assert again.resolved_dict() == printed and again.model_config() == cfg.model_config()


def test_every_training_key_is_written_out_in_the_file():
    """No silent inheritance: each leaf of the resolved training config (but the model, which
    config/model_paper.yaml writes out, and `data.size`, which the model's input size sets) is in the file."""
    written = leaves(yaml.safe_load(KITTI.read_text()))
    defaults = TrainConfig.from_yaml(KITTI).to_dict()
    expected = {k for k in leaves(defaults) if not k.startswith(("model.", "model_overrides.")) and k not in (
        "model", "base_dir", "data.size")}
    assert expected - written == set()
    model_written = leaves(yaml.safe_load((ROOT / "config" / "model_paper.yaml").read_text()))
    model_keys = leaves(TrainConfig.from_yaml(KITTI).base_model_config().to_dict())
    assert model_keys - model_written == set()


@pytest.mark.parametrize("key, ours, paper", DEVIATIONS, ids=[k for k, _, _ in DEVIATIONS])
def test_each_deviation_is_commented_and_its_key_takes_the_papers_value(key, ours, paper, capsys):
    assert lookup(resolved(capsys), key) == ours
    text = FILE_OF.get(key, KITTI).read_text().splitlines()
    name = key.rsplit(".", 1)[1]
    at = next(i for i, line in enumerate(text) if line.strip().startswith(f"{name}:"))
    comment = " ".join(line.split("#", 1)[1] for line in text[at:at + 3] if "#" in line)
    assert "deviation" in comment.lower() or "deviation" in text[at - 1].lower(), (key, comment)
    # the paper's value is accepted by the same key
    data = yaml.safe_load(KITTI.read_text())
    if key.startswith("model."):
        node = data.setdefault("model_overrides", {})
        parts = key.split(".")[1:]
    else:
        node, parts = data, key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = paper
    cfg = TrainConfig.from_dict(data, base_dir=KITTI.parent)
    assert lookup({**cfg.to_dict(), "model": cfg.base_model_config().to_dict()}, key) == paper
