"""Checkpoints rebuild identical networks from the file alone; configs load from YAML with clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from test_model_anchors import K_IMAGE, random_cars
from test_model_networks import tiny

from objdepth_ros.model.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models

ROOT = Path(__file__).resolve().parents[1]


def _outputs(models, x):
    with torch.no_grad():
        o = models.objects(x)
        return [*models.depth(x), models.pose(x, x.flip(-1)).T, o.cls_logits, o.box2d, o.box3d]


def test_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    cfg = tiny(input_size=[128, 64])
    models = build_models(cfg)
    rng = np.random.default_rng(0)
    models.objects.anchors.fit_anchors([(random_cars(rng, 3), K_IMAGE, (256, 128)) for _ in range(10)])
    # move batch-norm statistics away from their initial values, so that they must be saved too
    models.train()
    with torch.no_grad():
        _outputs(models, torch.rand(2, 3, 64, 128))
    models.eval()
    x = torch.rand(1, 3, 64, 128)
    before = _outputs(models, x)
    path = save_checkpoint(tmp_path / "run" / "model.pt", models, extra={"step": 7, "note": "test"})
    assert sorted(p.name for p in path.parent.iterdir()) == ["model.pt"]  # no temporary file left
    loaded, meta = load_checkpoint(path)
    assert not loaded.training
    after = _outputs(loaded, x)
    for a, b in zip(before, after):
        assert torch.equal(a, b)
    assert meta["extra"] == {"step": 7, "note": "test"}
    assert meta["config"] == cfg.to_dict() and loaded.config == cfg
    assert meta["input_size"] == [128, 64] and meta["objects_input_size"] == [128, 64]
    assert torch.equal(meta["anchors"]["priors"], models.objects.anchors.priors) and meta["anchors"]["fitted"]
    dets = loaded.objects.decode(loaded.objects(x), K_IMAGE, (256, 128), score_thresh=0.0, max_dets=3)
    assert len(dets[0].objects) == 3  # decodable from the file alone: anchors travel with the weights


def test_missing_corrupt_and_foreign_files_are_explained(tmp_path):
    with pytest.raises(CheckpointError, match=r"checkpoint .*nothere\.pt does not exist"):
        load_checkpoint(tmp_path / "nothere.pt")
    path = save_checkpoint(tmp_path / "m.pt", build_models(tiny()))
    data = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt is corrupt or not a torch file"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match=r"other\.pt is not an objdepth_ros model checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    payload = torch.load(path, weights_only=True)
    payload["version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="format version 99"):
        load_checkpoint(tmp_path / "future.pt")
    payload["version"] = 1
    del payload["state_dict"]["pose"]["decoder.out.bias"]
    torch.save(payload, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="(?s)'pose' weights do not fit.*decoder.out.bias"):
        load_checkpoint(tmp_path / "partial.pt")


def test_extra_must_be_loadable_without_pickled_code(tmp_path):
    models = build_models(tiny())
    with pytest.raises(TypeError, match=r"extra\['stats'\]\[1\] is a ndarray"):
        save_checkpoint(tmp_path / "m.pt", models, extra={"stats": [1, np.zeros(2)]})
    assert not list(tmp_path.iterdir())
    extra = {"optimizer": {"state": {0: {"exp_avg": torch.ones(2)}}, "lr": 1e-4}, "rng": torch.zeros(3)}
    _, meta = load_checkpoint(save_checkpoint(tmp_path / "m.pt", models, extra=extra))
    assert torch.equal(meta["extra"]["optimizer"]["state"][0]["exp_avg"], torch.ones(2))


def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    models = build_models(tiny())
    path = save_checkpoint(tmp_path / "m.pt", models, extra={"step": 1})

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, models, extra={"step": 2})
    monkeypatch.undo()
    assert load_checkpoint(path)[1]["extra"] == {"step": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]


def test_config_files_and_errors(tmp_path):
    paper = ModelConfig.from_yaml(ROOT / "config" / "model_paper.yaml")
    assert paper == ModelConfig()  # the paper file states exactly the defaults
    lite = ModelConfig.from_yaml(ROOT / "config" / "model_lite.yaml")
    assert lite.input_size == (320, 96) and lite.objects_input_size == (320, 96) and lite.depth.width == 0.5
    assert ModelConfig.from_dict(lite.to_dict()) == lite
    bad = tmp_path / "bad.yaml"
    bad.write_text("depth:\n  widht: 0.5\n")
    with pytest.raises(ValueError, match=r"bad\.yaml: unknown key\(s\) depth\.widht"):
        ModelConfig.from_yaml(bad)
    bad.write_text("precision: fp16\n")
    with pytest.raises(ValueError, match="precision must be one of"):
        ModelConfig.from_yaml(bad)
    bad.write_text("input_size: [100, 64]\n")
    with pytest.raises(ValueError, match="multiples of 32"):
        ModelConfig.from_yaml(bad)
    with pytest.raises(FileNotFoundError, match="missing.yaml"):
        ModelConfig.from_yaml(tmp_path / "missing.yaml")
