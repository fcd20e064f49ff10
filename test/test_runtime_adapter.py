"""runtime.OnlineAdapter: steps change the weights, hand-over, atomic loadable checkpoints, rollback on NaN
and on divergence, and the object tensors it builds from tracked cuboids."""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time

import numpy as np
import pytest
import torch

from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.records import ObjectBox
from objdepth_ros.runtime.adapter import AdapterConfig, OnlineAdapter, lower_own_priority, object_tensors
from objdepth_ros.runtime.perception import Perception, PerceptionConfig, WindowFrame
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

LITE = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(64, 64)).validate()


@pytest.fixture(scope="module")
def window():
    """A 3-frame window as the runtime keeps it, from a synthetic drive (objects: ground truth, tracked)."""
    torch.manual_seed(0)
    frames = list(generate_drive(config_from_dict({"frames": 3, "camera": {"width": 320, "height": 96}}), 2))
    p = Perception(build_models(LITE), PerceptionConfig(objects=False))
    for f in frames:
        p.process(f.stamp_ns, f.image, f.K, f.frame_id)
    win = list(p.window)
    for wf, f in zip(win, frames):
        wf.objects = [o for o in f.objects if 2 < o.center[2] < 60]
    return p.models, win


def _depth_weights(models):
    return {k: v.clone() for k, v in models.depth.state_dict().items()}


def _equal(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def test_a_step_changes_the_weights_and_hands_verified_ones_over(window):
    models, win = window
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3))
    before = _depth_weights(a.models)
    r = a.step(win)
    assert r.accepted and math.isfinite(r.loss) and a.steps == 1
    assert not _equal(before, a.models.depth.state_dict())
    handed = a.take_weights()
    assert set(handed) == {"depth", "pose"} and _equal(handed["depth"], before)  # verified: the weights of r.loss
    assert a.take_weights() is None
    assert _equal(_depth_weights(models), before)  # the inference networks are untouched until they load it


def test_forced_nan_rolls_back_to_the_last_good_weights(window):
    models, win = window
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3))
    a.step(win)
    good = _depth_weights(a.models)
    a.step(win)  # verified: `good` gave a finite loss
    real_loss = a.loss
    a.loss = lambda w: real_loss(w) * torch.tensor(float("nan"))
    r = a.step(win)
    assert not r.accepted and math.isnan(r.loss) and a.rollbacks == 1 and a.steps == 2
    assert _equal(good, a.models.depth.state_dict())
    a.loss = real_loss
    assert a.step(win).accepted  # training goes on from the good weights


def test_divergence_after_warmup_rolls_back(window):
    models, win = window
    a = OnlineAdapter(models, AdapterConfig(lr=1e-4, warmup_steps=2, divergence_ratio=3.0))
    for _ in range(2):
        assert a.step(win).accepted
    real_loss = a.loss
    a.loss = lambda w: real_loss(w) * 10.0
    assert not a.step(win).accepted and a.rollbacks == 1


def test_checkpoint_is_atomic_and_loads_with_the_verified_weights(window, tmp_path):
    models, win = window
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3, checkpoint_path=str(tmp_path / "ft.pt")))
    a.step(win)
    verified = a.take_weights()["depth"]
    path = a.save()
    assert [p.name for p in tmp_path.iterdir()] == ["ft.pt"]  # no temporary file left
    loaded, meta = load_checkpoint(path)
    assert _equal(verified, loaded.depth.state_dict()) and meta["extra"]["online_finetune"]["steps"] == 1
    assert loaded.objects.anchors.fitted == models.objects.anchors.fitted


def test_background_thread_takes_offers_and_never_blocks_the_caller(window):
    models, win = window
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3))
    a.start()
    try:
        t0 = time.perf_counter()
        for _ in range(20):
            a.offer(win)
        assert time.perf_counter() - t0 < 0.1
        end = time.monotonic() + 60
        while a.steps < 1 and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        a.stop()
    assert a.steps >= 1 and a.last_error is None
    assert a.steps < 20  # offers replace each other instead of queueing


def test_the_fine_tuning_thread_has_its_own_thread_count_and_leaves_the_callers(window):
    models, win = window
    own = torch.get_num_threads()
    torch.set_num_threads(2)
    seen = []
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3, threads=1))
    a.step = lambda window: seen.append(torch.get_num_threads())  # what a step in that thread would run with
    try:
        a.start()
        assert torch.get_num_threads() == 2  # the caller (the node's inference) keeps its two
        later = []
        t = threading.Thread(target=lambda: later.append(torch.get_num_threads()))
        t.start()
        t.join()
        assert later == [2]  # and threads started afterwards take the caller's count, not the adapter's
        a.offer(win)
        end = time.monotonic() + 20
        while not seen and time.monotonic() < end:
            time.sleep(0.01)
        assert seen and set(seen) == {1}
    finally:
        a.stop()
        torch.set_num_threads(own)
    with pytest.raises(ValueError, match="online_finetune.threads must be >= 0"):
        AdapterConfig.from_dict({"threads": -1})


