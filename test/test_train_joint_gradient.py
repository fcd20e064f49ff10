"""Where the gradients of `full`'s joint stage go: the photometric loss reaches the ObjectNet head through a
static associated object when every associated object takes its own warp (the paper's Eq. 7,
`loss.object_warp: all`), and not when only movers do; the scale loss reaches it only with undetached
targets; in `no-joint` (and before the joint stage) the head's gradient is exactly zero and its parameters
are not in the optimiser."""

from __future__ import annotations

import pytest
import torch
from test_train_helpers import one_thread, tiny_config, tiny_drive, tiny_objnet

import objdepth_ros.train.trainer as trainer_module
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)


# every step sees the same batch (tiny_drive), so the loss must fall
drive = pytest.fixture(scope="module", name="drive")(tiny_drive)
objnet = pytest.fixture(scope="module", name="objnet")(tiny_objnet)


@pytest.fixture
def every_object_static(monkeypatch):
    """The static test calls every associated object static (so no mover carries a gradient), and the
    losses the trainer computes are recorded."""
    seen: dict = {"static": [], "scale": []}
    real_test, real_photo, real_scale = trainer_module.static_test, trainer_module.photometric_loss, \
        trainer_module.scale_loss

    def static_test(*args, **kwargs):
        result = real_test(*args, **kwargs)
        result.static = args[7].clone()  # object_valid of this source
        seen["static"].append(result.static)
        return result

    def photometric_loss(*args, **kwargs):
        out = real_photo(*args, **kwargs)
        seen["warped"], seen["photo"] = args[7].clone(), out.total
        return out

    def scale_loss(*args, **kwargs):
        out = real_scale(*args, **kwargs)
        seen["scale"].append(out)
        return out

    monkeypatch.setattr(trainer_module, "static_test", static_test)
    monkeypatch.setattr(trainer_module, "photometric_loss", photometric_loss)
    monkeypatch.setattr(trainer_module, "scale_loss", scale_loss)
    return seen


def _trainer(mode: str, objnet: str, drive: str, out, joint_start: int = 0, **loss) -> Trainer:
    # every target detection with pixels takes a partner (the tiny ObjectNet's boxes are noise)
    cfg = TrainConfig.from_dict(tiny_config(mode, steps=2, schedule={"joint_start": joint_start}, loss=loss,
                                            objects={"pretrained": objnet, "association": "best",
                                                     "association_min_score": 0.0}))
    return Trainer(cfg, [drive], out, show_progress=False)


def _head_gradient(loss: torch.Tensor, trainer: Trainer) -> float:
    """Sum of |d loss / d head parameter| over the ObjectNet head (0 where the head is not in the graph)."""
    head = list(trainer.models.objects.head.parameters())
    if not loss.requires_grad:
        return 0.0
    grads = torch.autograd.grad(loss, head, allow_unused=True, retain_graph=True)
    return float(sum(g.abs().sum() for g in grads if g is not None))


def _optimised(trainer: Trainer) -> set[int]:
    return {id(p) for g in trainer.optimizer.param_groups for p in g["params"]}


def _joint_step(trainer: Trainer) -> tuple[torch.Tensor, dict[str, float], dict]:
    batch = trainer.to_device(next(iter(trainer.loader())))
    trainer.before_step()
    trainer.models.objects.eval()
    return trainer.compute(batch)


@pytest.mark.parametrize("object_warp", ["all", "moving"])
def test_the_photometric_loss_reaches_the_head_through_a_static_object(object_warp, drive, objnet, tmp_path,
                                                                      every_object_static):
    trainer = _trainer("full", objnet, drive, tmp_path, object_warp=object_warp)
    _joint_step(trainer)
    seen = every_object_static
    assert trainer.joint
    head = {id(p) for p in trainer.models.objects.head.parameters()}
    backbone = {id(p) for p in trainer.models.objects.backbone.parameters()}
    assert head <= _optimised(trainer) and not backbone & _optimised(trainer)
    static = torch.stack(seen["static"], 1)
    assert static.any()  # associated objects, every one of them static
    g = _head_gradient(seen["photo"], trainer)
    if object_warp == "all":
        assert torch.equal(seen["warped"], static)  # the static objects take their own warp ...
        assert g > 0  # ... and carry the photometric gradient into the head
    else:
        assert not seen["warped"].any()  # only movers would, and there are none
        assert g == 0.0


@pytest.mark.parametrize("detach", [True, False])
def test_the_scale_loss_reaches_the_head_only_with_undetached_targets(detach, drive, objnet, tmp_path,
                                                                     every_object_static):
    trainer = _trainer("full", objnet, drive, tmp_path, object_warp="all", scale_target="pose",
                       scale_reduce="mean", scale_detach_objects=detach)
    _joint_step(trainer)
    (sl,) = every_object_static["scale"]
    assert float(sl.detach()) > 0
    g = _head_gradient(sl, trainer)
    assert (g == 0.0) if detach else (g > 0)


@pytest.mark.parametrize("mode, joint_start", [("no-joint", 0), ("full", 1)])
def test_a_frozen_head_gets_exactly_zero_gradient_and_no_optimiser_slot(mode, joint_start, drive, objnet,
                                                                        tmp_path, every_object_static):
    trainer = _trainer(mode, objnet, drive, tmp_path, joint_start=joint_start, object_warp="all",
                       scale_detach_objects=False)
    total, _, _ = _joint_step(trainer)
    assert not trainer.joint
    head = list(trainer.models.objects.head.parameters())
    assert not {id(p) for p in head} & _optimised(trainer)
    assert torch.stack(every_object_static["static"], 1).any() and every_object_static["warped"].any()
    trainer.optimizer.zero_grad(set_to_none=True)
    total.backward()
    assert all(p.grad is None for p in trainer.models.objects.parameters())  # exactly zero: not in the graph
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in trainer.models.depth.parameters())
