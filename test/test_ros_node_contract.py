"""What other ROS 2 tools assume of the node, over real rclpy topics in one process.

- depth_image_proc's contract: every depth image has a sibling CameraInfo with the same header and K
  scaled to the depth image, from which depth_image_proc's back-projection gives the node's own cloud;
- one scale: with scale correction on, depth, points, cuboid markers and odometry agree on a synthetic drive
  whose depth and pose networks are both off by the same factor (as self-supervision leaves them);
- REP 103/105: ~/odom is the base's pose in odom, forward along +x;
- live parameters through rclpy's parameter service, read-only ones refused with a reason;
- bad input: a remap to a topic of another type, a mount that is no rotation, a tf mount that cannot be had:
  one clear warning each, and the node keeps publishing.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import cv2
import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from test_ros_node import REMAPS, Camera, Listener, _ns, _overrides

from objdepth_ros.geometry.camera import scale_intrinsics
from objdepth_ros.geometry.frames import KITTI_MOUNT_RPY, KITTI_MOUNT_XYZ, base_odometry, mount_transform
from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.ros.factory import can_publish_live, message_class
from objdepth_ros.ros.node import PerceptionNode
from objdepth_ros.ros.params import PARAMS_BY_NAME
from objdepth_ros.ros.session import RosSession
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

DOMAIN = (os.getpid() + 5) % 200 + 20
NET = (64, 64)
SIZE = (320, 96)


@pytest.fixture(scope="module")
def drive():
    return list(generate_drive(config_from_dict({"frames": 8, "camera": {"width": SIZE[0], "height": SIZE[1]}}), 3))


@pytest.fixture(scope="module")
def models(drive):
    torch.manual_seed(0)
    cfg = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=NET).validate()
    m = build_models(cfg)
    m.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    return m


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, models):
    return save_checkpoint(tmp_path_factory.mktemp("contract") / "lite.pt", models)


@pytest.fixture()
def system(checkpoint):
    nodes = []
    with RosSession(domain_id=DOMAIN, threads=4) as ros:
        def make(perception=None, remaps=REMAPS, **extra):
            node = PerceptionNode(perception, context=ros.context, cli_args=remaps,
                                  parameter_overrides=_overrides(checkpoint, **extra))
            nodes.append(node)
            return ros.add(node)

        yield ros, make, Camera(ros.node("camera")), Listener(ros.node("listener"))
        for node in nodes:
            node.close()


def _depth(msg):
    return np.frombuffer(bytes(msg.data), np.float32).reshape(msg.height, msg.width)


def _cloud(msg):
    rec = np.frombuffer(bytes(msg.data), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<u4")])
    return np.stack([rec["x"], rec["y"], rec["z"]], -1)


def _send(camera, frames, pause=0.05):
    camera.wait_matched()
    for f in frames:
        camera.send(f)
        time.sleep(pause)


def _wait(cond, what, timeout=60.0):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, what
        time.sleep(0.02)


def test_depth_image_proc_contract_sibling_camera_info_and_its_back_projection(system, drive):
    ros, make, camera, out = system
    make(**{"publish.points": True, "points.stride": 1})
    _send(camera, drive[:3])
    depth, infos, clouds = out.wait("depth/image", 3), out.wait("depth/camera_info", 3), out.wait("points", 3)
    K_net = scale_intrinsics(drive[0].K, NET[0] / SIZE[0], NET[1] / SIZE[1])
    by_stamp = {_ns(i.header): i for i in infos}
    for d, cloud in zip(depth, clouds):
        info = by_stamp[_ns(d.header)]  # paired by exact stamp, as depth_image_proc's synchroniser pairs them
        assert info.header.frame_id == d.header.frame_id == cloud.header.frame_id == "camera"
        assert (info.width, info.height) == (d.width, d.height) == NET and d.encoding == "32FC1"
        K = np.reshape(info.k, (3, 3))
        np.testing.assert_allclose(K, K_net, rtol=1e-12)
        np.testing.assert_allclose(np.reshape(info.p, (3, 4))[:, :3], K_net, rtol=1e-12)
        # depth_image_proc PointCloudXyz: X = (u - cx) Z / fx, Y = (v - cy) Z / fy (image_geometry reads P)
        z = _depth(d)
        v, u = np.mgrid[0 : d.height, 0 : d.width]
        P = np.reshape(info.p, (3, 4))
        xyz = np.stack([(u - P[0, 2]) * z / P[0, 0], (v - P[1, 2]) * z / P[1, 1], z], -1).reshape(-1, 3)
        np.testing.assert_allclose(_cloud(cloud), xyz[np.isfinite(z).reshape(-1)], rtol=1e-5, atol=1e-5)


class HalfScaleOracle(Perception):
    """Networks replaced by the drive's truth, DepthNet and PoseNet both at half the metric scale."""

    def __init__(self, models, frames, config):
        super().__init__(models, config)
        self.truth = {f.stamp_ns: f for f in frames}
        self.prev = self.cur = None

    def process(self, stamp_ns, image, K, frame_id):
        self.prev, self.cur = self.cur, self.truth[int(stamp_ns)]
        return super().process(stamp_ns, image, K, frame_id)

    def _depth(self, x):
        return 0.5 * cv2.resize(np.nan_to_num(self.cur.depth, nan=80.0), self.input_size,
                                interpolation=cv2.INTER_NEAREST).astype(np.float32)

    def _pose(self, previous, current):
        T = np.linalg.inv(self.prev.T_odom_camera) @ self.cur.T_odom_camera
        T[:3, 3] *= 0.5
        return T

    def _objects(self, image, K, image_size):
        return [dataclasses.replace(o, track_id=-1, moving=None) for o in self.cur.objects if 2 < o.center[2] < 60]


