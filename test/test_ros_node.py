"""The objdepth node over real rclpy topics: a camera node publishes, the node answers on its outputs.

Lite networks (random weights, fitted anchors) on a small synthetic drive; what is checked is the node's
contract: stamps, frame ids, encodings, sizes, scaled intrinsics, bad input, the bounded queue, online
fine-tuning, the params file, recording and a clean Ctrl-C.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from objdepth_ros.bag.readers import read_predictions
from objdepth_ros.geometry.camera import scale_intrinsics
from objdepth_ros.model.checkpoint import load_checkpoint, save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.ros.factory import message_class, rclpy_builder
from objdepth_ros.ros.node import PerceptionNode
from objdepth_ros.ros.session import RosSession
from objdepth_ros.ros.sync import Pair
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

DOMAIN = (os.getpid() + 2) % 200 + 20
NET = (64, 64)
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
REMAPS = ["--ros-args", "-r", "image:=/camera/image_raw", "-r", "camera_info:=/camera/camera_info"]
Image = message_class("sensor_msgs/msg/Image")
CameraInfo = message_class("sensor_msgs/msg/CameraInfo")


@pytest.fixture(scope="module")
def drive():
    return list(generate_drive(config_from_dict({"frames": 8, "camera": {"width": 320, "height": 96}}), 5))


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, drive):
    torch.manual_seed(0)
    cfg = dataclasses.replace(ModelConfig.from_yaml("config/model_lite.yaml"), input_size=NET).validate()
    models = build_models(cfg)
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    return save_checkpoint(tmp_path_factory.mktemp("node") / "lite.pt", models)


class Listener:
    """Subscribes (reliable) to the node's outputs and keeps every message."""

    TOPICS = {"depth/image": "sensor_msgs/msg/Image", "depth/camera_info": "sensor_msgs/msg/CameraInfo",
              "depth_colormap": "sensor_msgs/msg/Image", "objects/markers": "visualization_msgs/msg/MarkerArray",
              "odom": "nav_msgs/msg/Odometry", "points": "sensor_msgs/msg/PointCloud2", "status": "std_msgs/msg/String",
              "finetune/status": "std_msgs/msg/String"}

    def __init__(self, node):
        self.got = {k: [] for k in self.TOPICS}
        self.lock = threading.Lock()
        for key, msgtype in self.TOPICS.items():
            node.create_subscription(message_class(msgtype), f"/objdepth/{key}",
                                     lambda m, k=key: self._add(k, m), RELIABLE)

    def _add(self, key, msg):
        with self.lock:
            self.got[key].append(msg)

    def wait(self, key, n, timeout=30.0):
        end = time.monotonic() + timeout
        while len(self.got[key]) < n and time.monotonic() < end:
            time.sleep(0.02)
        return self.got[key]


class Camera:
    """A camera driver stand-in: publishes image + CameraInfo with one header per frame."""

    def __init__(self, node):
        self.b = rclpy_builder()
        self.img = node.create_publisher(Image, "/camera/image_raw", RELIABLE)
        self.info = node.create_publisher(CameraInfo, "/camera/camera_info", RELIABLE)

    def wait_matched(self, timeout=20.0):
        end = time.monotonic() + timeout
        while self.img.get_subscription_count() == 0 or self.info.get_subscription_count() == 0:
            assert time.monotonic() < end, "the node did not subscribe"
            time.sleep(0.02)

    def send(self, frame, stamp=None, *, encoding="rgb8", image=None, K=None, info_size=None, info=True,
             frame_id=None, edit_info=None):
        stamp = frame.stamp_ns if stamp is None else stamp
        header = self.b.header(stamp, frame_id or frame.frame_id)
        pixels = frame.image if image is None else image
        self.img.publish(self.b.image(pixels, encoding, header))
        if info:
            w, h = info_size or (pixels.shape[1], pixels.shape[0])
            msg = self.b.camera_info(frame.K if K is None else K, w, h, header)
            if edit_info is not None:
                edit_info(msg)
            self.info.publish(msg)


def _ns(header):
    return header.stamp.sec * 10**9 + header.stamp.nanosec


def _overrides(checkpoint, **extra):
    values = {"checkpoint": str(checkpoint), "perception.score_threshold": 0.5, "status_period_s": 1.0,
              "log_throttle_s": 0.0, "queue_size": 20, **extra}
    return [Parameter(k, value=v) for k, v in values.items()]


