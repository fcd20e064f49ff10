"""`loss.init_anchor_weight`: the hinge that holds a fine-tuning's depth near the run it started from.

The loss against hand-computed values (inside the margin no pull, beyond it the excess), and in the trainer:
the reference is the `init` checkpoint's DepthNet on the same input, also after --resume; the held pixels are
exactly those without a box-depth target; the term adds exactly its value; without `init` it is off, with a
warning."""

from __future__ import annotations

import math

import pytest
import torch
from test_train_helpers import one_thread, tiny_config, tiny_drive, tiny_objnet

import objdepth_ros.train.trainer as trainer_module
from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.precision import autocast
from objdepth_ros.selfsup.losses import init_anchor_loss
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer

F64 = torch.float64
_threads = pytest.fixture(scope="module", autouse=True)(one_thread)
drive = pytest.fixture(scope="module", name="drive")(tiny_drive)
objnet = pytest.fixture(scope="module", name="objnet")(tiny_objnet)


def test_the_hinge_pulls_only_beyond_the_margin_and_only_on_the_held_pixels():
    reference = torch.full((1, 1, 2, 2), 10.0, dtype=F64)
    # 20 m: |log 2| = 0.693 beyond a margin of 0.25; 11 m: log 1.1 = 0.095, inside; 2.5 m: |log 0.25| = 1.386
    depth = torch.tensor([[[[20.0, 11.0], [2.5, 40.0]]]], dtype=F64, requires_grad=True)
    mask = torch.tensor([[[[True, True], [True, False]]]])  # the 40 m pixel is not held
    loss = init_anchor_loss(depth, reference, mask, 0.25, 0.2)
    expected = 0.2 * ((math.log(2.0) - 0.25) + 0.0 + (math.log(4.0) - 0.25)) / 3
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-12)
    loss.backward()
    grad = depth.grad[0, 0]
    # d/dD of 0.2 / 3 * (|log D - log 10| - 0.25): +-0.2 / 3 / D beyond the margin, 0 inside it and off the mask
    assert float(grad[0, 0]) == pytest.approx(0.2 / 3 / 20.0, rel=1e-12)
    assert float(grad[1, 0]) == pytest.approx(-0.2 / 3 / 2.5, rel=1e-12)
    assert float(grad[0, 1]) == 0.0 and float(grad[1, 1]) == 0.0
    none = init_anchor_loss(depth, reference, torch.zeros_like(mask), 0.25, 0.2)
    assert float(none.detach()) == 0.0 and none.requires_grad
    assert float(init_anchor_loss(depth, reference, mask, 2.0, 0.2).detach()) == 0.0  # all inside a wide band