@pytest.mark.skipif(not hasattr(os, "setpriority") or not hasattr(threading, "get_native_id"),
                    reason="per-thread priority is a Linux feature")
def test_the_fine_tuning_thread_yields_the_cpu_by_its_niceness_and_the_callers_priority_stays(window, monkeypatch):
    models, win = window
    base = os.getpriority(os.PRIO_PROCESS, 0)
    seen = []
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3, nice=5))
    a.step = lambda window: seen.append(os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
    try:
        a.start()
        a.offer(win)
        end = time.monotonic() + 20
        while not seen and time.monotonic() < end:
            time.sleep(0.01)
        assert seen and set(seen) == {min(19, base + 5)}  # the thread that runs the steps
        assert os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) == base  # the node's own stays
        assert a.nice_error is None
    finally:
        a.stop()
    with pytest.raises(ValueError, match="online_finetune.nice must be in 0..19"):
        AdapterConfig.from_dict({"nice": 20})

    def refused(*args):
        raise PermissionError("not permitted")

    monkeypatch.setattr(os, "setpriority", refused)  # a platform that refuses: said, not swallowed
    assert "online_finetune.nice 5 not applied (not permitted)" in lower_own_priority(5)


def test_object_tensors_pair_tracks_and_paint_nearer_boxes_on_top():
    def box(tid, z, b, moving):
        return ObjectBox("Car", tid, np.array([0.0, 1.0, z]), np.array([4.0, 1.5, 1.7]), 0.0, np.array(b, float),
                         moving=moving)

    def frame(objects):
        return WindowFrame(0, torch.zeros(1, 3, 8, 16), np.eye(3), objects, np.zeros((8, 16)), (32, 16))

    target = frame([box(1, 20.0, [0, 0, 16, 8], False), box(2, 10.0, [8, 0, 24, 8], True),
                    box(3, 5.0, [0, 0, 2, 2], None)])
    prev = frame([box(1, 21.0, [0, 0, 16, 8], None), box(2, 9.0, [8, 0, 24, 8], None)])
    nxt = frame([box(1, 19.0, [0, 0, 16, 8], None)])
    L_t, L_s, valid, static, slot = object_tensors([prev, target, nxt], 8, 16)
    # object 3 is in no source: left out; order by distance: track 2 (10 m) then track 1 (20 m)
    assert L_t.shape == (1, 2, 4, 4) and L_t[0, 0, 2, 3] == 10.0 and L_t[0, 1, 2, 3] == 20.0
    assert valid.tolist() == [[[True, True], [False, True]]]
    assert static.tolist() == [[[False, True], [False, True]]]  # only track 1 is known static
    assert L_s[0, 0, 1, 2, 3] == 21.0 and L_s[0, 1, 1, 2, 3] == 19.0 and torch.equal(L_s[0, 1, 0], torch.eye(4))
    # slots follow that order (track 2 = slot 1); boxes at half resolution, rows 0..3: track 1 (slot 2)
    # columns 0..7, track 2 (slot 1, nearer) columns 4..11 drawn over it
    assert slot[0, 0].tolist() == [1 if 4 <= c < 12 else (2 if c < 8 else 0) for c in range(16)]
    assert slot[0, 3].tolist() == slot[0, 0].tolist() and slot[0, 4].tolist() == [0] * 16
    assert object_tensors([prev, frame([]), nxt], 8, 16) is None


def test_fine_tunes_fp32_copies_of_bf16_channels_last_inference_networks(window):
    _, win = window
    p = Perception(build_models(LITE), PerceptionConfig(objects=False, precision="bf16", channels_last=True))
    assert p.models.depth.encoder.conv1.weight.dtype == torch.bfloat16
    a = OnlineAdapter(p.models, AdapterConfig(lr=1e-3))
    assert all(t.dtype == torch.float32 for t in a.models.depth.parameters())
    assert a.step(win).accepted
    p.load_weights(a.take_weights())
    assert p.models.depth.encoder.conv1.weight.dtype == torch.bfloat16
    frame = win[-1]
    image = (frame.image[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
    r = p.process(frame.stamp_ns, image, frame.K, "cam")
    assert np.isfinite(r.prediction.depth).all()