@pytest.fixture()
def system(checkpoint):
    """(session, node factory, camera, listener); nodes are closed at the end."""
    nodes = []
    with RosSession(domain_id=DOMAIN, threads=4) as ros:
        def make(remaps=REMAPS, **extra):
            node = PerceptionNode(context=ros.context, parameter_overrides=_overrides(checkpoint, **extra),
                                  cli_args=remaps)
            nodes.append(node)
            return ros.add(node)

        camera = Camera(ros.node("camera"))
        listener = Listener(ros.node("listener"))
        yield ros, make, camera, listener
        for node in nodes:
            node.close()


def test_views_are_built_only_while_someone_subscribes_to_them(checkpoint, drive):
    """Colormap, markers and points are built lazily (as camera drivers publish): with only depth and odometry
    subscribed, none is made; once a markers subscriber appears, markers arrive for the next frames."""
    with RosSession(domain_id=DOMAIN, threads=4) as ros:
        node = ros.add(PerceptionNode(context=ros.context, cli_args=REMAPS,
                                      parameter_overrides=_overrides(checkpoint, **{"publish.points": True})))
        try:
            built = {"colormap": 0, "markers": 0, "points": 0}

            def counting(name, real, counts=lambda *a: True):
                def wrapper(*args, **kwargs):
                    built[name] += bool(counts(*args))
                    return real(*args, **kwargs)
                return wrapper

            node.build.marker_array = counting("markers", node.build.marker_array)
            node.build.point_cloud2 = counting("points", node.build.point_cloud2)
            node.build.image = counting("colormap", node.build.image, lambda arr, encoding, *rest: encoding == "rgb8")
            listen = ros.node("listener")
            got = {"depth/image": [], "odom": [], "objects/markers": []}
            for key, msgtype in (("depth/image", "sensor_msgs/msg/Image"), ("odom", "nav_msgs/msg/Odometry")):
                listen.create_subscription(message_class(msgtype), f"/objdepth/{key}", got[key].append, RELIABLE)
            camera = Camera(ros.node("camera"))
            camera.wait_matched()
            for frame in drive[:3]:
                camera.send(frame)
                time.sleep(0.05)
            _wait_counter(node, "processed", 3)
            assert _wait_len(got["depth/image"], 3) and _wait_len(got["odom"], 3)
            assert built == {"colormap": 0, "markers": 0, "points": 0}
            listen.create_subscription(message_class("visualization_msgs/msg/MarkerArray"), "/objdepth/objects/markers",
                                       got["objects/markers"].append, RELIABLE)
            end = time.monotonic() + 20
            while node.pubs["markers"].get_subscription_count() == 0:
                assert time.monotonic() < end, "the markers subscriber was not matched"
                time.sleep(0.02)
            for frame in drive[3:6]:
                camera.send(frame)
                time.sleep(0.05)
            _wait_counter(node, "processed", 6)
            assert _wait_len(got["objects/markers"], 3)
            assert built["markers"] == 3 and built["colormap"] == 0 and built["points"] == 0
        finally:
            node.close()


def _wait_len(items, n, timeout=20.0):
    end = time.monotonic() + timeout
    while len(items) < n and time.monotonic() < end:
        time.sleep(0.02)
    return len(items) >= n


