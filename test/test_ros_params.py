"""Node parameters: the YAML template equals the table, sentinels map to the runtime settings, and every
parameter is declared with its description on a real node."""

from __future__ import annotations

import os

import pytest
from rclpy.node import Node

from objdepth_ros.ros.params import (
    PARAMS,
    adapter_config,
    check_live_value,
    declare_parameters,
    defaults,
    perception_config,
    read_params_file,
)
from objdepth_ros.ros.session import RosSession

DOMAIN = (os.getpid() + 3) % 200 + 20


def test_the_yaml_template_lists_every_parameter_with_its_default():
    assert read_params_file("config/objdepth_node.yaml") == defaults()


def test_sentinels_mean_the_checkpoints_values_and_settings_map_through():
    cfg = perception_config({})
    assert (cfg.precision, cfg.channels_last, cfg.score_threshold, cfg.nms_iou, cfg.input_size) == (
        "auto", None, None, None, None)
    assert perception_config({"perception.nms_iou": 0.3}).nms_iou == 0.3
    assert check_live_value("perception.nms_iou", 0.3) is None and check_live_value("perception.nms_iou", -1.0) is None
    for bad in (0.0, 1.5, -0.5):
        assert "perception.nms_iou must be -1" in check_live_value("perception.nms_iou", bad)
    assert perception_config({"precision": ""}).precision is None  # empty: the checkpoint's
    cfg = perception_config({"precision": "bf16", "memory_format": "channels_last", "perception.score_threshold": 0.3,
                             "perception.input_size": [320, 96], "perception.window": 4, "device": "auto"})
    assert (cfg.precision, cfg.channels_last, cfg.score_threshold, cfg.input_size, cfg.window, cfg.device) == (
        "bf16", True, 0.3, (320, 96), 4, "auto")
    assert perception_config({"memory_format": "nchw"}).channels_last is False
    assert perception_config({}).parallel_networks == "auto"
    assert perception_config({"parallel_networks": "off", "precision": "fp16"}).parallel_networks == "off"
    a = adapter_config({"online_finetune.enabled": True, "online_finetune.lr": 1e-4})
    assert a.enabled and a.lr == 1e-4


def test_bad_values_and_unknown_names_are_rejected_clearly(tmp_path):
    with pytest.raises(ValueError, match="memory_format"):
        perception_config({"memory_format": "nhwc"})
    with pytest.raises(ValueError, match="input_size"):
        perception_config({"perception.input_size": [100, 96]})
    with pytest.raises(ValueError, match="parallel_networks must be one of"):
        perception_config({"parallel_networks": "yes"})
    bad = tmp_path / "p.yaml"
    bad.write_text("objdepth:\n  ros__parameters:\n    perception:\n      windw: 3\n")
    with pytest.raises(ValueError, match="perception.windw"):
        read_params_file(bad)
    with pytest.raises(FileNotFoundError):
        read_params_file(tmp_path / "none.yaml")


def test_wildcard_and_node_sections_merge_node_last(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    device: cuda\n    queue_size: 4\n"
                 "objdepth:\n  ros__parameters:\n    queue_size: 7\n")
    assert read_params_file(f) == {"device": "cuda", "queue_size": 7}


def test_every_parameter_is_declared_with_a_description_and_params_files_apply(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("objdepth:\n  ros__parameters:\n    queue_size: 9\n    perception:\n      static_speed: 2.5\n")
    with RosSession(["prog", "--ros-args", "--params-file", str(f)], domain_id=DOMAIN) as ros:
        node = Node("objdepth", context=ros.context)
        values = declare_parameters(node)
        assert values["queue_size"] == 9 and values["perception.static_speed"] == 2.5
        assert values["image_transport"] == "raw" and values["image_topic"] == ""  # inputs are remapped names
        for p in PARAMS:
            d = node.describe_parameter(p.name)
            assert d.description == p.description and d.read_only == (not p.live)
        node.destroy_node()


def test_node_help_lists_every_parameter(capsys):
    from objdepth_ros.ros.main import node_main

    assert node_main(["--help"]) == 0
    text = capsys.readouterr().out
    assert all(f"  {p.name} (" in text for p in PARAMS)
