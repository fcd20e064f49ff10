"""`objdepth play`: a bag's messages arrive on real rclpy topics, all of them, in order, with their stamps."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CameraInfo, Image

from objdepth_ros.ros.factory import can_publish_live
from objdepth_ros.ros.player import BagPlayer
from objdepth_ros.ros.session import RosSession

DOMAIN = os.getpid() % 200 + 20
TF2_LIVE = can_publish_live("tf2_msgs/msg/TFMessage")
STORE = get_typestore(Stores.ROS2_JAZZY)
N = 6
PERIOD_NS = 50_000_000  # 20 Hz
T0 = 1_700_000_000_000_000_000


def _stamp(t_ns):
    T = STORE.types
    return T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="cam"
    )


def write_bag(path: Path) -> list[int]:
    """N frames of image + camera_info at 20 Hz, and a tf2 topic (skipped where tf2_msgs cannot be imported)."""
    T = STORE.types
    stamps = [T0 + i * PERIOD_NS for i in range(N)]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        ci = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=STORE)
        cc = w.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=STORE)
        ct = w.add_connection("/tf", "tf2_msgs/msg/TFMessage", typestore=STORE)
        for i, t in enumerate(stamps):
            pix = np.full((3, 4, 3), i, np.uint8)
            img = T["sensor_msgs/msg/Image"](
                header=_stamp(t), height=3, width=4, encoding="rgb8", is_bigendian=0, step=12, data=pix.ravel()
            )
            info = T["sensor_msgs/msg/CameraInfo"](
                header=_stamp(t), height=3, width=4, distortion_model="plumb_bob", d=np.zeros(5),
                k=np.array([2.0, 0, 2, 0, 2, 1.5, 0, 0, 1]), r=np.eye(3).ravel(), p=np.zeros(12),
                binning_x=0, binning_y=0,
                roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
            w.write(ci, t, STORE.serialize_cdr(img, "sensor_msgs/msg/Image"))
            w.write(cc, t + 1000, STORE.serialize_cdr(info, "sensor_msgs/msg/CameraInfo"))
            w.write(ct, t, STORE.serialize_cdr(T["tf2_msgs/msg/TFMessage"](transforms=[]), "tf2_msgs/msg/TFMessage"))
    return stamps


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> tuple[Path, list[int]]:
    path = tmp_path_factory.mktemp("player") / "small"
    return path, write_bag(path)


@pytest.fixture()
def ros():
    with RosSession(domain_id=DOMAIN) as session:
        yield session


# Best effort like the node's subscriptions, but deep enough that a loaded machine does not overwrite history.
BEST_EFFORT = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


class Collector:
    def __init__(self, node, topic, cls, qos=RELIABLE):
        self.cls, self.got, self.arrival = cls, [], []
        self.lock = threading.Lock()
        node.create_subscription(cls, topic, self._cb, qos, raw=True)

    def _cb(self, raw: bytes) -> None:
        with self.lock:
            self.got.append(deserialize_message(raw, self.cls))
            self.arrival.append(time.monotonic())

    def wait(self, n, timeout=10.0):
        end = time.monotonic() + timeout
        while len(self.got) < n and time.monotonic() < end:
            time.sleep(0.01)
        return self.got


def _ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def test_player_delivers_every_message_in_order_with_recorded_stamps_and_timing(ros, bag):
    path, stamps = bag
    sub = ros.node("listener")
    images = Collector(sub, "/camera/image_raw", Image, BEST_EFFORT)  # matches the reliable player
    infos = Collector(sub, "/camera/camera_info", CameraInfo, BEST_EFFORT)
    player = BagPlayer(ros.node("player"), path, rate=1.0, topics=["/camera/image_raw", "/camera/camera_info", "/tf"])
    if TF2_LIVE:  # a system ROS, or tf2_msgs built with objdepth build-interfaces
        assert player.skipped == {} and player.topics == ["/camera/camera_info", "/camera/image_raw", "/tf"]
    else:
        assert player.skipped == {"/tf": "tf2_msgs/msg/TFMessage"}
        assert player.topics == ["/camera/camera_info", "/camera/image_raw"]
    assert player.wait_for_subscribers(10.0, ["/camera/image_raw", "/camera/camera_info"])
    stats = player.play()
    player.close()
    assert stats.published == {"/camera/image_raw": N, "/camera/camera_info": N, **({"/tf": N} if TF2_LIVE else {})}
    got = images.wait(N)
    infos.wait(N)
    assert [_ns(m) for m in got] == stamps
    assert [m.data[0] for m in got] == list(range(N))
    assert all(m.header.frame_id == "cam" and m.encoding == "rgb8" for m in got)
    assert [_ns(m) for m in infos.got] == stamps
    assert list(infos.got[0].k) == [2.0, 0, 2, 0, 2, 1.5, 0, 0, 1]
    # recorded timing, as the player published: (N - 1) periods of 50 ms between first and last message, never
    # early, late by at most its measured lag. When they arrive is the middleware's: on the 2-core VM Fast DDS
    # delivered these on-time messages up to 0.29 s late and in bursts (gaps 1 ms to 0.29 s), so the
    # subscriber's arrival gaps are not asserted
    span = (N - 1) * PERIOD_NS / 1e9
    assert span - 1e-3 <= stats.span_s <= span + stats.max_lag_s + 1e-3
    assert images.arrival == sorted(images.arrival)


def test_rate_factor_speeds_up_and_topics_filter(ros, bag):
    path, stamps = bag
    sub = ros.node("listener")
    images = Collector(sub, "/camera/image_raw", Image)
    player = BagPlayer(ros.node("player"), path, rate=5.0, topics=["/camera/image_raw"])
    assert player.topics == ["/camera/image_raw"] and player.skipped == {}
    assert player.wait_for_subscribers(10.0)
    stats = player.play()
    player.close()
    assert stats.published == {"/camera/image_raw": N}
    # never early, and on the 5x schedule up to the measured lateness (which load may add), not 1x
    span = (N - 1) * PERIOD_NS / 1e9 / 5.0
    assert span - 1e-3 <= stats.span_s <= span + stats.max_lag_s + 1e-3
    assert [_ns(m) for m in images.wait(N)] == stamps


def test_clock_carries_bag_time_and_loop_repeats_until_stopped(ros, bag):
    from rosgraph_msgs.msg import Clock

    path, stamps = bag
    sub = ros.node("listener")
    images = Collector(sub, "/camera/image_raw", Image)
    clock = Collector(sub, "/clock", Clock)
    player = BagPlayer(ros.node("player"), path, rate=4.0, clock=True, topics=["/camera/image_raw"])
    assert player.wait_for_subscribers(10.0)
    stop = threading.Event()
    result = {}
    th = threading.Thread(target=lambda: result.setdefault("stats", player.play(loop=True, stop=stop)))
    th.start()
    images.wait(2 * N + 1)
    stop.set()
    th.join(5.0)
    player.close()
    stats = result["stats"]
    assert stats.stopped and stats.loops >= 2
    assert [_ns(m) for m in images.got[: 2 * N]] == stamps + stamps
    ticks = [m.clock.sec * 10**9 + m.clock.nanosec for m in clock.got]
    assert len(ticks) > 2 * N  # ticks between messages too
    assert min(ticks) == stamps[0] and max(ticks) == stamps[-1]
    first_loop = ticks[: ticks.index(stamps[-1]) + 1]
    assert first_loop == sorted(first_loop)


def test_bad_arguments_say_what_is_wrong(ros, bag, tmp_path):
    path, _ = bag
    node = ros.node("player")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        BagPlayer(node, tmp_path / "nope")
    with pytest.raises(ValueError, match="not in bag"):
        BagPlayer(node, path, topics=["/camera/other"])
    with pytest.raises(ValueError, match="rate"):
        BagPlayer(node, path, rate=0)


def test_play_command_publishes_to_a_separate_process_listener(ros, bag):
    path, stamps = bag
    images = Collector(ros.node("listener"), "/camera/image_raw", Image)
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN))
    cmd = [sys.executable, "-m", "objdepth_ros.cli", "play", str(path), "--rate", "4", "--wait-subscribers", "20",
           "--topics", "/camera/image_raw", "/camera/camera_info", "/tf"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    if not TF2_LIVE:
        assert "/tf" in proc.stderr and "tf2_msgs/msg/TFMessage" in proc.stderr  # skipped, listed once
        assert proc.stderr.count("tf2_msgs/msg/TFMessage") == 1
    assert [_ns(m) for m in images.wait(N)] == stamps