def test_frames_in_give_depth_info_markers_and_odometry_with_the_input_header(system, drive):
    ros, make, camera, out = system
    node = make(**{"publish.points": True})
    camera.wait_matched()
    for frame in drive[:4]:
        camera.send(frame)
        time.sleep(0.05)
    depth = out.wait("depth/image", 4)
    for key in ("depth/camera_info", "depth_colormap", "objects/markers", "odom", "points"):
        out.wait(key, 4)
    stamps = [f.stamp_ns for f in drive[:4]]
    assert [_ns(m.header) for m in depth] == stamps
    assert all(m.encoding == "32FC1" and (m.width, m.height) == NET and m.step == 4 * NET[0] for m in depth)
    assert all(m.header.frame_id == "camera" for m in depth)
    d = np.frombuffer(bytes(depth[0].data), np.float32).reshape(NET[1], NET[0])
    assert np.isfinite(d).all() and d.min() >= 0.1 - 1e-4 and d.max() <= 80.0 + 1e-3
    infos = out.got["depth/camera_info"]
    assert [_ns(m.header) for m in infos] == stamps and all(m.header.frame_id == "camera" for m in infos)
    K_net = scale_intrinsics(drive[0].K, NET[0] / 320, NET[1] / 96)
    np.testing.assert_allclose(np.reshape(infos[0].k, (3, 3)), K_net, rtol=1e-9)
    assert (infos[0].width, infos[0].height) == NET
    cmap = out.got["depth_colormap"]
    assert all(m.encoding == "rgb8" and (m.width, m.height) == NET for m in cmap)
    assert [_ns(m.header) for m in cmap] == stamps
    markers = out.got["objects/markers"]
    assert [_ns(m.markers[0].header) for m in markers] == stamps
    assert all(m.markers[0].action == 3 for m in markers)  # DELETEALL first
    assert any(len(m.markers) > 1 for m in markers)
    # per frame: one line list per class with 24 points a box, and one label a box
    assert all(sum(len(mk.points) for mk in m.markers if mk.type == 5) == 24 * sum(mk.type == 9 for mk in m.markers)
               for m in markers)
    odom = out.got["odom"]
    assert [_ns(m.header) for m in odom] == stamps
    assert all(m.header.frame_id == "odom" and m.child_frame_id == "base_link" for m in odom)  # REP 105
    p0 = odom[0].pose.pose
    np.testing.assert_allclose([p0.position.x, p0.position.y, p0.position.z, p0.orientation.w], [0, 0, 0, 1],
                               atol=1e-12)
    points = out.got["points"]
    assert points[0].width == (NET[0] // 4) * (NET[1] // 4)
    assert [f.name for f in points[0].fields] == ["x", "y", "z", "rgb"]
    status = json.loads(out.wait("status", 1)[-1].data)
    assert status["processed"] >= 1 and status["pairing"]["paired_exact"] >= 1
    _wait_counter(node, "processed", 4)
    assert node.counters["bad_input"] == 0


def _wait_counter(node, key, value, timeout=60.0):
    end = time.monotonic() + timeout
    while node.counters[key] < value:
        assert time.monotonic() < end, f"{key} stayed {node.counters[key]} < {value}: {node.status()}"
        time.sleep(0.02)


@pytest.mark.parametrize("how", ["image_transport", "deprecated"])
def test_compressed_images_are_decoded_on_the_compressed_topic(system, drive, how):
    ros, make, camera, out = system
    if how == "image_transport":
        make(image_transport="compressed")
    else:  # the parameters before image_transport and remapping still work (with a deprecation warning)
        make(remaps=None, compressed=True, image_topic="/camera/image_raw", camera_info_topic="/camera/camera_info")
    pub = ros.node("compressed_camera").create_publisher(
        message_class("sensor_msgs/msg/CompressedImage"), "/camera/image_raw/compressed", RELIABLE)
    end = time.monotonic() + 20
    while pub.get_subscription_count() == 0 or camera.info.get_subscription_count() == 0:
        assert time.monotonic() < end
        time.sleep(0.02)
    frame = drive[0]
    header = camera.b.header(frame.stamp_ns, frame.frame_id)
    pub.publish(camera.b.compressed_image(frame.image, header, "png"))
    camera.info.publish(camera.b.camera_info(frame.K, *frame.size, header))
    (depth,) = out.wait("depth/image", 1)
    assert _ns(depth.header) == frame.stamp_ns and (depth.width, depth.height) == NET


@pytest.mark.parametrize("fmt, reduce, shape", [("jpeg", True, (96, 320, 3)), ("jpeg", False, (192, 640, 3)),
                                                ("png", True, (192, 640, 3))])
def test_a_large_jpeg_is_decoded_at_the_fraction_that_still_covers_the_networks(system, drive, fmt, reduce, shape):
    # a 640x192 camera and 64x64 networks: a half-size decode (320x96) still covers them, a quarter (160x48) not
    ros, make, camera, out = system
    node = make(image_transport="compressed", jpeg_reduced_decode=reduce)
    frame = drive[0]
    big, K_big = cv2.resize(frame.image, (640, 192), interpolation=cv2.INTER_LINEAR), scale_intrinsics(frame.K, 2, 2)
    header = camera.b.header(frame.stamp_ns, frame.frame_id)
    msg = camera.b.compressed_image(big, header, fmt, jpeg_quality=95)
    image, K = node._decode(Pair(frame.stamp_ns, msg, camera.b.camera_info(K_big, 640, 192, header), frame.stamp_ns))
    assert image.shape == shape
    np.testing.assert_allclose(K, scale_intrinsics(K_big, shape[1] / 640, shape[0] / 192), rtol=0, atol=1e-12)
    want = cv2.resize(big, shape[1::-1], interpolation=cv2.INTER_AREA)  # the content of that size, colours in order
    assert np.abs(image.astype(float) - want).mean() < 3.0
    assert not [text for key, text in node.warnings if key == "info-size"]  # a reduction is not a size mismatch


def test_networks_run_one_after_the_other_in_the_node_unless_asked(system):
    ros, make, camera, out = system
    auto = make()  # the start-up timing does not see DDS and the camera beside it: auto is off in the node
    assert auto.perception.parallel is False and "stalled" in auto.perception.parallel_reason
    on = make(parallel_networks=True)  # `-p parallel_networks:=on` arrives as the YAML bool true
    assert on.params["parallel_networks"] == "on" and on.perception.parallel is True
    off = make(parallel_networks=False)
    assert off.params["parallel_networks"] == "off" and off.perception.parallel is False


def test_status_says_where_a_frames_time_goes(system, drive):
    ros, make, camera, out = system
    node = make()
    camera.wait_matched()
    for frame in drive[:3]:
        camera.send(frame)
    out.wait("depth/image", 3)
    _wait_counter(node, "processed", 3)
    stages = node.status()["stage_ms_p50"]
    names = {"decode", "prepare", "depth", "pose", "objects", "tracking", "total", "publish", "node", "frame"}
    assert names <= set(stages) and all(v >= 0 for v in stages.values())
    for _, st in node.stage_ms:  # per frame: the node's own part holds decode, resize and publish; the frame all
        assert st["node"] >= st["decode"] + st["prepare"] + st["publish"]
        assert st["frame"] >= st["node"] and st["frame"] >= st["total"]
    # ~/status also says where each period's slowest frame's time went: on the CPU, or off it
    end = time.monotonic() + 10.0
    while not (reports := [r for r in map(json.loads, (m.data for m in out.wait("status", 1))) if r["slowest"]]):
        assert time.monotonic() < end, "no status with a slowest frame"
        time.sleep(0.2)
    slowest = reports[0]["slowest"]
    cpu = slowest["cpu"]
    assert 0 <= cpu["thread_cpu_ms"] <= slowest["in_node_ms"] + 0.2  # one thread's CPU time within its wall time
    assert cpu["process_cpu_ms"] >= cpu["thread_cpu_ms"] - 0.2  # the process's holds the worker thread's
    if sys.platform == "linux":
        assert {"involuntary_switches", "voluntary_switches", "minor_faults", "steal_ms", "iowait_ms"} <= set(cpu)
        assert cpu["steal_ms"] >= 0 and cpu["involuntary_switches"] >= 0


def test_unknown_encoding_is_skipped_and_the_node_keeps_running(system, drive):
    ros, make, camera, out = system
    node = make()
    camera.wait_matched()
    camera.send(drive[0], encoding="32FC1", image=drive[0].depth)
    _wait_counter(node, "bad_input", 1)
    camera.send(drive[1])
    assert _ns(out.wait("depth/image", 1)[0].header) == drive[1].stamp_ns
    _wait_counter(node, "processed", 1)
    assert node.counters["processed"] == 1 and node.counters["bad_input"] == 1


def test_missing_camera_info_is_counted_then_pairing_resumes(system, drive):
    ros, make, camera, out = system
    node = make(**{"sync.max_waiting": 2})
    camera.wait_matched()
    for frame in drive[:4]:
        camera.send(frame, info=False)
        time.sleep(0.02)
    end = time.monotonic() + 20
    while node.pairer.counters.images_unpaired < 2 and time.monotonic() < end:
        time.sleep(0.02)
    assert node.pairer.counters.images_unpaired == 2 and node.pairer.waiting_images == 2
    assert out.got["depth/image"] == []
    camera.send(drive[4])
    assert _ns(out.wait("depth/image", 1)[0].header) == drive[4].stamp_ns


def test_mismatched_camera_info_and_resolution_changes_rescale_the_intrinsics(system, drive):
    ros, make, camera, out = system
    node = make()
    camera.wait_matched()
    K_full = scale_intrinsics(drive[0].K, 2.0, 2.0)  # CameraInfo of the 640x192 sensor, image at 320x96
    camera.send(drive[0], K=K_full, info_size=(640, 192))
    big = np.repeat(np.repeat(drive[1].image, 2, axis=0), 2, axis=1)  # the camera switches to 640x192
    camera.send(drive[1], image=big, K=K_full)
    infos = out.wait("depth/camera_info", 2)
    K_net = scale_intrinsics(drive[0].K, NET[0] / 320, NET[1] / 96)
    for m in infos:
        np.testing.assert_allclose(np.reshape(m.k, (3, 3)), K_net, rtol=1e-9)
        assert (m.width, m.height) == NET
    assert node.perception.counters["size_changes"] == 1 and node.counters["bad_input"] == 0


def test_time_going_backwards_resets_the_window_and_odometry(system, drive):
    ros, make, camera, out = system
    node = make()
    camera.wait_matched()
    for frame in (drive[3], drive[4], drive[1]):
        camera.send(frame)
        time.sleep(0.05)
    odom = out.wait("odom", 3)
    assert [_ns(m.header) for m in odom] == [drive[i].stamp_ns for i in (3, 4, 1)]
    assert node.perception.counters["resets_time"] == 1
    p = odom[2].pose.pose
    assert (p.position.x, p.position.y, p.position.z, p.orientation.w) == (0.0, 0.0, 0.0, 1.0)


def test_nan_intrinsics_are_rejected_without_harm(system, drive):
    ros, make, camera, out = system
    node = make()
    camera.wait_matched()
    def nan_cx(msg):
        msg.k[2] = msg.p[2] = float("nan")

    camera.send(drive[0], edit_info=nan_cx)
    _wait_counter(node, "bad_input", 1)
    camera.send(drive[1])
    assert _ns(out.wait("depth/image", 1)[0].header) == drive[1].stamp_ns
    d = np.frombuffer(bytes(out.got["depth/image"][0].data), np.float32)
    assert np.isfinite(d).all()


def test_a_burst_is_bounded_by_the_queue_and_drops_the_oldest(system, drive):
    ros, make, camera, out = system
    node = make(queue_size=2, **{"sync.max_waiting": 50})
    camera.wait_matched()
    sent = 40
    stamps = [drive[0].stamp_ns + k * 1_000_000 for k in range(sent)]
    for k, stamp in enumerate(stamps):
        camera.send(drive[k % len(drive)], stamp=stamp)
    end = time.monotonic() + 60
    max_queue = 0
    # keep-last queues everywhere drop the oldest, so the newest frame always comes out
    while not out.got["depth/image"] or _ns(out.got["depth/image"][-1].header) != stamps[-1]:
        max_queue = max(max_queue, len(node._queue))
        assert time.monotonic() < end, node.status()
        time.sleep(0.005)
    _wait_counter(node, "processed", len(out.got["depth/image"]))
    s = node.status()
    assert max_queue <= 2 and s["queue"] == 0
    paired = s["pairing"]["paired_exact"] + s["pairing"]["paired_slop"]  # slop: an image whose info DDS dropped
    assert s["dropped_queue"] > 0 and s["processed"] + s["dropped_queue"] == paired
    assert s["processed"] < s["images"] <= sent
    got = [_ns(m.header) for m in out.got["depth/image"]]
    assert got == sorted(got) and set(got) <= set(stamps)


def test_online_finetuning_steps_swaps_weights_and_writes_a_loadable_checkpoint(system, drive, checkpoint, tmp_path):
    ros, make, camera, out = system
    ft = tmp_path / "ft.pt"
    node = make(**{"online_finetune.enabled": True, "online_finetune.checkpoint_path": str(ft),
                   "online_finetune.checkpoint_every_s": 0.2, "online_finetune.lr": 1e-3, "queue_size": 50})
    before = {k: v.clone() for k, v in node.perception.models.depth.state_dict().items()}
    camera.wait_matched()
    for frame in drive:
        camera.send(frame)
        time.sleep(0.1)
    out.wait("depth/image", len(drive))
    end = time.monotonic() + 120
    while (node.adapter.steps < 2 or not ft.exists()) and time.monotonic() < end:
        time.sleep(0.05)
    assert node.adapter.steps >= 2 and node.adapter.last_error is None, node.adapter.status()
    for frame in drive[:2]:  # later frames pick the new weights up
        camera.send(frame, stamp=frame.stamp_ns + 10**9)
        time.sleep(0.1)
    out.wait("depth/image", len(drive) + 2)
    after = node.perception.models.depth.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)
    models, meta = load_checkpoint(ft)
    assert meta["extra"]["online_finetune"]["steps"] >= 1
    # the status is periodic: the newest one received may have left before the steps; wait for a later one
    end = time.monotonic() + 30
    status = json.loads(out.wait("finetune/status", 1)[-1].data)
    while status["steps"] < 1 and time.monotonic() < end:
        time.sleep(0.05)
        status = json.loads(out.got["finetune/status"][-1].data)
    assert status["steps"] >= 1 and np.isfinite(status["loss"])


