"""`loss.object_depth_weight` in the trainer: the box-depth term covers exactly the pixels of the objects that
take their own warp, adds exactly its value to the loss, is absent at weight 0 (the paper), and from scratch
is off unless `loss.object_depth_from_scratch` says otherwise."""

from __future__ import annotations

import pytest
import torch
from test_train_helpers import one_thread, tiny_config, tiny_drive, tiny_objnet

import objdepth_ros.train.trainer as trainer_module
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.trainer import Trainer

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)
drive = pytest.fixture(scope="module", name="drive")(tiny_drive)
objnet = pytest.fixture(scope="module", name="objnet")(tiny_objnet)


def test_the_box_depth_term_covers_the_warped_objects_and_adds_its_value(drive, objnet, tmp_path, monkeypatch):
    seen: dict = {}
    real_photo, real_depth_loss = trainer_module.photometric_loss, trainer_module.object_depth_loss
    real_test = trainer_module.static_test

    def static_test(*args, **kwargs):  # the first object of every sample is static, the others move
        result = real_test(*args, **kwargs)
        result.static = torch.zeros_like(args[7])
        result.static[:, 0] = True
        return result

    def photometric_loss(*args, **kwargs):
        seen["warped"], seen["slot_map"] = args[7].clone(), args[8].clone()
        return real_photo(*args, **kwargs)

    def object_depth_loss(depth, box_depth, weight):
        seen["box_depth"] = box_depth.clone()
        return real_depth_loss(depth, box_depth, weight)

    monkeypatch.setattr(trainer_module, "static_test", static_test)
    monkeypatch.setattr(trainer_module, "photometric_loss", photometric_loss)
    monkeypatch.setattr(trainer_module, "object_depth_loss", object_depth_loss)
    # every target detection with pixels takes a partner (the tiny ObjectNet's boxes are noise); all but the
    # first of each sample take their own warp
    cfg = TrainConfig.from_dict(tiny_config("full", steps=2, loss={"object_warp": "moving", "object_depth_weight": 0.5,
                                                                        "object_depth_from_scratch": True},
                                            objects={"pretrained": objnet, "association": "best",
                                                     "association_min_score": 0.0}))
    trainer = Trainer(cfg, [drive], tmp_path, show_progress=False)
    batch = trainer.to_device(next(iter(trainer.loader())))
    trainer.before_step()
    with torch.no_grad():
        total, logs, _ = trainer.compute(batch, train=False)
    warped_slots = seen["warped"].any(1)  # (B, N): the objects that take their own warp from some source
    slot_map = seen["slot_map"]
    on_warped = torch.zeros_like(slot_map, dtype=torch.bool)
    for b in range(slot_map.shape[0]):
        for i in torch.nonzero(warped_slots[b]).flatten().tolist():
            on_warped[b] |= slot_map[b] == i + 1
    finite = torch.isfinite(seen["box_depth"][:, 0])
    assert bool(finite.any()), "no warped object with pixels: the test has nothing to check"
    assert not bool((finite & ~on_warped).any())  # never off the warped objects' pixels
    static_pixels = seen["slot_map"] == 1
    assert bool(static_pixels.any()) and not bool(finite[static_pixels].any())  # the static object's are left out
    assert logs["loss/object_depth"] > 0
    trainer.cfg.loss.object_depth_weight = 0.0
    seen.pop("box_depth")
    with torch.no_grad():
        without, logs0, _ = trainer.compute(batch, train=False)
    assert "box_depth" not in seen and "loss/object_depth" not in logs0
    assert float(total - without) == pytest.approx(logs["loss/object_depth"], rel=1e-5)


