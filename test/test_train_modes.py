"""`objdepth train`: every mode lowers the loss, joint fine-tuning moves only the ObjectNet head, Ctrl-C and
resume continue exactly, and bad checkpoints give clear errors."""

from __future__ import annotations

import signal

import pytest
import torch
import yaml
from test_train_helpers import one_thread, tiny_config, tiny_drive, tiny_objnet

from objdepth_ros.cli import main
from objdepth_ros.model.checkpoint import CheckpointError, load_checkpoint
from objdepth_ros.model.precision import autocast
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.loop import INTERRUPTED
from objdepth_ros.train.pretrain import train_objects
from objdepth_ros.train.run import RunFolder
from objdepth_ros.train.trainer import Trainer

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)


# every step sees the same batch (tiny_drive), so the loss must fall
drive = pytest.fixture(scope="module", name="drive")(tiny_drive)
objnet = pytest.fixture(scope="module", name="objnet")(tiny_objnet)


def losses(run_dir) -> dict[int, float]:
    return {m["step"]: m["loss/total"] for m in RunFolder(run_dir).read_metrics() if "loss/total" in m}


@pytest.mark.parametrize("mode", ["baseline", "no-scale", "no-joint", "full"])
def test_a_few_steps_of_each_mode_lower_the_loss(mode, drive, objnet, tmp_path):
    cfg = TrainConfig.from_dict(tiny_config(mode, steps=4, schedule={"joint_start": 2},
                                            objects={"pretrained": objnet}))
    trainer = Trainer(cfg, [drive], tmp_path, show_progress=False)
    before = {k: v.clone() for k, v in trainer.models.objects.state_dict().items()}
    assert trainer.run() == 0
    curve = losses(tmp_path)
    assert sorted(curve) == [1, 2, 3, 4]
    assert curve[4] < curve[1], curve
    metrics = RunFolder(tmp_path).read_metrics()
    if mode != "baseline":
        assert all(m["objects/with_pixels"] > 0 for m in metrics)  # detections owned instance pixels
    if mode in ("no-joint", "full"):
        assert all("loss/scale" in m for m in metrics)
    else:
        assert not any("loss/scale" in m for m in metrics)
    after = trainer.models.objects.state_dict()
    head_moved = any(not torch.equal(before[k], after[k]) for k in after if k.startswith("head."))
    backbone_moved = any(not torch.equal(before[k], after[k]) for k in after if k.startswith("backbone."))
    assert head_moved == (mode == "full")  # joint fine-tuning of the head, from step 2
    assert not backbone_moved  # the feature extractor is never trained (and its BN stats stay)
    models, meta = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert meta["extra"]["train"]["step"] == 4 and meta["extra"]["train"]["joint"] == (mode == "full")
    assert (tmp_path / "checkpoints" / "best.pt").is_file() and (tmp_path / "config.yaml").is_file()


def test_head_lr_scale_sets_the_objectnet_heads_step_in_the_joint_stage(drive, objnet, tmp_path):
    # one joint step (the 4th), the same gradients for both runs: Adam's first update of each weight is
    # lr * g / (|g| + eps), never more than lr, so the head's largest change scales exactly with its lr.
    moved = {}
    for k in (1.0, 10.0):
        cfg = TrainConfig.from_dict(tiny_config("full", steps=4, schedule={"joint_start": 3},
                                                optim={"head_lr_scale": k}, objects={"pretrained": objnet}))
        trainer = Trainer(cfg, [drive], tmp_path / str(k), show_progress=False)
        before = {n: p.detach().clone() for n, p in trainer.models.objects.head.named_parameters()}
        assert trainer.run() == 0
        after = {n: p.detach() for n, p in trainer.models.objects.head.named_parameters()}
        moved[k] = max(float((after[n] - before[n]).abs().max()) for n in before)
        lrs = [g["lr"] for g in trainer.optimizer.param_groups]
        assert lrs == [pytest.approx(cfg.optim.lr), pytest.approx(k * cfg.optim.lr)]
        assert 0 < moved[k] <= k * cfg.optim.lr * (1 + 1e-5)
    assert moved[10.0] / moved[1.0] == pytest.approx(10.0, rel=1e-4)
    with pytest.raises(ValueError, match="optim.head_lr_scale must be > 0"):
        TrainConfig.from_dict(tiny_config("full", optim={"head_lr_scale": 0}))