def test_node_process_with_params_file_records_and_stops_cleanly_on_ctrl_c(checkpoint, drive, tmp_path):
    params = tmp_path / "params.yaml"
    rec = tmp_path / "rec"
    text = Path("config/objdepth_node.yaml").read_text()
    text = text.replace('checkpoint: ""', f'checkpoint: "{checkpoint}"').replace('path: ""', f'path: "{rec}"')
    params.write_text(text.replace("status_period_s: 5.0", "status_period_s: 0.5"))
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    cmd = [sys.executable, "-m", "objdepth_ros.ros.main", "--ros-args", "--params-file", str(params),
           "-p", "perception.score_threshold:=0.5", *REMAPS[1:]]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        with RosSession(domain_id=DOMAIN) as ros:
            camera = Camera(ros.node("camera"))
            out = Listener(ros.node("listener"))
            camera.wait_matched(60.0)
            # Across processes discovery is not symmetric in time: a periodic status message proves the node's
            # writers have matched this process's readers; the pause lets its readers match the camera's writers.
            assert out.wait("status", 1, timeout=60.0), "the node published no status"
            time.sleep(1.0)
            for frame in drive[:3]:
                camera.send(frame)
                time.sleep(0.1)
            got = [_ns(m.header) for m in out.wait("depth/image", 3)]
            assert got == [f.stamp_ns for f in drive[:3]], out.wait("status", 1)[-1].data
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "terminate called" not in err
    preds = list(read_predictions(rec))
    assert [p.stamp_ns for p in preds] == [f.stamp_ns for f in drive[:3]]
    assert preds[0].depth.shape == (NET[1], NET[0]) and preds[0].T_odom_camera is not None


