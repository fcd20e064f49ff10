"""REP 103/105 frames: the camera mount, base odometry, /tf lookups, and `objdepth eval odom` on base odometry.

No rclpy needed: the conversions (geometry.frames) and the bag round trip (bag) are what the node and
`objdepth infer` write; the live node's side is in test_ros_node_frames.py.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from objdepth_ros.bag.readers import read_predictions
from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.cli import main
from objdepth_ros.evaluation.odometry import evaluate_odometry
from objdepth_ros.geometry.frames import (
    KITTI_MOUNT_RPY,
    KITTI_MOUNT_XYZ,
    MountError,
    TransformTree,
    base_odometry,
    base_step,
    camera_odometry,
    check_rigid,
    mount_transform,
    quaternion_matrix,
    rpy_matrix,
)
from objdepth_ros.geometry.se3 import matrix_to_quaternion
from objdepth_ros.records import Prediction
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

M = mount_transform(KITTI_MOUNT_XYZ, KITTI_MOUNT_RPY)


def test_the_default_mount_is_an_optical_frame_looking_forward_at_kitti_height():
    R = M[:3, :3]
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-12)  # optical z (forward) = base x
    np.testing.assert_allclose(R @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # optical x (right) = base -y
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, -1], atol=1e-12)  # optical y (down) = base -z
    assert M[2, 3] == pytest.approx(1.65)  # KITTI's cameras are 1.65 m above the road
    check_rigid(M)
    # rpy composes as tf2/URDF do: Rz(yaw) Ry(pitch) Rx(roll)
    r, p, y = 0.3, -0.2, 1.1
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rpy_matrix(r, p, y), Rz @ Ry @ Rx, atol=1e-12)


def test_camera_forward_motion_is_base_x_and_the_conversion_inverts_exactly():
    T_cam = np.eye(4)
    T_cam[:3, 3] = [0.0, 0.0, 5.0]  # 5 m along the optical axis
    T_base = base_odometry(T_cam, M)
    np.testing.assert_allclose(T_base[:3, 3], [5.0, 0.0, 0.0], atol=1e-12)  # REP 103: forward is +x
    np.testing.assert_allclose(T_base[:3, :3], np.eye(3), atol=1e-12)
    yaw = np.eye(4)
    yaw[:3, :3] = rpy_matrix(0.0, -0.2, 0.0)  # the camera turns by -0.2 rad about its own y axis (down) ...
    T_base = base_odometry(yaw, M)
    np.testing.assert_allclose(T_base[:3, :3], rpy_matrix(0.0, 0.0, 0.2), atol=1e-12)  # ... = +0.2 about base z (up)
    rng = np.random.default_rng(0)
    for _ in range(5):
        T = mount_transform(rng.normal(size=3), rng.normal(size=3))
        np.testing.assert_allclose(camera_odometry(base_odometry(T, M), M), T, atol=1e-12)
        np.testing.assert_allclose(base_step(T, M), base_odometry(T, M), atol=1e-12)


def test_mounts_that_are_no_rotation_are_refused():
    with pytest.raises(MountError, match="rpy"):
        mount_transform([0, 0, 1], [float("nan"), 0, 0])
    with pytest.raises(MountError, match="xyz"):
        mount_transform([0, 1], [0, 0, 0])
    bad = np.eye(4)
    bad[:3, :3] *= 2.0
    with pytest.raises(MountError, match="not a rotation"):
        check_rigid(bad)
    with pytest.raises(MountError, match="not a rotation"):
        quaternion_matrix([0, 0, 0, 0])
    np.testing.assert_allclose(quaternion_matrix([0, 0, 0, 1.005]), np.eye(3), atol=1e-12)  # within tf2's 1 %


def test_transform_tree_chains_mounts_both_ways():
    tree = TransformTree()
    q = matrix_to_quaternion(M[:3, :3])
    tree.set("base_link", "camera_link", (1.0, -0.2, 1.5), (0, 0, 0, 1))
    tree.set("camera_link", "camera_optical", (0, 0, 0), q)
    T = tree.lookup("base_link", "camera_optical")
    want = np.eye(4)
    want[:3, 3] = [1.0, -0.2, 1.5]
    want[:3, :3] = M[:3, :3]
    np.testing.assert_allclose(T, want, atol=1e-12)
    np.testing.assert_allclose(tree.lookup("camera_optical", "base_link"), np.linalg.inv(want), atol=1e-12)
    assert tree.lookup("base_link", "somewhere_else") is None
    with pytest.raises(MountError, match="not a rotation"):
        tree.set("base_link", "camera_link", (0, 0, 0), (0, 0, 0, 0))
    np.testing.assert_allclose(tree.lookup("base_link", "camera_optical"), want, atol=1e-12)  # refused: kept


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("frames")
    frames = list(generate_drive(config_from_dict({"frames": 10, "camera": {"width": 64, "height": 32}}), 11))
    gt = root / "gt"
    with BagWriter(gt) as bag:
        for f in frames:
            bag.write_frame(f)
    return root, gt, frames


def _write(path, frames, poses, **writer):
    with BagWriter(path, **writer) as bag:
        for f, T in zip(frames, poses):
            bag.write_prediction(Prediction(f.stamp_ns, f.frame_id, np.full((8, 16), 5.0, np.float32), f.K / 4, [], T))


def _odom(root, pred, gt, name):
    js = root / f"{name}.json"
    assert main(["eval", "odom", "--pred", str(pred), "--gt", str(gt), "--json", str(js)]) == 0
    return json.loads(js.read_text())


@pytest.mark.parametrize("mount", ["kitti", "tilted"])
def test_eval_odom_compares_base_odometry_with_gt_camera_odometry(drive, mount):
    root, gt, frames = drive
    T_mount = M if mount == "kitti" else mount_transform([0.3, 0.1, 1.2], [-math.pi / 2 + 0.1, 0.05, -math.pi / 2])
    cam0 = np.linalg.inv(frames[0].T_odom_camera)
    truth = [cam0 @ f.T_odom_camera for f in frames]
    exact = root / f"exact_{mount}.mcap"
    _write(exact, frames, truth, T_base_camera=T_mount)
    back = list(read_predictions(exact))
    for p, T in zip(back, truth):
        np.testing.assert_allclose(p.T_odom_camera, T, atol=1e-9)
    r = _odom(root, exact, gt, f"exact_{mount}")
    assert r["ate"] == pytest.approx(0.0, abs=1e-6) and r["scale_ratio"] == pytest.approx(1.0, abs=1e-6)
    assert r["snippet_ate"]["mean"] == pytest.approx(0.0, abs=1e-6)
    # a drifting, half-scale trajectory scores as the camera trajectory itself does
    bad = []
    for k, T in enumerate(truth):
        B = T.copy()
        B[:3, 3] = 0.5 * T[:3, 3] + [0.01 * k, 0.0, 0.0]
        bad.append(B)
    drifted = root / f"drift_{mount}.mcap"
    _write(drifted, frames, bad, T_base_camera=T_mount)
    r = _odom(root, drifted, gt, f"drift_{mount}")
    want = evaluate_odometry([(np.stack([f.T_odom_camera for f in frames]), np.stack(bad))], [gt.name])
    for key in ("ate", "rte", "scale_ratio"):
        assert r[key] == pytest.approx(want[key], rel=1e-6, abs=1e-9), key
    assert r["snippet_ate"]["mean"] == pytest.approx(want["snippet_ate"]["mean"], rel=1e-6, abs=1e-9)
    assert r["scale_ratio"] == pytest.approx(0.5, rel=0.05)
