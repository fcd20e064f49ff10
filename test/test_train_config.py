"""Training config: the shipped YAMLs load, unknown keys fail, the schedule converts epochs to steps."""

from __future__ import annotations

from pathlib import Path

import pytest

from objdepth_ros.train.config import Schedule, TrainConfig

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, size, lr, min_depth, pose_scale", [
    ("train_kitti.yaml", (640, 192), 1e-4, 0.1, 0.01),  # the paper / Monodepth2
    ("train_synth_cpu.yaml", (320, 96), 5e-4, 5.0, 0.5),  # lite, with the paper's object scaling as overrides
])
def test_shipped_configs_load_with_their_model(name, size, lr, min_depth, pose_scale):
    cfg = TrainConfig.from_yaml(ROOT / "config" / name)
    model = cfg.model_config()
    assert model.input_size == size and model.min_depth == min_depth and model.pose.output_scale == pose_scale
    assert cfg.mode == "full" and cfg.uses_objects and cfg.uses_scale_loss and cfg.joint
    assert cfg.optim.lr == lr and cfg.optim.lr_factor == 0.1
    assert cfg.loss.scale_weight == 0.05 and cfg.loss.photometric.ssim_weight == 0.85
    assert (cfg.augment.brightness, cfg.augment.contrast, cfg.augment.saturation, cfg.augment.hue) == (
        0.2, 0.2, 0.2, 0.1)


def test_kitti_schedule_is_the_papers_20_epochs_with_the_last_5_joint():
    cfg = TrainConfig.from_yaml(ROOT / "config" / "train_kitti.yaml")
    s = Schedule.build(cfg, steps_per_epoch=100)
    assert (s.total, s.lr_drop, s.joint_start) == (2000, 1500, 1500)
    assert s.lr_at(1499) == pytest.approx(1e-4) and s.lr_at(1500) == pytest.approx(1e-5)
    assert not s.joint_at(1499) and s.joint_at(1500)
    quick = Schedule.build(cfg, steps_per_epoch=100, steps_override=40)  # --steps keeps the 3:1 split
    assert (quick.total, quick.lr_drop, quick.joint_start) == (40, 30, 30)


def test_model_overrides_merge_into_nested_model_keys():
    cfg = TrainConfig.from_dict({"model": "model_lite.yaml", "model_overrides": {"pose": {"output_scale": 0.2}}})
    model = cfg.model_config()
    assert model.pose.output_scale == 0.2 and model.pose.width == 0.5  # the rest of `pose` stays lite
    bad = TrainConfig.from_dict({"model": "model_lite.yaml", "model_overrides": {"pose": {"scale": 1}}})
    with pytest.raises(ValueError, match="model_overrides.*pose.scale"):
        bad.model_config()


def test_modes_switch_the_papers_ablation_rows():
    rows = {m: TrainConfig.from_dict({"mode": m}) for m in ("baseline", "no-scale", "no-joint", "full")}
    assert [(c.uses_objects, c.uses_scale_loss, c.joint) for c in rows.values()] == [
        (False, False, False), (True, False, False), (True, True, False), (True, True, True)]


@pytest.mark.parametrize("data, message", [
    ({"optim": {"batchsize": 4}}, "unknown key.*optim.batchsize"),
    ({"mode": "fast"}, "mode must be one of"),
    ({"schedule": {"unit": "week"}}, "schedule.unit"),
    ({"schedule": {"length": 10, "lr_drop": 20}}, "lr_drop, joint_start in"),
    ({"run": {"precision": "fp16"}}, "run.precision"),
    ({"objects": {"source": "lidar"}}, "objects.source"),
    ({"data": {"min_translaton": 0.1}}, "unknown key.*data.min_translaton"),
    ({"loss": 3}, "'loss' must be a mapping"),
])
def test_bad_keys_and_values_say_what_is_wrong(data, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig.from_dict(data)


def test_yaml_errors_name_the_file(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("optim: {lr: [1,\n")
    with pytest.raises(ValueError, match="t.yaml is not valid YAML"):
        TrainConfig.from_yaml(p)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        TrainConfig.from_yaml(tmp_path / "missing.yaml")
    p.write_text("model: no_such_model.yaml\n")
    with pytest.raises(FileNotFoundError, match="no_such_model.yaml"):
        TrainConfig.from_yaml(p).model_config()
