"""OnlineAdapter's held-back validation: held-back windows are never trained on, weights that do worse on them
roll back to the last validated ones, only validated weights reach inference, and standing frames are skipped."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.runtime.adapter import AdapterConfig, OnlineAdapter
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

LITE = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(64, 64)).validate()


@pytest.fixture(scope="module")
def windows():
    torch.manual_seed(0)
    frames = list(generate_drive(config_from_dict({"frames": 5, "camera": {"width": 320, "height": 96}}), 2))
    p = Perception(build_models(LITE), PerceptionConfig(objects=False))
    out = []
    for f in frames:
        p.process(f.stamp_ns, f.image, f.K, f.frame_id)
        if len(p.window) == 3:
            out.append(list(p.window))
    return p.models, out


def _equal(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def test_every_nth_offer_is_held_back_and_never_offered_for_training(windows):
    models, wins = windows
    a = OnlineAdapter(models, AdapterConfig(holdout_every=2, holdout_windows=1))
    a.offer(wins[0])
    assert a._offer is not None and a.holdout == []
    a._offer = None
    a.offer(wins[1])  # the 2nd offer: held back
    assert a._offer is None and a.holdout == [wins[1]]
    a.offer(wins[2])
    a.offer(wins[0])  # the 4th: held back, the bank keeps the newest holdout_windows
    assert a.holdout == [wins[0]] and a._offer == wins[2]


def test_weights_that_do_worse_on_the_held_back_windows_roll_back_to_the_validated_ones(windows):
    models, wins = windows
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3, holdout_every=5, validate_every=2))
    a.holdout = [wins[1]]
    start = {k: v.clone() for k, v in a.models.depth.state_dict().items()}
    real_loss = a.loss
    calls = {"n": 0}

    def rigged(window):  # the held-back loss of any weights but the starting ones is made worse
        value = real_loss(window)
        if window is wins[1] and not _equal(start, a.models.depth.state_dict()):
            calls["n"] += 1
            return value * 10.0
        return value

    a.loss = rigged
    assert a.step(wins[0]).accepted and a.take_weights() is None  # no validation yet: nothing handed over
    assert a.step(wins[0]).accepted  # the 2nd verified step validates
    assert a.validations == 1 and a.validation_rollbacks == 1 and calls["n"] >= 1
    assert _equal(start, a.models.depth.state_dict())  # back to the validated (starting) weights
    assert a.take_weights() is None  # nothing worse ever reaches inference
    reference, new = a.holdout_loss
    assert new > reference


def test_weights_that_do_no_worse_pass_and_are_handed_over(windows):
    models, wins = windows
    a = OnlineAdapter(models, AdapterConfig(lr=1e-3, holdout_every=5, validate_every=1, holdout_tolerance=10.0))
    a.holdout = [wins[1]]
    a.step(wins[0])
    assert a.validations == 1 and a.validation_rollbacks == 0
    handed = a.take_weights()
    assert handed is not None and _equal(handed["depth"], a._validated["depth"])


def test_a_window_whose_frames_do_not_change_is_skipped(windows):
    models, wins = windows
    standing = [wins[0][1]] * 3  # the same frame three times: a camera that does not move
    a = OnlineAdapter(models, AdapterConfig(min_image_change=0.01))
    assert OnlineAdapter.image_change(standing) == 0.0 and OnlineAdapter.image_change(wins[0]) > 0.01
    assert a.step(standing) is None and a.skipped_static == 1 and a.steps == 0
    assert a.step(wins[0]).accepted
    with pytest.raises(ValueError, match="holdout_every"):
        AdapterConfig.from_dict({"holdout_every": 1})


def test_weights_whose_depth_collapses_roll_back_even_when_their_loss_is_lower(windows):
    models, wins = windows
    a = OnlineAdapter(models, AdapterConfig(holdout_every=5, validate_every=1, holdout_tolerance=100.0,
                                            min_spread_ratio=0.8))
    a.holdout = [wins[1]]
    flat = {name: {k: v.clone() for k, v in sd.items()} for name, sd in a._good.items()}
    for k, v in flat["depth"].items():
        if k.startswith("decoder.disp.0.conv.weight"):
            v.zero_()  # the full-resolution disparity no longer depends on the image: a constant depth
    a._good = flat
    assert not a.validate()
    start_spread, new_spread = a.holdout_spread
    assert new_spread < 1e-6 < start_spread
    assert a.validation_rollbacks == 1 and a.take_weights() is None
    assert _equal(a.models.depth.state_dict(), a._start["depth"])
    with pytest.raises(ValueError, match="min_spread_ratio"):
        AdapterConfig.from_dict({"min_spread_ratio": 1.5})
