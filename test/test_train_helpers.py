"""Shared pieces of the training tests: a tiny synthetic bag and a tiny model (imported by test_train_*)."""

from __future__ import annotations

from pathlib import Path

import torch

from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.synth.config import SynthConfig
from objdepth_ros.synth.world import generate_drive

# A model small enough for a step to take a fraction of a second at 128x64.
TINY_MODEL = {
    "input_size": [128, 64],
    "depth": {"width": 0.25, "decoder_channels": [4, 8, 16, 32, 64]},
    "pose": {"width": 0.25, "decoder_channels": 32},
    "objects": {"growth_rate": 8, "block_config": [2, 2, 2, 2], "num_init_features": 16, "head_channels": 32,
                "classes": ["Car"], "score_thresh": 0.0, "max_dets": 16, "pre_nms": 64},
}


def one_thread():
    """Generator for a module fixture: 1 intra-op thread while training (the shared 2-core machine runs many
    processes; OpenMP threads that spin while waiting make small ops ~50x slower there), restored after."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def write_drive(path: Path, frames: int, seed: int = 1, size: tuple[int, int] = (128, 64)) -> Path:
    cfg = SynthConfig()
    cfg.frames = frames
    cfg.camera.width, cfg.camera.height = size
    with BagWriter(path) as bag:
        for f in generate_drive(cfg, seed):
            bag.write_frame(f)
    return path


def tiny_drive(tmp_path_factory) -> str:
    """For a module fixture `drive`: 4 frames = 2 windows = one batch of 2, so every step sees the same batch."""
    return str(write_drive(tmp_path_factory.mktemp("bags") / "tiny", 4))


def tiny_objnet(drive: str, tmp_path_factory) -> str:
    """For a module fixture `objnet`: an ObjectNet pretrained 3 steps on `drive` (its last.pt)."""
    from objdepth_ros.train.config import TrainConfig
    from objdepth_ros.train.pretrain import train_objects

    out = tmp_path_factory.mktemp("objnet")
    assert train_objects(TrainConfig.from_dict(tiny_config(steps=3)), [drive], out, show_progress=False) == 0
    return str(out / "checkpoints" / "last.pt")


def tiny_config(mode: str = "baseline", steps: int = 6, **sections) -> dict:
    """A training config dict: fixed batches (no augmentation), every step logged; `sections` merge in."""
    cfg = {
        "model": TINY_MODEL,
        "mode": mode,
        "augment": {"enabled": False},
        "schedule": {"unit": "step", "length": steps, "lr_drop": steps, "joint_start": steps},
        "optim": {"lr": 1e-3, "batch_size": 2},
        "run": {"num_workers": 0, "log_every": 1, "checkpoint_every": 100, "image_every": 100, "val_every": 100},
        "pretrain": {"steps": steps, "batch_size": 2, "lr": 0.004, "flip_p": 0.0},
        # an ObjectNet trained for 3 steps detects noise: let its boxes own instances they barely cover, so
        # that the object-aware path (masks, association, static test, joint gradients) is exercised
        "objects": {"min_mask_fraction": 0.01},
    }
    for key, value in sections.items():
        cfg[key] = {**cfg.get(key, {}), **value}
    return cfg


def test_tiny_drive_has_what_the_trainer_needs(tmp_path):
    from objdepth_ros.train.frame_cache import load_bag_store
    from objdepth_ros.train.windows import WindowConfig, WindowDataset

    store = load_bag_store(write_drive(tmp_path / "d", 4), (128, 64))
    ds = WindowDataset([store], WindowConfig(size=(128, 64)))
    assert len(ds) == 2 and ds.has_objects and ds.has_depth and store.poses is not None


def test_collapse_warning_names_the_kind_of_collapse():
    from objdepth_ros.train.trainer import collapse_warning

    assert collapse_warning({"depth/log_std": 0.01, "depth/saturated": 0.0}, 40, 1000) is None  # the start
    constant = collapse_warning({"depth/log_std": 0.01, "depth/saturated": 0.0}, 200, 1000)
    assert "nearly constant" in constant and "step 200" in constant
    saturated = collapse_warning({"depth/log_std": 2.6, "depth/saturated": 0.56}, 200, 1000)
    assert "56 % of disparities sit at the ends" in saturated and "nearly constant" not in saturated
    assert collapse_warning({"depth/log_std": 2.2, "depth/saturated": 0.15}, 200, 1000) is None  # sky at max depth
    dug = collapse_warning({"depth/log_std": 2.9, "depth/saturated": 0.44}, 200, 1000)  # facades as far as the sky
    assert dug is not None and "44 % of disparities" in dug
