"""launch/objdepth.launch.py: its arguments name real node parameters and inputs (always, by reading the file),
it is installed to share/, and (where `launch` and `launch_ros` import) it builds the node it says."""

from __future__ import annotations

import ast
import importlib.util
import re
from pathlib import Path

import pytest

from objdepth_ros.ros.params import CAMERA_INFO_INPUT, IMAGE_INPUT, NODE_NAME, PARAMS_BY_NAME

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch" / "objdepth.launch.py"
LAUNCH_LEVEL = {"params_file", "namespace"}  # arguments of the launch itself, not of the node


def _constant(tree: ast.Module, name: str):
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"{LAUNCH.name} has no {name}")


def _declared(tree: ast.Module) -> list[str]:
    return [call.args[0].value for call in ast.walk(tree)
            if isinstance(call, ast.Call) and getattr(call.func, "id", None) == "DeclareLaunchArgument"]


def test_launch_arguments_name_real_node_parameters_and_inputs():
    tree = ast.parse(LAUNCH.read_text())
    declared = _declared(tree)
    params, remaps = _constant(tree, "PARAMETER_ARGUMENTS"), _constant(tree, "REMAP_ARGUMENTS")
    assert set(declared) == LAUNCH_LEVEL | set(params) | set(remaps) and len(declared) == len(set(declared))
    assert {"params_file", "checkpoint", "namespace", "image", "camera_info"} <= set(declared)
    assert all(p in PARAMS_BY_NAME for p in params.values())  # each sets a real parameter of the node
    assert set(remaps.values()) == {IMAGE_INPUT, CAMERA_INFO_INPUT}  # each remaps a real input name
    assert _constant(tree, "NODE_NAME") == NODE_NAME
    setup = (ROOT / "setup.py").read_text()
    assert re.search(rf'"{_constant(tree, "EXECUTABLE")} = objdepth_ros\.ros\.main:node_main"', setup)
    assert 'f"share/{PACKAGE}/launch", glob("launch/*.launch.py")' in setup  # installed to share/
    assert "/config/objdepth_node.yaml" in LAUNCH.read_text() and (ROOT / "config" / "objdepth_node.yaml").is_file()


@pytest.mark.skipif(importlib.util.find_spec("launch") is None or importlib.util.find_spec("launch_ros") is None,
                    reason="launch / launch_ros cannot be imported (no pip wheels; a system ROS has them)")
def test_launch_file_parses_and_builds_the_node_with_remaps_and_overrides(tmp_path):
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch_ros.actions import Node

    from launch import LaunchContext

    spec = importlib.util.spec_from_file_location("objdepth_launch", LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    args = [e for e in description.entities if isinstance(e, DeclareLaunchArgument)]
    assert {a.name for a in args} == set(_declared(ast.parse(LAUNCH.read_text())))
    context = LaunchContext()
    params = tmp_path / "p.yaml"
    params.write_text("objdepth:\n  ros__parameters:\n    queue_size: 3\n")
    values = {"params_file": str(params), "checkpoint": "model.pt", "namespace": "robot1",
              "image": "/cam/image_raw", "camera_info": "/cam/camera_info", "image_transport": ""}
    context.launch_configurations.update(values)
    (opaque,) = [e for e in description.entities if isinstance(e, OpaqueFunction)]
    (node,) = [e for e in opaque.execute(context) if isinstance(e, Node)]
    assert node.node_package == "objdepth_ros" and node.node_executable == "objdepth_node"
    node._perform_substitutions(context)
    assert node.expanded_node_namespace == "/robot1" and node.node_name.endswith(NODE_NAME)
    assert dict(node.expanded_remapping_rules) == {IMAGE_INPUT: "/cam/image_raw", CAMERA_INFO_INPUT: "/cam/camera_info"}