def test_ground_truth_boxes_as_the_object_source(drive, tmp_path):
    cfg = TrainConfig.from_dict(tiny_config("no-joint", steps=2, objects={"source": "gt"}))
    assert Trainer(cfg, [drive], tmp_path, show_progress=False).run() == 0
    metrics = RunFolder(tmp_path).read_metrics()
    assert all(m["objects/associated"] > 0 for m in metrics)
    assert all(m["scale/median_ratio"] > 0 for m in metrics)  # the Fig. 5 scale is logged every step


def _interrupt_after(step: int, monkeypatch) -> None:
    original = Trainer.train_step

    def train_step(self, batch):
        logs = original(self, batch)
        if self.step + 1 == step:  # self.step counts completed steps; this one completes now
            signal.raise_signal(signal.SIGINT)
        return logs

    monkeypatch.setattr(Trainer, "train_step", train_step)


def test_ctrl_c_saves_and_resume_continues_with_the_same_losses(drive, objnet, tmp_path, monkeypatch):
    cfg = TrainConfig.from_dict(tiny_config("full", steps=4, schedule={"joint_start": 3},
                                            augment={"enabled": True}, objects={"pretrained": objnet}))
    straight = tmp_path / "straight"
    assert Trainer(cfg, [drive], straight, show_progress=False).run() == 0

    split = tmp_path / "split"
    with monkeypatch.context() as m:
        _interrupt_after(2, m)
        assert Trainer(cfg, [drive], split, show_progress=False).run() == INTERRUPTED
    assert load_checkpoint(split / "checkpoints" / "last.pt")[1]["extra"]["train"]["step"] == 2
    assert sorted(losses(split)) == [1, 2]
    assert Trainer(cfg, [drive], split, resume=True, show_progress=False).run() == 0  # joint from step 3
    a, b = losses(straight), losses(split)
    assert sorted(b) == [1, 2, 3, 4]
    for s in range(1, 5):  # the same batches, augmentation draws, RNG streams and optimizer state
        assert b[s] == pytest.approx(a[s], rel=1e-6, abs=1e-9), (s, a, b)


def test_missing_and_corrupted_checkpoints_give_clear_errors(drive, tmp_path, capsys):
    cfg_path = tmp_path / "train.yaml"
    cfg_path.write_text(yaml.safe_dump(tiny_config("baseline", steps=2)))
    out = tmp_path / "run"
    argv = ["train", "--config", str(cfg_path), "--data", drive, "--out", str(out), "--no-progress"]
    assert main(argv + ["--resume"]) == 1
    assert "last.pt does not exist" in capsys.readouterr().err

    assert main(argv) == 0
    assert main(argv) == 1
    assert "already holds a run" in capsys.readouterr().err

    last = out / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:1000])  # truncated
    assert main(argv + ["--resume"]) == 1
    err = capsys.readouterr().err
    assert "corrupt" in err and str(last) in err
    with pytest.raises(CheckpointError, match="corrupt"):
        RunFolder(out).load_state()


def test_objectnet_modes_need_a_pretrained_objectnet(drive, tmp_path):
    cfg = TrainConfig.from_dict(tiny_config("full", steps=2))
    with pytest.raises(ValueError, match="--objects-checkpoint"):
        Trainer(cfg, [drive], tmp_path, show_progress=False)
    missing = TrainConfig.from_dict(tiny_config("full", steps=2, objects={"pretrained": str(tmp_path / "no.pt")}))
    with pytest.raises(CheckpointError, match="does not exist"):
        Trainer(missing, [drive], tmp_path, show_progress=False)


def test_cli_train_and_resume_from_the_run_folder(drive, objnet, tmp_path, capsys):
    cfg_path = tmp_path / "train.yaml"
    cfg_path.write_text(yaml.safe_dump(tiny_config("full", steps=4, schedule={"joint_start": 2})))
    out = tmp_path / "run"
    base = ["train", "--data", drive, "--out", str(out), "--no-progress"]
    assert main(base + ["--config", str(cfg_path), "--objects-checkpoint", objnet, "--steps", "2"]) == 0
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["mode"] == "full" and saved["objects"]["pretrained"] == objnet
    assert saved["model"]["input_size"] == [128, 64]
    # --resume needs no --config; --steps 4 extends the schedule
    assert main(base + ["--resume", "--steps", "4"]) == 0
    assert load_checkpoint(out / "checkpoints" / "last.pt")[1]["extra"]["train"]["step"] == 4
    assert main(base + ["--resume", "--mode", "baseline"]) == 1
    assert "cannot resume as 'baseline'" in capsys.readouterr().err