def test_one_scale_depth_points_markers_and_odometry_agree(system, drive, models):
    ros, make, camera, out = system
    # depth and translation share the factor exactly here, so the translation fit (consistent_translation,
    # tested in test_runtime_perception) is off: the one reported scale alone must make every output metric
    # networks one after the other: "auto" would time the oracle on a blank frame before its first image
    oracle = HalfScaleOracle(models, drive, PerceptionConfig(consistent_translation=False, parallel_networks="off"))
    node = make(oracle, warmup=False, **{"publish.points": True, "points.stride": 1})
    _send(camera, drive, pause=0.1)
    depth, clouds, markers, odom = (out.wait(k, len(drive)) for k in ("depth/image", "points", "objects/markers",
                                                                      "odom"))
    _wait(lambda: node.counters["processed"] == len(drive), node.status())
    status = node.status()
    assert status["scale"] == pytest.approx(2.0, rel=0.01)  # found from the boxes' depth
    k = len(drive) - 1
    truth = drive[k]
    true_depth = cv2.resize(np.nan_to_num(truth.depth, nan=80.0), NET, interpolation=cv2.INTER_NEAREST)
    z = _depth(depth[k])
    assert float(np.median(z / true_depth)) == pytest.approx(1.0, rel=0.01)  # depth is metric again ...
    np.testing.assert_allclose(z, 0.5 * true_depth * status["scale"], rtol=1e-5)  # ... by the reported scale
    # the points of a parked car's pixels lie in that car's marker cuboid
    xyz = _cloud(clouds[k]).reshape(NET[1], NET[0], 3)
    parked = [o for o in truth.objects if o.moving is False and 2 < o.center[2] < 40]
    assert parked
    car = max(parked, key=lambda o: (o.box2d[2] - o.box2d[0]) * (o.box2d[3] - o.box2d[1]))
    sx, sy = NET[0] / SIZE[0], NET[1] / SIZE[1]
    l, t, r, b = car.box2d
    patch = xyz[int(t * sy) + 1 : int(b * sy), int(l * sx) + 1 : int(r * sx)].reshape(-1, 3)
    lines = np.concatenate([[[p.x, p.y, p.z] for p in m.points] for m in markers[k].markers if m.type == 5])
    cuboids = list(lines.reshape(-1, 24, 3))  # each class's line list holds 24 points a box
    corners = min(cuboids, key=lambda c: np.linalg.norm(c.mean(0) - car.center))
    inside = np.all((patch >= corners.min(0) - 0.3) & (patch <= corners.max(0) + 0.3), axis=1)
    assert inside.mean() > 0.5, (inside.mean(), corners.min(0), corners.max(0))
    # odometry: the base's true motion in odom (REP 103/105), metric
    M = mount_transform(KITTI_MOUNT_XYZ, KITTI_MOUNT_RPY)
    T_true = base_odometry(np.linalg.inv(drive[0].T_odom_camera) @ truth.T_odom_camera, M)
    p = odom[k].pose.pose.position
    assert odom[k].child_frame_id == "base_link" and p.x > 3.0  # forward is +x
    np.testing.assert_allclose([p.x, p.y, p.z], T_true[:3, 3], atol=0.02 * k)


def _set(client, **values):
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    _wait(future.done, "no answer from the parameter service", 20.0)
    return future.result().results


