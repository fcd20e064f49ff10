"""`--lr` of `objdepth train` (optim.lr) and `objdepth train-objects` (pretrain.lr): it sets the command's own
learning rate and nothing else, is checked, and a resumed run refuses another one."""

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