def test_objectnet_at_its_own_input_size_detects_on_frames_decoded_at_that_size(drive, tmp_path):
    """objects.input_size 256x128 with the depth input at 128x64: pretraining and the object modes decode the
    bags at 256x128 for ObjectNet (sharp), and its detections land in the depth input's pixels."""
    over = {"model_overrides": {"objects": {"input_size": [256, 128]}}}
    obj = tmp_path / "obj"
    assert train_objects(TrainConfig.from_dict({**tiny_config(steps=2), **over}), [drive], obj,
                         show_progress=False) == 0
    cfg = TrainConfig.from_dict({**tiny_config("full", steps=2, objects={"pretrained": str(obj / "checkpoints" /
                                                                                           "last.pt")}), **over})
    trainer = Trainer(cfg, [drive], tmp_path / "run", show_progress=False)
    item = trainer.dataset[0]
    assert item["color"].shape[-2:] == (64, 128) and item["color_objects"].shape[-2:] == (128, 256)
    batch = trainer.to_device(trainer.collate([trainer.dataset[0], trainer.dataset[1]]))
    with torch.no_grad():
        out = trainer.models.objects(trainer._object_images(batch))
        frames = trainer._detections(out, batch, True)
    assert out.input_size == (256, 128)
    boxes = torch.cat([fo.box2d for win in frames for fo in win])
    assert len(boxes) and boxes[:, 2].max() <= 128 and boxes[:, 3].max() <= 64  # in the depth input's pixels
    assert trainer.run() == 0


def test_feature_cache_returns_the_backbone_features_once_per_frame(drive, objnet):
    from objdepth_ros.train.trainer import FeatureCache

    models, _ = load_checkpoint(objnet)
    net = models.objects.eval()
    calls = []
    original = net.features
    net.features = lambda x: calls.append(len(x)) or original(x)
    images = torch.rand(4, 3, 64, 128, generator=torch.Generator().manual_seed(0))
    keys = torch.tensor([[0, 1], [0, 2], [0, 1], [1, 1]])  # frame (0, 1) twice in one batch
    cache = FeatureCache()
    out = cache(net, images, keys, "fp32")
    with torch.no_grad():
        torch.testing.assert_close(out[[0, 1, 3]], original(images[[0, 1, 3]]))
    torch.testing.assert_close(out[2], out[0])  # a frame's features come from its first visit
    again = cache(net, images.flip(0), keys, "fp32")  # the images are not looked at again
    torch.testing.assert_close(again, out)
    assert calls == [3] and cache.used == 3 * out[0].numel() * 4  # three frames, one backbone pass each
    small = FeatureCache(max_mb=out[0].numel() * 4 / 2**20)  # room for one frame
    small(net, images, keys, "fp32")
    assert len(small.features) == 1 and cache(net, images, keys, "fp32").shape == out.shape


def test_a_frozen_heads_detections_are_decoded_once_per_frame_and_equal_the_fresh_ones(drive, objnet, tmp_path):
    cfg = TrainConfig.from_dict(tiny_config("full", steps=4, schedule={"joint_start": 2},
                                            objects={"pretrained": objnet}))
    trainer = Trainer(cfg, [drive], tmp_path / "run", show_progress=False)
    batch = trainer.to_device(trainer.collate([trainer.dataset[0], trainer.dataset[1]]))
    for i, flip in enumerate([True, False]):  # one mirrored window, one not (as the augmentation flips)
        if bool(batch["flipped"][i]) != flip:
            batch["color"][i] = batch["color"][i].flip(-1)
            batch["flipped"][i] = flip
    trainer.models.objects.eval()  # as in every training step
    with torch.no_grad(), autocast(trainer.precision, "cpu"):  # the run's arithmetic, as its cache computes
        out = trainer.models.objects(trainer._object_images(batch))
    with torch.no_grad():
        fresh = trainer._detections(out, batch, True)
    decoded = []
    original = trainer._decode
    trainer._decode = lambda out, Ks, size: decoded.append(len(Ks)) or original(out, Ks, size)
    cached, again = trainer._detections(None, batch, True), trainer._detections(None, batch, True)
    frames = {tuple(k) for k in batch["frames"].reshape(-1, 2).tolist()}
    assert decoded == [len(frames)]  # every distinct frame once, the second call from the cache
    flat = [[fo for win in frames_ for fo in win] for frames_ in (fresh, cached, again)]
    assert sum(len(fo) for fo in flat[0]) > 0
    for a, b, c in zip(*flat):
        for name in ("pose", "box2d", "size", "score"):
            torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=1e-5, atol=1e-5)
            assert torch.equal(getattr(c, name), getattr(b, name))
    trainer.step = 2
    trainer.before_step()  # the joint stage: the head trains, so its outputs are decoded every step
    assert trainer.joint and not trainer.detection_cache.frames
    trainer.train_step(batch)
    assert not trainer.detection_cache.frames and decoded[1:] == [2 * 3]