def test_boxes_cut_by_the_border_give_no_depth_target_with_box_depth_in_view(drive, objnet, tmp_path, monkeypatch):
    """`loss.box_depth_in_view`: the pixels of a box `cuboids_in_view` calls cut get no target, neither in the
    movers' term nor in the scale factor of `scale_target: depth`; the boxes in view keep theirs exactly."""
    seen: dict = {}
    real_depth_loss, real_factor = trainer_module.object_depth_loss, trainer_module.depth_scale_factor
    real_cuboid_depth, real_in_view = trainer_module.cuboid_depth, trainer_module.cuboids_in_view

    def cuboid_depth(*args):
        seen["all_boxes"] = real_cuboid_depth(*args)
        seen["slot_map"] = args[3].clone()
        return seen["all_boxes"]

    def cuboids_in_view(L, size, K, H, W):  # the real test on the real boxes, then every second box called cut
        assert real_in_view(L, size, K, H, W).shape == L.shape[:2]
        keep = torch.zeros(L.shape[:2], dtype=torch.bool)
        keep[:, ::2] = True
        seen["in_view"] = keep
        return keep

    def object_depth_loss(depth, box_depth, weight):
        seen["movers"] = box_depth.clone()
        return real_depth_loss(depth, box_depth, weight)

    def depth_scale_factor(depth, box_depth, *args):
        seen["scale"] = box_depth.clone()
        return real_factor(depth, box_depth, *args)

    for name, f in (("cuboid_depth", cuboid_depth), ("cuboids_in_view", cuboids_in_view),
                    ("object_depth_loss", object_depth_loss), ("depth_scale_factor", depth_scale_factor)):
        monkeypatch.setattr(trainer_module, name, f)
    cfg = TrainConfig.from_dict(tiny_config("full", steps=2, loss={
        "object_warp": "all", "object_depth_weight": 0.5, "box_depth_in_view": True, "scale_target": "depth",
        "object_depth_from_scratch": True},
        objects={"pretrained": objnet, "association": "best", "association_min_score": 0.0}))
    trainer = Trainer(cfg, [drive], tmp_path, show_progress=False)
    batch = trainer.to_device(next(iter(trainer.loader())))
    trainer.before_step()
    with torch.no_grad():
        trainer.compute(batch, train=False)
    slot_map, every = seen["slot_map"], seen["all_boxes"][:, 0]
    kept = torch.zeros_like(slot_map, dtype=torch.bool)
    for b in range(slot_map.shape[0]):
        for i in torch.nonzero(seen["in_view"][b]).flatten().tolist():
            kept[b] |= slot_map[b] == i + 1
    cut = (slot_map > 0) & ~kept & torch.isfinite(every)
    assert bool(cut.any()) and bool((kept & torch.isfinite(every)).any()), "the test needs boxes of both kinds"
    scale, movers = seen["scale"][:, 0], seen["movers"][:, 0]
    assert not bool(torch.isfinite(scale[cut]).any())  # the scale factor: every box in view, none cut
    torch.testing.assert_close(scale[kept], every[kept], rtol=0, atol=0, equal_nan=True)
    on = torch.isfinite(movers)  # the movers' term: the warped boxes among those in view
    assert bool(on.any()) and not bool((on & ~kept).any())
    assert torch.equal(movers[on], every[on])


def test_from_scratch_the_box_depth_term_is_off_unless_asked(drive, objnet, tmp_path):
    """The term applies after --init (the demo's fine-tuning); from scratch only with object_depth_from_scratch."""
    from objdepth_ros.model.checkpoint import save_checkpoint

    def config(**loss):
        return tiny_config("full", steps=2, loss={"object_warp": "all", "object_depth_weight": 0.5, **loss},
                           objects={"pretrained": objnet, "association": "best", "association_min_score": 0.0})

    def logs_of(trainer):
        batch = trainer.to_device(next(iter(trainer.loader())))
        trainer.before_step()
        with torch.no_grad():
            return trainer.compute(batch, train=False)[1]

    scratch = Trainer(TrainConfig.from_dict(config()), [drive], tmp_path / "scratch", show_progress=False)
    assert not scratch.object_depth_on and "loss/object_depth" not in logs_of(scratch)
    asked = Trainer(TrainConfig.from_dict(config(object_depth_from_scratch=True)), [drive], tmp_path / "asked",
                    show_progress=False)
    assert asked.object_depth_on and logs_of(asked)["loss/object_depth"] > 0
    init = config()
    init["init"] = str(save_checkpoint(tmp_path / "baseline.pt", scratch.models))
    fine_tuned = Trainer(TrainConfig.from_dict(init), [drive], tmp_path / "init", show_progress=False)
    assert fine_tuned.object_depth_on and logs_of(fine_tuned)["loss/object_depth"] > 0
