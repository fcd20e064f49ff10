"""The package layout that ament_python/colcon and pip both rely on."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from objdepth_ros.cli import main
from objdepth_ros.records import ObjectBox

ROOT = Path(__file__).resolve().parents[1]


def test_package_xml_declares_ament_python_and_runtime_deps():
    root = ET.parse(ROOT / "package.xml").getroot()
    assert root.get("format") == "3"
    assert root.findtext("name") == "objdepth_ros"
    assert root.find("export/build_type").text == "ament_python"
    deps = {e.text for e in root.findall("exec_depend")}
    assert {"rclpy", "sensor_msgs", "visualization_msgs", "nav_msgs", "geometry_msgs", "std_msgs"} <= deps
    assert (ROOT / "resource" / "objdepth_ros").is_file()


def test_cli_without_command_prints_help(capsys):
    assert main([]) == 2
    assert "objdepth" in capsys.readouterr().out


def test_object_pose_is_a_proper_rotation_about_y_at_the_geometric_centre():
    box = ObjectBox("Car", 3, np.array([1.0, 1.5, 20.0]), np.array([4.0, 1.5, 1.7]), 0.7, np.zeros(4))
    L = box.pose()
    R = L[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    # the object's +x axis (its length) turns towards -z for positive rotation_y (KITTI convention)
    np.testing.assert_allclose(R @ [1, 0, 0], [np.cos(0.7), 0, -np.sin(0.7)], atol=1e-12)
    np.testing.assert_allclose(box.location, [1.0, 2.25, 20.0])
    np.testing.assert_allclose(box.alpha, 0.7 - np.arctan2(1.0, 20.0))


def test_scale_intrinsics_numpy_and_torch_agree():
    import torch

    from objdepth_ros.geometry.camera import scale_intrinsics

    K = np.array([[721.5, 0, 609.6], [0, 721.5, 172.9], [0, 0, 1.0]])
    expected = np.array([[721.5 * 0.5, 0, 609.6 * 0.5], [0, 721.5 * 0.25, 172.9 * 0.25], [0, 0, 1.0]])
    np.testing.assert_allclose(scale_intrinsics(K, 0.5, 0.25), expected)
    Kt = torch.tensor(K, dtype=torch.float32).expand(2, 3, 3)
    np.testing.assert_allclose(scale_intrinsics(Kt, 0.5, 0.25)[1].numpy(), expected, rtol=1e-6)