@pytest.mark.parametrize("object_warp", ["moving", "all"])
def test_only_objects_the_static_test_finds_moving_take_their_own_warp(object_warp, drive, tmp_path, monkeypatch):
    import objdepth_ros.train.trainer as trainer_module

    seen = {}
    real_test, real_loss = trainer_module.static_test, trainer_module.photometric_loss

    def static_test(*args, **kwargs):  # the first associated object of every sample is static, the rest move
        result = real_test(*args, **kwargs)
        valid = args[7]
        first = torch.zeros_like(valid, dtype=torch.bool)
        first[:, 0] = valid[:, 0]
        result.static = first
        return result

    def photometric_loss(*args, **kwargs):
        seen["warped"] = args[7].clone()
        return real_loss(*args, **kwargs)

    monkeypatch.setattr(trainer_module, "static_test", static_test)
    monkeypatch.setattr(trainer_module, "photometric_loss", photometric_loss)
    cfg = TrainConfig.from_dict(tiny_config("no-scale", steps=1, objects={"source": "gt"},
                                            loss={"object_warp": object_warp}))
    trainer = Trainer(cfg, [drive], tmp_path, show_progress=False)
    batch = next(iter(trainer.loader()))
    _, logs, _ = trainer.compute(batch, train=False)
    warped = seen["warped"]
    assert warped.any()
    if object_warp == "moving":
        assert logs["objects/static"] > 0  # no-scale runs the static test for the warp
        assert not warped[:, :, 0].any()  # the static ones take the camera's warp
        assert warped[:, :, 1:].any()
    else:
        assert warped[:, :, 0].any() and "objects/static" not in logs  # no-scale without a static test


@pytest.mark.parametrize("push", ["depth", "both"])
def test_scale_target_from_object_depth_trains_and_logs_its_factor(drive, tmp_path, push):
    cfg = TrainConfig.from_dict(tiny_config("no-joint", steps=2, objects={"source": "gt"},
                                            loss={"scale_target": "depth", "scale_push": push}))
    assert Trainer(cfg, [drive], tmp_path, show_progress=False).run() == 0
    metrics = [m for m in RunFolder(tmp_path).read_metrics() if "loss/scale" in m]
    assert len(metrics) == 2 and all(m["scale/depth_factor"] > 0 and m["loss/scale"] > 0 for m in metrics)
    with pytest.raises(ValueError, match="loss.scale_target"):
        TrainConfig.from_dict(tiny_config("full", loss={"scale_target": "size"}))
    with pytest.raises(ValueError, match="loss.scale_push"):
        TrainConfig.from_dict(tiny_config("full", loss={"scale_push": "translation"}))


def test_init_starts_an_object_mode_from_a_baseline_run_at_fifty_times_its_depth(drive, objnet, tmp_path):
    base = tmp_path / "baseline"
    first = Trainer(TrainConfig.from_dict(tiny_config("baseline", steps=2)), [drive], base, show_progress=False)
    assert first.run() == 0
    ckpt = base / "checkpoints" / "last.pt"
    baseline, _ = load_checkpoint(ckpt)
    tuned = Trainer(TrainConfig.from_dict({**tiny_config("no-scale", steps=1, objects={"pretrained": objnet}),
                                           "init": str(ckpt)}), [drive], tmp_path / "tuned", show_progress=False)
    for name in ("depth", "pose"):
        want, got = getattr(baseline, name).state_dict(), getattr(tuned.models, name).state_dict()
        assert all(torch.equal(want[k], got[k]) for k in want), name
    # the same weights in the object mode's units (objects.scale 0.02): depth 50x the baseline's
    x = torch.rand(1, 3, 64, 128)
    with torch.no_grad():
        d_base = baseline.depth.to_depth(baseline.depth(x)[0])
        tuned.models.depth.eval()
        d_obj = tuned.models.depth.to_depth(tuned.models.depth(x)[0])
    torch.testing.assert_close(d_obj, d_base / 0.02, rtol=1e-5, atol=0)
    with pytest.raises(CheckpointError, match="'depth'"):
        wider = tiny_config("baseline", steps=1, model_overrides={"depth": {"width": 0.5}})
        Trainer(TrainConfig.from_dict({**wider, "init": str(ckpt)}), [drive], tmp_path / "other", show_progress=False)