@pytest.mark.parametrize("onnx_dir", ["", "no-export-here"])
def test_onnx_backend_runs_and_falls_back_to_torch_when_it_cannot(system, drive, tmp_path, monkeypatch, onnx_dir):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the export goes there, not into ~/.cache
    ros, make, camera, out = system
    node = make(backend="onnxruntime", onnx_dir=str(tmp_path / onnx_dir) if onnx_dir else "")
    # an empty onnx_dir exports into the cache; a folder without an export cannot run: torch, with a warning
    assert node.perception.backend_choice.backend == ("onnxruntime" if not onnx_dir else "torch")
    camera.wait_matched()
    for frame in drive[:3]:
        camera.send(frame)
        time.sleep(0.05)
    _wait_counter(node, "processed", 3)
    d = np.frombuffer(bytes(out.wait("depth/image", 3)[0].data), np.float32)
    assert np.isfinite(d).all() and node.counters["errors"] == 0


def test_auto_backend_runs_torch_while_fine_tuning_online_and_says_why(system, drive, tmp_path, monkeypatch):
    """`backend: auto` times the backends on the networks alone at start-up, which cannot see the background
    re-export that every fine-tuning weight swap costs an ONNX backend; with fine-tuning on it runs torch."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # should anything export, not into ~/.cache
    ros, make, camera, out = system
    node = make(backend="auto", **{"online_finetune.enabled": True,
                                   "online_finetune.checkpoint_path": str(tmp_path / "ft.pt")})
    choice = node.perception.backend_choice
    assert choice.backend == "torch" and node.perception.engine is None
    assert "fine-tuning" in choice.reason and "backend explicitly" in choice.reason
    assert not (tmp_path / "cache").exists()  # nothing was exported or timed
    camera.wait_matched()
    camera.send(drive[0])
    _wait_counter(node, "processed", 1)
