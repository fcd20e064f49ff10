"""Replay evaluation end to end: `objdepth play` a synthetic bag into the running node with recording on;
`objdepth eval depth/odom/objects` on that recording gives the numbers `objdepth infer` gives on the bag."""

from __future__ import annotations

import dataclasses
import json
import math
import os

import pytest
import torch
from replay_support import replay_through_node

from objdepth_ros.bag.readers import read_predictions
from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.cli import main
from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

DOMAIN = (os.getpid() + 4) % 200 + 20
FRAMES = 8


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("replay")
    frames = list(generate_drive(config_from_dict({"frames": FRAMES, "camera": {"width": 320, "height": 96}}), 7))
    bag = tmp / "drive"
    with BagWriter(bag) as w:
        for f in frames:
            w.write_frame(f)
    torch.manual_seed(1)
    cfg = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=(64, 64)).validate()
    models = build_models(cfg)
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in frames])
    ckpt = save_checkpoint(tmp / "lite.pt", models)
    params = tmp / "params.yaml"
    params.write_text("objdepth:\n  ros__parameters:\n    perception:\n      score_threshold: 0.5\n")
    return tmp, bag, ckpt, params, [f.stamp_ns for f in frames]


def _numbers(x, prefix=""):
    """Flatten a JSON result to {path: number}, leaving out run-specific inputs."""
    out = {}
    if isinstance(x, dict):
        for k, v in x.items():
            if k != "inputs":
                out.update(_numbers(v, f"{prefix}/{k}"))
    elif isinstance(x, list):
        for i, v in enumerate(x):
            out.update(_numbers(v, f"{prefix}[{i}]"))
    elif isinstance(x, (int, float)) and not isinstance(x, bool):
        out[prefix] = float(x)
    return out


def test_infer_writes_one_prediction_per_frame_with_the_node_topics(setup):
    tmp, bag, ckpt, params, stamps = setup
    out = tmp / "infer"
    assert main(["infer", "--checkpoint", str(ckpt), "--bag", str(bag), "--out", str(out), "--params",
                 str(params)]) == 0
    preds = list(read_predictions(out))
    assert [p.stamp_ns for p in preds] == stamps
    assert all(p.depth.shape == (64, 64) and p.T_odom_camera is not None for p in preds)
    assert main(["infer", "--checkpoint", str(ckpt), "--bag", str(bag), "--out", str(out)]) == 1  # exists
    assert main(["infer", "--checkpoint", str(tmp / "none.pt"), "--bag", str(bag), "--out", str(tmp / "x")]) == 1


def test_replay_through_the_live_node_evaluates_like_offline_inference(setup):
    tmp, bag, ckpt, params, stamps = setup
    offline = tmp / "infer"
    if not offline.exists():
        assert main(["infer", "--checkpoint", str(ckpt), "--bag", str(bag), "--out", str(offline),
                     "--params", str(params)]) == 0
    rec = tmp / "recording"
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    replay_through_node(bag, ckpt, params, rec, env, FRAMES, wait_s=120)
    assert [p.stamp_ns for p in read_predictions(rec)] == stamps
    for what in ("depth", "odom", "objects"):
        results = []
        for pred in (offline, rec):
            js = tmp / f"{what}-{pred.name}.json"
            assert main(["eval", what, "--pred", str(pred), "--gt", str(bag), "--json", str(js)]) == 0
            results.append(_numbers(json.loads(js.read_text())))
        a, b = results
        assert a.keys() == b.keys() and a
        for key in a:
            assert (math.isnan(a[key]) and math.isnan(b[key])) or a[key] == pytest.approx(b[key], rel=1e-5,
                                                                                          abs=1e-6), key
