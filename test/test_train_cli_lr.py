"""`--lr` of `objdepth train` (optim.lr) and `objdepth train-objects` (pretrain.lr): it sets the command's own
learning rate and nothing else, is checked, and a resumed run refuses another one. The same for
`train-objects --crop-width` (pretrain.crop_width)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from objdepth_ros.cli import main

CPU = str(Path(__file__).resolve().parents[1] / "config" / "train_synth_cpu.yaml")


def _printed(capsys, *argv: str) -> dict:
    capsys.readouterr()
    assert main([*argv, "--config", CPU, "--print-config"]) == 0
    return yaml.safe_load(capsys.readouterr().out)


@pytest.mark.parametrize(("command", "section", "other"), [("train", "optim", "pretrain"),
                                                           ("train-objects", "pretrain", "optim")])
def test_lr_sets_the_learning_rate_of_its_own_command_only(capsys, command, section, other):
    plain = _printed(capsys, command)
    given = _printed(capsys, command, "--lr", "0.0123")
    assert given[section]["lr"] == 0.0123 and plain[section]["lr"] != 0.0123
    assert given[other] == plain[other]
    given[section]["lr"] = plain[section]["lr"]
    assert given == plain  # nothing else moved


def test_a_learning_rate_that_is_not_positive_is_refused(capsys):
    assert main(["train-objects", "--config", CPU, "--print-config", "--lr", "0"]) == 1
    assert "optim.lr and pretrain.lr must be > 0" in capsys.readouterr().err


def test_a_resumed_run_refuses_another_learning_rate(tmp_path, capsys):
    run = tmp_path / "objnet"
    run.mkdir()
    saved = _printed(capsys, "train-objects", "--lr", "0.006")
    (run / "config.yaml").write_text(yaml.safe_dump(saved))
    assert main(["train-objects", "--out", str(run), "--resume", "--lr", "0.003", "--data", "x"]) == 1
    err = capsys.readouterr().err
    assert f"{run} was trained at lr 0.006; it cannot resume at --lr 0.003" in err


def test_crop_width_sets_pretrain_crop_width_only_is_checked_and_resume_refuses_another(tmp_path, capsys):
    plain = _printed(capsys, "train-objects")
    given = _printed(capsys, "train-objects", "--crop-width", "320")
    assert given["pretrain"]["crop_width"] == 320 and plain["pretrain"]["crop_width"] == 0
    given["pretrain"]["crop_width"] = 0
    assert given == plain
    assert main(["train-objects", "--config", CPU, "--print-config", "--crop-width", "300"]) == 1
    err = capsys.readouterr().err
    assert "pretrain.crop_width must be 0 or a multiple of 32 below ObjectNet's input width 640" in err
    run = tmp_path / "objnet"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(_printed(capsys, "train-objects", "--crop-width", "320")))
    assert main(["train-objects", "--out", str(run), "--resume", "--crop-width", "0", "--data", "x"]) == 1
    assert f"{run} was trained on crops 320 px wide (0: whole frames); it cannot resume at --crop-width 0" in \
        capsys.readouterr().err