@pytest.mark.parametrize(("key", "message"), [
    ("init_anchor_weight", r"loss.init_anchor_weight must be >= 0 \(0: off, the paper\), got -1"),
    ("init_anchor_margin", r"loss.init_anchor_margin must be >= 0 \(log depth\), got -1"),
])
def test_the_anchor_keys_are_checked(key, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig.from_dict({"loss": {key: -1.0}}).validate()


def _config(objnet: str, init: str | None, **loss) -> TrainConfig:
    data = tiny_config("full", steps=2, loss={"object_warp": "all", "object_depth_weight": 0.5,
                                               "init_anchor_weight": 0.3, "init_anchor_margin": 0.0, **loss},
                       objects={"pretrained": objnet, "association": "best", "association_min_score": 0.0})
    data["init"] = init
    return TrainConfig.from_dict(data)


def _compute(trainer: Trainer) -> tuple[dict, float, dict]:
    batch = trainer.to_device(next(iter(trainer.loader())))
    trainer.before_step()
    trainer.models.eval()
    with torch.no_grad():
        total, logs, _ = trainer.compute(batch, train=False)
    return batch, float(total), logs


def test_the_anchor_holds_the_pixels_without_a_box_target_near_the_init_run(drive, objnet, tmp_path, monkeypatch):
    start = Trainer(_config(objnet, None, init_anchor_weight=0.0), [drive], tmp_path / "start", show_progress=False)
    init = str(save_checkpoint(tmp_path / "start.pt", start.models))
    seen: dict = {}
    real_anchor, real_depth_loss = trainer_module.init_anchor_loss, trainer_module.object_depth_loss

    def init_anchor_loss(depth, reference, mask, margin, weight):
        seen.update(depth=depth.clone(), reference=reference.clone(), mask=mask.clone())
        return real_anchor(depth, reference, mask, margin, weight)

    def object_depth_loss(depth, box_depth, weight):
        seen["box_depth"] = box_depth.clone()
        return real_depth_loss(depth, box_depth, weight)

    monkeypatch.setattr(trainer_module, "init_anchor_loss", init_anchor_loss)
    monkeypatch.setattr(trainer_module, "object_depth_loss", object_depth_loss)
    trainer = Trainer(_config(objnet, init), [drive], tmp_path / "run", show_progress=False)
    assert trainer.anchor_depth is not None
    assert not any(p.requires_grad for p in trainer.anchor_depth.parameters())
    trained = {id(p) for g in trainer.optimizer.param_groups for p in g["params"]}
    assert not any(id(p) in trained for p in trainer.anchor_depth.parameters())
    with torch.no_grad():  # the run moves away from its start: every weight of DepthNet a little
        for p in trainer.models.depth.parameters():
            p.mul_(1.05)
    batch, total, logs = _compute(trainer)
    # the reference is the init run's DepthNet on the same (augmented) input, not the live network, in the
    # run's arithmetic (bf16 autocast where the CPU has native bf16)
    start.models.eval()
    with torch.no_grad(), autocast(trainer.precision, "cpu"):
        start_disp = start.models.depth(batch["color_aug"][:, 1])[0]
    expected = start.models.depth.to_depth(start_disp.float())
    torch.testing.assert_close(seen["reference"], expected)
    assert not torch.allclose(seen["depth"], seen["reference"])
    # held: exactly the pixels without a box-depth target
    has_target = torch.isfinite(seen["box_depth"])
    assert bool(has_target.any()), "no box-depth target: the test has nothing to check"
    assert torch.equal(seen["mask"], ~has_target)
    expected_loss = 0.3 * (seen["depth"].log() - seen["reference"].log()).abs()[seen["mask"]].mean()
    assert logs["loss/init_anchor"] == pytest.approx(float(expected_loss), rel=1e-5)
    trainer.cfg.loss.init_anchor_weight = 0.0
    trainer.anchor_depth = None
    with torch.no_grad():
        without, logs0, _ = trainer.compute(batch, train=False)
    assert "loss/init_anchor" not in logs0
    assert total - float(without) == pytest.approx(logs["loss/init_anchor"], rel=1e-4)


def test_a_resumed_run_anchors_to_its_init_checkpoint_not_to_its_own_weights(drive, objnet, tmp_path):
    start = Trainer(_config(objnet, None, init_anchor_weight=0.0), [drive], tmp_path / "start", show_progress=False)
    init = str(save_checkpoint(tmp_path / "start.pt", start.models))
    first = Trainer(_config(objnet, init), [drive], tmp_path / "run", show_progress=False)
    assert first.run() == 0
    resumed = Trainer(_config(objnet, init), [drive], tmp_path / "run", resume=True, show_progress=False)
    resumed.restore()
    anchor = resumed.anchor_depth.state_dict()
    for name, value in start.models.depth.state_dict().items():
        assert torch.equal(anchor[name], value), name
    live = resumed.models.depth.state_dict()
    assert any(not torch.equal(live[n], v) for n, v in anchor.items() if v.is_floating_point())


def test_without_init_the_anchor_is_off_and_says_so(drive, objnet, tmp_path, capsys):
    trainer = Trainer(_config(objnet, None), [drive], tmp_path / "scratch", show_progress=False)
    assert trainer.anchor_depth is None
    assert "loss.init_anchor_weight 0.3 is off" in capsys.readouterr().out
    _, _, logs = _compute(trainer)
    assert "loss/init_anchor" not in logs
    baseline = TrainConfig.from_dict({**tiny_config("baseline", steps=2), "loss": {"init_anchor_weight": 0.3}})
    assert Trainer(baseline, [drive], tmp_path / "baseline", show_progress=False).anchor_depth is None
    assert "init_anchor" not in capsys.readouterr().out  # a baseline has no box-depth term to guard
