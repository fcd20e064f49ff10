"""ImageNet initialisation is never silent: a config with `model.require_imagenet` (config/train_kitti.yaml)
refuses to start without the torchvision files, in one line naming them, the cost, and `--from-scratch`;
every run logs whether each encoder starts from ImageNet or from scratch."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml
from test_model_backbones import _random_state, torchvision_resnet_keys
from test_train_helpers import TINY_MODEL, one_thread, tiny_config, write_drive

from objdepth_ros.cli import main
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer

ROOT = Path(__file__).resolve().parents[1]
KITTI = ROOT / "config" / "train_kitti.yaml"

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return str(write_drive(tmp_path_factory.mktemp("bags") / "tiny", 4))


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.mark.parametrize("command, needs", [("train", "resnet18"), ("train-objects", "densenet121")])
def test_the_paper_config_refuses_to_start_without_imagenet_weights(command, needs, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main([command, "--config", str(KITTI), "--data", str(tmp_path / "no_bag"), "--out", str(out)])
    line = _error_line(capsys)
    assert rc == 1 and not out.exists()  # refused before any bag is read or folder written
    assert f"torchvision-format {needs} state dict" in line and "--imagenet-weights" in line
    if command == "train":  # what training from scratch costs (Monodepth2 on KITTI)
        assert "abs rel 0.132 on KITTI from scratch against 0.115 from ImageNet" in line
    else:
        assert "M3D-RPN starts DenseNet121 from ImageNet" in line
    assert "--from-scratch" in line


def _tiny_yaml(tmp_path: Path, require: bool) -> Path:
    cfg = tiny_config("baseline", steps=1)
    cfg["model_overrides"] = {"require_imagenet": require}
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_from_scratch_is_the_explicit_escape_and_is_logged(drive, tmp_path, capsys):
    config = str(_tiny_yaml(tmp_path, require=True))
    assert main(["train", "--config", config, "--data", drive, "--out", str(tmp_path / "a"), "--no-progress"]) == 1
    assert "--from-scratch" in _error_line(capsys)
    rc = main(["train", "--config", config, "--data", drive, "--out", str(tmp_path / "b"), "--no-progress",
               "--from-scratch"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "DepthNet encoder starts from scratch" in out and "PoseNet encoder starts from scratch" in out
    saved = yaml.safe_load((tmp_path / "b" / "config.yaml").read_text())
    assert saved["model"]["require_imagenet"] is False  # the run records that it chose to start from scratch
    rc = main(["train", "--config", config, "--data", drive, "--out", str(tmp_path / "c"), "--from-scratch",
               "--imagenet-weights", str(tmp_path / "resnet18.pth")])
    assert rc == 1 and "contradict" in _error_line(capsys)


def test_every_config_logs_where_each_encoder_starts(drive, tmp_path, capsys):
    # no requirement: from scratch, logged
    Trainer(TrainConfig.from_dict(tiny_config("baseline")), [drive], tmp_path / "a", show_progress=False)
    out = capsys.readouterr().out
    assert "DepthNet encoder starts from scratch (no --imagenet-weights" in out and "PoseNet encoder" in out
    # a torchvision-format resnet18 file at the paper's width: both encoders start from it, and the
    # requirement is met
    path = tmp_path / "resnet18-f37072fd.pth"
    torch.save(_random_state(torchvision_resnet_keys((2, 2, 2, 2)), seed=1), path)
    model = {**TINY_MODEL, "depth": {"width": 1.0}, "pose": {"width": 1.0}, "imagenet_weights": [str(path)],
             "require_imagenet": True}
    trainer = Trainer(TrainConfig.from_dict({**tiny_config("baseline"), "model": model}), [drive], tmp_path / "b",
                      show_progress=False)
    out = capsys.readouterr().out
    assert "DepthNet encoder (resnet18) starts from ImageNet: loaded" in out
    assert "PoseNet encoder (resnet18) starts from ImageNet: loaded" in out
    state = torch.load(path)
    assert torch.equal(trainer.models.depth.encoder.layer1[0].conv1.weight.cpu(), state["layer1.0.conv1.weight"])


def test_an_init_run_or_a_resume_needs_no_imagenet_file(drive, tmp_path):
    base = tmp_path / "base"
    cfg = TrainConfig.from_dict(tiny_config("baseline", steps=1))
    assert Trainer(cfg, [drive], base, show_progress=False).run() == 0
    required = {**tiny_config("baseline", steps=1), "model_overrides": {"require_imagenet": True}}
    with pytest.raises(ValueError, match="--from-scratch"):
        Trainer(TrainConfig.from_dict(required), [drive], tmp_path / "x", show_progress=False)
    init = TrainConfig.from_dict({**required, "init": str(base / "checkpoints" / "last.pt")})
    Trainer(init, [drive], tmp_path / "y", show_progress=False)  # DepthNet and PoseNet come from the run
    Trainer(TrainConfig.from_dict(required), [drive], base, resume=True, show_progress=False)