def test_live_parameters_change_through_the_parameter_service_and_read_only_ones_are_refused(system, drive):
    ros, make, camera, out = system
    node = make(**{"perception.score_threshold": 0.0})
    decode, used = node.perception.models.objects.decode, []

    def spy(*args, **kwargs):  # which threshold and NMS IoU ObjectNet's decoding gets, frame by frame
        used.append((kwargs.get("score_thresh"), kwargs.get("nms_iou")))
        return decode(*args, **kwargs)

    node.perception.models.objects.decode = spy
    client = AsyncParameterClient(ros.node("param_client"), "/objdepth")
    assert client.wait_for_services(20.0)
    _send(camera, drive[:2])
    out.wait("depth_colormap", 2)
    _wait(lambda: node.counters["processed"] == 2, node.status())
    assert all(len(m.markers) > 1 for m in out.got["objects/markers"][:2])  # threshold 0: cuboids everywhere
    (ro,) = _set(client, queue_size=7)
    assert not ro.successful and "read-only" in ro.reason and node.get_parameter("queue_size").value == 20
    (bad,) = _set(client, **{"perception.score_threshold": 2.0})
    assert not bad.successful and "[0, 1]" in bad.reason
    (bad,) = _set(client, **{"perception.nms_iou": 0.0})
    assert not bad.successful and "(0, 1]" in bad.reason
    results = _set(client, **{"perception.score_threshold": 1.0, "perception.nms_iou": 0.3, "publish.colormap": False,
                              "perception.scale_correction": False, "publish.points": True})
    assert all(r.successful for r in results)
    n_cmap = len(out.got["depth_colormap"])
    _send(camera, drive[2:4])
    out.wait("points", 2)  # switched on live
    _wait(lambda: node.counters["processed"] == 4, node.status())
    assert used == [(0.0, None), (0.0, None), (1.0, 0.3), (1.0, 0.3)]  # applied between two frames
    time.sleep(0.3)
    assert len(out.got["depth_colormap"]) == n_cmap  # switched off live
    assert node.perception.config.scale_correction is False and node.status()["scale"] == 1.0
    assert node.get_parameter("perception.score_threshold").value == 1.0
    for name, p in PARAMS_BY_NAME.items():
        assert node.describe_parameter(name).read_only == (not p.live)


@pytest.mark.parametrize("where", ["other process", "this process"])
def test_an_input_remapped_to_a_topic_of_another_type_is_reported_and_the_node_runs_on(system, drive, where):
    ros, make, camera, out = system
    String = message_class("std_msgs/msg/String")
    # another rclpy context is another DDS participant, as another process would be; in this one, DDS refuses
    # the node's subscription outright (a topic has one type per process)
    other = RosSession(domain_id=DOMAIN, threads=1) if where == "other process" else None
    try:
        owner = other.node("wrong") if other else ros.node("wrong")
        owner.create_publisher(String, "/camera/not_an_image", 10)
        node = make(remaps=["--ros-args", "-r", "image:=/camera/not_an_image", "-r",
                            "camera_info:=/camera/camera_info"], log_throttle_s=60.0)
        assert node.image_topic == "/camera/not_an_image"
        _wait(lambda: node.counters["wrong_type_inputs"] >= 2, "the wrong type was not noticed twice", 30.0)
        texts = [t for k, t in node.warnings if k.startswith("type-")]
        assert len(texts) == 1, texts  # throttled: one line for the problem, however often it is seen
        assert "sensor_msgs/msg/Image" in texts[0] and "image:=" in texts[0]
        if other:
            assert "std_msgs/msg/String" in texts[0]
        n = len(out.wait("status", 1))
        assert len(out.wait("status", n + 1)) > n  # the node runs on (status every second)
    finally:
        if other:
            other.close()


def test_a_mount_that_is_no_rotation_is_reported_and_the_default_mount_used(system, drive):
    ros, make, camera, out = system
    node = make(**{"camera_mount.rpy": [float("nan"), 0.0, 0.0]})
    texts = [t for k, t in node.warnings if k == "mount-param"]
    assert len(texts) == 1 and "camera_mount.rpy" in texts[0] and "default" in texts[0]
    _send(camera, drive[:2])
    odom = out.wait("odom", 2)
    assert [m.child_frame_id for m in odom] == ["base_link", "base_link"]
    np.testing.assert_allclose(node.mount.T, mount_transform(KITTI_MOUNT_XYZ, KITTI_MOUNT_RPY))


