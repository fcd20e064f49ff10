"""Training config: the shipped YAMLs load, unknown keys fail, the schedule converts epochs to steps."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch

from objdepth_ros.train.config import Schedule, TrainConfig

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name, size, lr", [
    ("train_kitti.yaml", (640, 192), 1e-4),  # the paper / Monodepth2
    ("train_synth_cpu.yaml", (192, 64), 5e-4),  # lite
])
def test_shipped_configs_load_with_their_model(name, size, lr):
    cfg = TrainConfig.from_yaml(ROOT / "config" / name)
    model = cfg.model_config()
    # object modes: the paper's object scaling 0.02, expressed on the networks (depth range and translation / 0.02)
    assert model.input_size == size and cfg.objects.scale == 0.02
    assert (model.min_depth, model.max_depth) == pytest.approx((5.0, 5000.0))
    assert (model.pose.rotation_scale, model.pose.translation_scale) == pytest.approx((0.01, 0.5))
    # the same file in mode baseline: Monodepth2's settings, nothing object-derived
    base = replace(cfg, mode="baseline").validate().model_config()
    assert (base.min_depth, base.max_depth, base.pose.rotation_scale, base.pose.translation_scale) == pytest.approx(
        (0.1, 100.0, 0.01, 0.01))
    assert cfg.mode == "full" and cfg.uses_objects and cfg.uses_scale_loss and cfg.joint
    assert cfg.optim.lr == lr and cfg.optim.lr_factor == 0.1
    assert cfg.loss.scale_weight == (0.05 if name == "train_kitti.yaml" else 2.5)  # the CPU budget: 50x
    assert cfg.loss.photometric.ssim_weight == 0.85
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
    cfg = TrainConfig.from_dict({"model": "model_lite.yaml", "model_overrides": {"pose": {"decoder_channels": 64}}})
    model = cfg.model_config()
    assert model.pose.decoder_channels == 64 and model.pose.width == 0.5  # the rest of `pose` stays lite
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


@pytest.mark.parametrize("key, overrides", [
    ("min_depth", {"min_depth": 5.0}),
    ("pose.translation_scale", {"pose": {"translation_scale": 0.5}}),
    ("pose.output_scale", {"pose": {"output_scale": 0.5}}),
])
def test_baseline_refuses_object_derived_scaling_naming_the_key(key, overrides):
    with pytest.raises(ValueError, match=f"mode 'baseline'.*model_overrides.{key}"):
        TrainConfig.from_dict({"mode": "baseline", "model": "model_lite.yaml", "model_overrides": overrides})
    TrainConfig.from_dict({"mode": "full", "model": "model_lite.yaml", "model_overrides": overrides})  # allowed


def test_object_scaling_on_the_networks_equals_the_papers_scaled_objects():
    """Paper Sec. IV-C: objects x0.02, networks in Monodepth2 units. Here: objects metric, the networks' depth
    range and translation / 0.02. The object-aware warp, the camera warp and the scale loss (x0.02) agree."""
    from objdepth_ros.geometry.cuboid import object_pose
    from objdepth_ros.geometry.se3 import transform_from_parameters
    from objdepth_ros.model.depth import disp_to_depth
    from objdepth_ros.selfsup.motion import scale_loss
    from objdepth_ros.selfsup.warp import synthesize_view

    s = 0.02
    cfg = TrainConfig.from_dict({"mode": "full", "model": "model_lite.yaml"})
    paper, ours = replace(cfg, mode="baseline").model_config(), cfg.model_config()
    g = torch.Generator().manual_seed(0)
    dt = torch.float64
    disp = torch.rand(1, 1, 6, 8, generator=g, dtype=dt)
    raw = torch.randn(1, 6, generator=g, dtype=dt)  # PoseNet's raw output: axis-angle, translation

    def camera(m):
        return transform_from_parameters(raw[:, :3] * m.pose.rotation_scale, raw[:, 3:] * m.pose.translation_scale)

    def scaled(L, k):
        L = L.clone()
        L[..., :3, 3] *= k
        return L

    L_t = object_pose(torch.tensor([[[1.0, 0.5, 12.0]]], dtype=dt), torch.tensor([[0.3]], dtype=dt))
    L_s = object_pose(torch.tensor([[[1.4, 0.5, 11.0]]], dtype=dt), torch.tensor([[0.35]], dtype=dt))
    K = torch.tensor([[[6.0, 0, 4], [0, 6.0, 3], [0, 0, 1]]], dtype=dt)
    src = torch.rand(1, 3, 6, 8, generator=g, dtype=dt)
    slot = torch.zeros(1, 6, 8, dtype=torch.long)
    slot[0, 2:5, 3:6] = 1
    valid = torch.ones(1, 1, dtype=torch.bool)
    d_paper = disp_to_depth(disp, paper.min_depth, paper.max_depth)
    d_ours = disp_to_depth(disp, ours.min_depth, ours.max_depth)
    torch.testing.assert_close(d_ours, d_paper / s)
    a = synthesize_view(src, d_paper, K, camera(paper)[0:1], scaled(L_t, s), scaled(L_s, s), valid, slot)
    b = synthesize_view(src, d_ours, K, camera(ours)[0:1], L_t, L_s, valid, slot)
    torch.testing.assert_close(a.uv, b.uv)
    torch.testing.assert_close(camera(ours)[..., :3, :3], camera(paper)[..., :3, :3])  # rotations untouched
    static = torch.ones(1, 1, dtype=torch.bool)
    paper_loss = scale_loss(camera(paper), scaled(L_t, s), scaled(L_s, s), static, weight=0.05)
    our_loss = scale_loss(camera(ours), L_t, L_s, static, weight=0.05 * cfg.objects.scale)
    torch.testing.assert_close(our_loss, paper_loss)


def test_the_static_test_follows_the_photometric_alpha_unless_set():
    cfg = TrainConfig.from_dict({"loss": {"photometric": {"ssim_weight": 0.6}}})
    assert cfg.loss.static_test.ssim_weight is None and cfg.static_test_config().ssim_weight == 0.6
    own = TrainConfig.from_dict({"loss": {"photometric": {"ssim_weight": 0.6}, "static_test": {"ssim_weight": 0.8}}})
    assert own.static_test_config().ssim_weight == 0.8


@pytest.mark.parametrize("data, message", [
    ({"loss": {"scale_reduce": "trimmed"}}, "loss.scale_reduce must be one of"),
    ({"loss": {"scale_target": "depth", "scale_pooling": "batch"}}, "scale_target depth always pools"),
    ({"objects": {"association": "hungarian"}}, "objects.association must be one of"),
    ({"loss": {"scale_objects": "moving"}}, "loss.scale_objects must be all or static"),
])
def test_new_scale_and_association_keys_are_checked(data, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig.from_dict(data)
