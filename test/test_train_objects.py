"""Objects in training: detections own instance masks, association into padded loss tensors, and
`objdepth train-objects` (supervised ObjectNet pretraining) lowers its loss and feeds `objdepth train`."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml
from test_train_helpers import TINY_MODEL, one_thread, tiny_config, write_drive

from objdepth_ros.cli import main
from objdepth_ros.evaluation.detection import Boxes
from objdepth_ros.geometry.cuboid import object_pose
from objdepth_ros.model.anchors import label_targets
from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.records import Frame, ObjectBox
from objdepth_ros.train.augment import crop_box
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.frame_cache import FrameStore
from objdepth_ros.train.objects import FrameObjects, build_object_inputs, instance_ids_from_masks
from objdepth_ros.train.pretrain import VAL_AP_KEY, ObjectPretrainer, collate_frames, ignore_rule, validation_ap
from objdepth_ros.train.run import RunFolder
from objdepth_ros.train.windows import FrameDataset

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)


def _box(track, center, box2d, size=(4.0, 1.5, 1.8), ry=0.0, score=1.0):
    return ObjectBox("Car", track, np.array(center, float), np.array(size), ry, np.array(box2d, float), score=score)


def _detections(boxes):
    """FrameObjects as ObjectNet would give them (no track ids)."""
    fo = FrameObjects.from_boxes(boxes)
    fo.track_id = None
    return fo


def test_a_detection_owns_the_instance_covering_enough_of_its_box():
    inst = torch.zeros(20, 30, dtype=torch.int64)
    inst[5:15, 2:12] = 4  # 100 px
    inst[5:10, 20:25] = 9  # 25 px
    dets = _detections([
        _box(-1, [0, 0, 10], [2, 5, 11, 14], score=0.9),  # exactly instance 4: owns it
        _box(-1, [0, 0, 10], [0, 0, 29, 19], score=0.8),  # whole image: 4 covers 100/600 < 0.2
        _box(-1, [1, 0, 10], [18, 4, 26, 11], score=0.7),  # instance 9 covers 25/72 >= 0.2
        _box(-1, [1, 0, 10], [19, 5, 24, 9], score=0.95),  # also instance 9, higher score: takes it
    ])
    ids = instance_ids_from_masks(dets, inst, min_fraction=0.2)
    assert ids.tolist() == [4, 0, 0, 9]
    gt = FrameObjects.from_boxes([_box(4, [0, 0, 10], [2, 5, 11, 14]), _box(5, [0, 0, 10], [0, 0, 1, 1])])
    assert instance_ids_from_masks(gt, inst, 0.2).tolist() == [4, 0]  # GT: by track id, if visible


def test_object_inputs_associate_pad_and_map_slots():
    H, W = 20, 30
    inst = torch.zeros(2, 3, H, W, dtype=torch.int64)
    inst[0, :, 5:15, 2:12] = 4
    inst[0, 1, 5:10, 20:25] = 9
    a_t = _box(4, [-2.0, 0.5, 10.0], [2, 5, 11, 14])
    b_t = _box(9, [3.0, 0.5, 20.0], [20, 5, 24, 9])
    a_s = _box(4, [-2.0, 0.5, 11.0], [3, 5, 12, 14], ry=0.1)  # the same car one metre further
    frames = [
        [FrameObjects.from_boxes([a_s]), FrameObjects.from_boxes([a_t, b_t]), FrameObjects.from_boxes([])],
        [FrameObjects.from_boxes([]) for _ in range(3)],  # a window without objects
    ]
    out = build_object_inputs(frames, inst, max_objects=8, min_mask_fraction=0.2)
    assert out.L_t.shape == (2, 2, 4, 4) and out.L_s.shape == (2, 2, 2, 4, 4) and out.valid.shape == (2, 2, 2)
    assert out.ids.tolist() == [[4, 9], [0, 0]]
    assert out.valid[0].tolist() == [[True, False], [False, False]]  # car 4 found in source t-1 only
    torch.testing.assert_close(out.L_t[0, 0], torch.as_tensor(a_t.pose(), dtype=torch.float32))
    torch.testing.assert_close(out.L_s[0, 0, 0], torch.as_tensor(a_s.pose(), dtype=torch.float32))
    torch.testing.assert_close(out.L_s[1], torch.eye(4).expand(2, 2, 4, 4))  # padding: identity
    assert out.slot_map[0, 7, 5] == 1 and out.slot_map[0, 6, 21] == 2 and out.slot_map[0, 0, 0] == 0
    assert int(out.slot_map[1].abs().sum()) == 0
    assert out.counts == {"per_frame": 1.0, "with_pixels": 1.0, "associated": 0.25}


def test_object_inputs_keep_the_gradient_to_detected_poses():
    inst = torch.zeros(1, 3, 20, 30, dtype=torch.int64)
    inst[0, 1, 5:15, 2:12] = 4
    center = torch.tensor([[-2.0, 0.5, 10.0]], requires_grad=True)

    def frame(c):
        return FrameObjects(object_pose(c, torch.zeros(1)), torch.tensor([[2.0, 5, 11, 14]]),
                            torch.tensor([[4.0, 1.5, 1.8]]), torch.ones(1))

    frames = [[frame(center + torch.tensor([0.0, 0, 1])), frame(center), frame(center - torch.tensor([0.0, 0, 1]))]]
    out = build_object_inputs(frames, inst, min_mask_fraction=0.2)
    assert out.valid.all()
    (out.L_t[..., :3, 3].sum() + out.L_s[..., :3, 3].sum()).backward()
    assert center.grad is not None and torch.allclose(center.grad, torch.full((1, 3), 3.0))


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return str(write_drive(tmp_path_factory.mktemp("bags") / "tiny", 4))


def test_pretraining_fits_anchors_lowers_the_loss_and_writes_a_loadable_objectnet(drive, tmp_path):
    cfg = TrainConfig.from_dict(tiny_config(steps=8, pretrain={"lr": 0.01}, run={"val_every": 8}))
    trainer = ObjectPretrainer(cfg, [drive], tmp_path, val_bags=[drive], show_progress=False)
    assert bool(trainer.net.anchors.fitted)
    assert trainer.run() == 0
    metrics = RunFolder(tmp_path).read_metrics()
    train_losses = [m["loss/total"] for m in metrics if "loss/total" in m]
    val = [m for m in metrics if "val/loss/total" in m]
    assert len(train_losses) == 8 and len(val) == 1
    assert np.mean(train_losses[-3:]) < np.mean(train_losses[:3]), train_losses
    assert 0 <= val[0]["val/recall_2d"] <= 1
    assert VAL_AP_KEY in val[0]  # BEV AP|R40 moderate at IoU 0.5 (NaN when the frames hold no moderate car)
    models, meta = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert meta["anchors"]["fitted"] and meta["extra"]["train"]["kind"] == "train-objects"
    torch.testing.assert_close(models.objects.anchors.priors, trainer.net.anchors.priors.cpu())
    assert (tmp_path / "checkpoints" / "best.pt").is_file()


def test_pretraining_needs_ground_truth_objects():
    frames = [Frame(i, "cam", np.zeros((64, 128, 3), np.uint8), np.eye(3)) for i in range(3)]
    with pytest.raises(ValueError, match="ground-truth objects"):
        FrameDataset([FrameStore.from_frames(frames, (128, 64))])


def test_pretraining_optimizer_is_configurable(drive, tmp_path):
    sgd = ObjectPretrainer(TrainConfig.from_dict(tiny_config()), [drive], tmp_path / "a", show_progress=False)
    adamw = ObjectPretrainer(TrainConfig.from_dict(tiny_config(pretrain={"optimizer": "adamw", "lr": 3e-3})),
                             [drive], tmp_path / "b", show_progress=False)
    assert isinstance(sgd.optimizer, torch.optim.SGD) and sgd.optimizer.defaults["momentum"] == 0.9
    assert isinstance(adamw.optimizer, torch.optim.AdamW) and adamw.optimizer.defaults["lr"] == 3e-3
    assert adamw.lr_at(0) == pytest.approx(3e-3) and adamw.lr_at(adamw.total_steps // 2) < 3e-3
    with pytest.raises(ValueError, match="pretrain.optimizer"):
        TrainConfig.from_dict(tiny_config(pretrain={"optimizer": "lbfgs"}))


def _car(track, box2d, occlusion=0, truncation=0.0, cls="Car"):
    return ObjectBox(cls, track, np.array([0.0, 1.0, 15.0]), np.array([4.0, 1.5, 1.8]), 0.0, np.array(box2d, float),
                     occlusion=occlusion, truncation=truncation)


def test_ignore_rule_is_kitti_hard_at_the_images_height():
    # at 64 px of image height, KITTI's 25 px at 375 px is 25 * 64 / 375 = 4.27 px
    cars = [_car(1, [0, 0, 10, 4.2]), _car(2, [0, 0, 10, 4.3]), _car(3, [0, 0, 10, 30], occlusion=3),
            _car(4, [0, 0, 10, 30], truncation=0.6), _car(5, [0, 0, 10, 30], occlusion=2, truncation=0.5)]
    assert ignore_rule("hard")(cars, (128, 64)).tolist() == [True, False, True, True, False]
    assert ignore_rule("moderate")(cars, (128, 64)).tolist() == [True, False, True, True, True]
    assert ignore_rule("none") is None
    with pytest.raises(ValueError, match="pretrain.ignore must be one of"):
        TrainConfig.from_dict(tiny_config(pretrain={"ignore": "tiny"}))


def test_pretraining_labels_use_the_configured_ignore_rule(drive, tmp_path):
    batch = {"image": torch.zeros(1, 3, 64, 128), "K": torch.tensor([[[60.0, 0, 64], [0, 60.0, 32], [0, 0, 1]]]),
             "boxes": [[_car(1, [10, 10, 40, 40]), _car(2, [60, 10, 90, 40], occlusion=3)]]}
    hard = ObjectPretrainer(TrainConfig.from_dict(tiny_config()), [drive], tmp_path / "a", show_progress=False)
    assert hard.cfg.pretrain.ignore == "hard"  # the default
    assert hard._labels(batch)[0].classes.tolist() == [1, 0]
    none = ObjectPretrainer(TrainConfig.from_dict(tiny_config(pretrain={"ignore": "none"})), [drive], tmp_path / "b",
                            show_progress=False)
    assert none._labels(batch)[0].classes.tolist() == [1, 1]


def test_a_class_the_bags_never_contain_is_a_one_line_error(drive, tmp_path, capsys):
    model = {**TINY_MODEL, "objects": {**TINY_MODEL["objects"], "classes": ["Car", "Pedestrian", "Cyclist"]}}
    cfg = tiny_config()
    cfg["model"] = model
    with pytest.raises(ValueError, match=r"lists Pedestrian, Cyclist, which the training bags never contain "
                                         r"\(classes found: Car\)"):
        ObjectPretrainer(TrainConfig.from_dict(cfg), [drive], tmp_path / "a", show_progress=False)
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    assert main(["train-objects", "--config", str(path), "--data", drive, "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 1
    errors = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]  # (bag decoding shows progress)
    assert len(errors) == 1 and "Car" in errors[0]
    assert errors[0].startswith("objdepth train-objects: error: model objects.classes lists Pedestrian, Cyclist")


def test_validation_ap_is_bev_r40_moderate_at_iou_half_for_the_images_height():
    low = [100.0, 100.0, 200.0, 110.0]  # 10 px high: moderate at 64 px of image height (> 4.27 px), not at 375
    gts = [Boxes.from_objects([ObjectBox("Car", 0, np.array([0.0, 1.0, 20.0 + i]), np.array([4.0, 1.5, 1.6]), 0.0,
                                         np.array(low))]) for i in range(4)]
    # 0.8 m beside the car: BEV IoU 0.667, a true positive at 0.5 only
    dts = [Boxes.from_objects([ObjectBox("Car", 0, np.array([0.8, 1.0, 20.0 + i]), np.array([4.0, 1.5, 1.6]), 0.0,
                                         np.array(low), score=0.9 - 0.1 * i)]) for i in range(4)]
    assert validation_ap(gts, dts, ["Car"], 64) == pytest.approx(7.5)  # precision 1 at R40 positions 1-3
    assert validation_ap(gts, dts, ["Car"], 375) is None  # 10 px at KITTI's size: no moderate ground truth


def test_best_checkpoint_follows_the_validation_ap_else_the_loss(drive, tmp_path, monkeypatch):
    trainer = ObjectPretrainer(TrainConfig.from_dict(tiny_config()), [drive], tmp_path, val_bags=[drive],
                               show_progress=False)
    saved, logged = [], []
    monkeypatch.setattr(trainer.run_dir, "save", lambda models, state, best=False: saved.append(state["best"]))
    monkeypatch.setattr(trainer.run_dir, "log", lambda step, logs: logged.append(logs))
    for ap, loss in [(5.0, 3.0), (3.0, 1.0), (7.0, 2.0), (7.0, 0.5)]:
        monkeypatch.setattr(trainer, "validate", lambda ap=ap, loss=loss: {VAL_AP_KEY: ap, "val/loss/total": loss})
        trainer.validate_and_keep_best()
    assert saved == [-5.0, -7.0]  # higher AP wins, a lower loss alone does not
    fresh = ObjectPretrainer(TrainConfig.from_dict(tiny_config()), [drive], tmp_path / "b", val_bags=[drive],
                             show_progress=False)
    saved.clear()
    monkeypatch.setattr(fresh.run_dir, "save", lambda models, state, best=False: saved.append(state["best"]))
    monkeypatch.setattr(fresh.run_dir, "log", lambda step, logs: None)
    for loss in (3.0, 4.0, 2.0):  # no moderate ground truth in the validation frames: the loss decides
        monkeypatch.setattr(fresh, "validate", lambda loss=loss: {VAL_AP_KEY: math.nan, "val/loss/total": loss})
        fresh.validate_and_keep_best()
    assert saved == [3.0, 2.0]


def test_crop_box_cuts_the_2d_box_and_grows_the_truncation_by_the_share_cut_off():
    car = _car(1, [100, 20, 140, 60], truncation=0.2)
    half = crop_box(car, 120, 320)  # keeps columns 120.. of the box: 20 of its 40 px
    np.testing.assert_array_equal(half.box2d, [0, 20, 20, 60])
    assert half.truncation == pytest.approx(1 - 0.8 * 0.5)
    np.testing.assert_array_equal(half.center, car.center)  # the cuboid stays where it is
    inside = crop_box(car, 64, 320)
    np.testing.assert_array_equal(inside.box2d, [36, 20, 76, 60])
    assert inside.truncation == pytest.approx(0.2)
    assert crop_box(car, 141, 64) is None and crop_box(car, 0, 100) is None  # beside the crop


def test_pretraining_crops_are_the_frames_columns_with_k_and_labels_moved_to_match(drive, tmp_path):
    """`pretrain.crop_width`: each item is columns [left, left + 64) of the frame, K's cx moved by -left, and
    the labels the network learns are the frame's labels moved by -left (the projected centres too)."""
    cfg = TrainConfig.from_dict(tiny_config(steps=2, pretrain={"crop_width": 64}))
    trainer = ObjectPretrainer(cfg, [drive], tmp_path, show_progress=False)
    whole = FrameDataset(trainer.dataset.stores, 0.0, cfg.run.seed)
    lefts, checked = set(), 0
    for v in range(8):
        item, full = trainer.dataset[v], whole[v]
        left = int(round(float(full["K"][0, 2] - item["K"][0, 2])))
        lefts.add(left)
        assert item["image"].shape == (3, 64, 64)
        torch.testing.assert_close(item["image"], full["image"][..., left : left + 64])
        torch.testing.assert_close(item["K"][[0, 1], [0, 1]], full["K"][[0, 1], [0, 1]])
        expected = [c for c in (crop_box(b, left, 64) for b in full["boxes"]) if c is not None]
        assert [b.track_id for b in item["boxes"]] == [b.track_id for b in expected]
        batch = collate_frames([item])
        labels = trainer._labels(batch)[0]
        assert trainer._inputs(batch["image"]).shape[-1] == 64  # a crop is not resized to the whole width
        uncut = [b for b in full["boxes"] if crop_box(b, left, 64) is not None]
        assert len(uncut) == labels.values.shape[0]  # every car in the crop is a label (or an ignore region)
        for k in torch.nonzero(labels.classes > 0).squeeze(1).tolist():
            ref = label_targets([uncut[k]], full["K"].double().numpy(), (128, 64), (128, 64), ["Car"]).values[0]
            # the projected centre's u moves by -left; the rest is the same (to the items' float32 K)
            torch.testing.assert_close(labels.values[k, 0], ref[0] - left, rtol=0, atol=1e-4)
            torch.testing.assert_close(labels.values[k, 1:], ref[1:], rtol=0, atol=1e-4)
            checked += 1
    assert len(lefts) > 1 and checked > 0  # random crops, with cars in them
    assert trainer.run() == 0
    with pytest.raises(ValueError, match="pretrain.crop_width must be 0 or a multiple of 32 below"):
        TrainConfig.from_dict(tiny_config(pretrain={"crop_width": 48}))
    with pytest.raises(ValueError, match="pretrain.crop_width"):
        TrainConfig.from_dict(tiny_config(pretrain={"crop_width": 128}))