def test_a_tf_mount_that_never_comes_is_reported_once_and_the_parameters_used(system, drive, monkeypatch):
    ros, make, camera, out = system
    import objdepth_ros.ros.mount as mount

    monkeypatch.setattr(mount, "MISSING_GRACE_S", 0.0)
    node = make(**{"camera_mount.source": "tf", "base_frame": "no_such_base", "log_throttle_s": 60.0})
    _send(camera, drive[:3])
    out.wait("odom", 3)
    _wait(lambda: node.counters["processed"] == 3, node.status())
    kinds = [k for k, _ in node.warnings]
    if can_publish_live("tf2_msgs/msg/TFMessage"):
        assert kinds.count("mount-missing") == 1  # throttled: one line, not one per frame
        assert "no_such_base -> camera" in dict(node.warnings)["mount-missing"]
    else:
        assert kinds.count("mount-no-tf2") == 1 and "tf2_msgs" in dict(node.warnings)["mount-no-tf2"]
    assert not node.mount.from_tf and [m.child_frame_id for m in out.got["odom"]] == ["no_such_base"] * 3
    assert json.loads(json.dumps(node.status()))["mount"] == "parameters"
    assert PARAMS_BY_NAME["camera_mount.source"].default == "parameters"


LIVE_TF = can_publish_live("tf2_msgs/msg/TFMessage")
LIVE_DETECTIONS = can_publish_live("vision_msgs/msg/Detection3DArray")


@pytest.mark.skipif(not (LIVE_TF and LIVE_DETECTIONS),
                    reason="tf2_msgs / vision_msgs cannot be imported (no pip wheels: a system ROS, or "
                           "objdepth build-interfaces)")
def test_tf_and_detections_are_published_live_where_their_packages_import(system, drive):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from objdepth_ros.msgs.convert import pose_to_matrix

    ros, make, camera, out = system
    node = make()
    listener = ros.node("tf_listener")
    got = {"/tf": [], "/tf_static": [], "/objdepth/objects": []}
    TF = message_class("tf2_msgs/msg/TFMessage")
    latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    listener.create_subscription(TF, "/tf", got["/tf"].append, 100)
    listener.create_subscription(TF, "/tf_static", got["/tf_static"].append, latched)
    listener.create_subscription(message_class("vision_msgs/msg/Detection3DArray"), "/objdepth/objects",
                                 got["/objdepth/objects"].append, 100)
    _send(camera, drive[:3])
    odom, markers = out.wait("odom", 3), out.wait("objects/markers", 3)
    _wait(lambda: len(got["/tf"]) >= 3 and got["/tf_static"] and len(got["/objdepth/objects"]) >= 3, got)
    (static,) = got["/tf_static"][0].transforms
    assert (static.header.frame_id, static.child_frame_id) == ("base_link", "camera")
    np.testing.assert_allclose(pose_to_matrix(static.transform), node.mount.T, atol=1e-9)
    for tf, o in zip(got["/tf"], odom):
        (t,) = tf.transforms
        assert (t.header.frame_id, t.child_frame_id, _ns(t.header)) == ("odom", "base_link", _ns(o.header))
        np.testing.assert_allclose(pose_to_matrix(t.transform), pose_to_matrix(o.pose.pose), atol=1e-9)
    for det, mk in zip(got["/objdepth/objects"], markers):
        assert det.header.frame_id == "camera" and len(det.detections) == (len(mk.markers) - 1) // 2


@pytest.mark.skipif(not LIVE_TF, reason="tf2_msgs cannot be imported")
def test_a_mount_on_tf_static_is_looked_up_and_used(system, drive):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    ros, make, camera, out = system
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    robot = ros.node("robot_state").create_publisher(message_class("tf2_msgs/msg/TFMessage"), "/tf_static", latched)
    T = mount_transform([0.5, 0.0, 1.2], [-np.pi / 2, 0.0, -np.pi / 2])
    b = camera.b
    robot.publish(b.make("tf2_msgs/msg/TFMessage", transforms=[
        b.transform_stamped(mount_transform([0.5, 0.0, 1.2], [0, 0, 0]), "base_link", "camera_link", 0),
        b.transform_stamped(mount_transform([0, 0, 0], [-np.pi / 2, 0.0, -np.pi / 2]), "camera_link", "camera", 0)]))
    node = make(**{"camera_mount.source": "tf"})
    _wait(lambda: len(node.mount.tree) >= 2, "the static transforms did not arrive")
    _send(camera, drive[:2])
    out.wait("odom", 2)
    assert node.mount.from_tf and node.status()["mount"] == "tf"
    np.testing.assert_allclose(node.mount.T, T, atol=1e-9)
    assert not [k for k, _ in node.warnings if k.startswith("mount")]
