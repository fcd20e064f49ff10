"""rclpy messages from the shared builders carry exactly what the rosbags (bag) builders write."""

from __future__ import annotations

import array
import importlib.util

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from objdepth_ros.msgs.builders import MessageBuilder
from objdepth_ros.msgs.typestore import get_typestore
from objdepth_ros.records import ObjectBox
from objdepth_ros.ros.factory import LiveTypeUnavailableError, can_publish_live, message_class, rclpy_builder

STORE = get_typestore()


def _same(a, b, path="msg"):
    """Recursive equality of two rosbags messages (NumPy array fields compared by value)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{path}[{i}]")
    elif hasattr(a, "__dataclass_fields__"):
        assert type(a).__name__ == type(b).__name__, path
        for name in a.__dataclass_fields__:
            _same(getattr(a, name), getattr(b, name), f"{path}.{name}")
    elif isinstance(a, float):  # float32 fields (ColorRGBA) round-trip at float32 precision
        assert a == pytest.approx(b, rel=1e-7, abs=1e-7), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _check(live, bag, msgtype):
    assert type(live) is message_class(msgtype)
    _same(STORE.deserialize_cdr(serialize_message(live), msgtype), bag)


OBJ = ObjectBox("Car", 7, np.array([1.0, 1.2, 15.0]), np.array([4.0, 1.5, 1.8]), 0.4,
                np.array([10.0, 20.0, 60.0, 50.0]), score=0.8, moving=True)
K = np.array([[100.0, 0, 32], [0, 100, 12], [0, 0, 1]])
T = np.eye(4)
T[:3, 3] = [0.5, -0.1, 3.0]
T[:3, :3] = [[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]


def test_live_messages_equal_bag_messages_for_every_live_output():
    live, bag = rclpy_builder(), MessageBuilder()
    h_live, h_bag = live.header(1_234_567_890_123, "cam"), bag.header(1_234_567_890_123, "cam")
    _check(h_live, h_bag, "std_msgs/msg/Header")
    assert (h_live.stamp.sec, h_live.stamp.nanosec) == (1234, 567_890_123)
    depth = np.linspace(0.5, 80, 24 * 64, dtype=np.float32).reshape(24, 64)
    depth[0, 0] = np.nan
    _check(live.image(depth, "32FC1", h_live), bag.image(depth, "32FC1", h_bag), "sensor_msgs/msg/Image")
    rgb = np.random.default_rng(0).integers(0, 255, (24, 64, 3), dtype=np.uint8)
    img = live.image(rgb, "rgb8", h_live)
    assert isinstance(img.data, array.array) and len(img.data) == rgb.size
    _check(img, bag.image(rgb, "rgb8", h_bag), "sensor_msgs/msg/Image")
    _check(live.compressed_image(rgb, h_live), bag.compressed_image(rgb, h_bag), "sensor_msgs/msg/CompressedImage")
    info_live = live.camera_info(K, 64, 24, h_live)
    _check(info_live, bag.camera_info(K, 64, 24, h_bag), "sensor_msgs/msg/CameraInfo")
    scaled = live.scaled_camera_info(info_live, 32, 12)
    _check(scaled, bag.scaled_camera_info(bag.camera_info(K, 64, 24, h_bag), 32, 12), "sensor_msgs/msg/CameraInfo")
    assert list(scaled.k) == [50.0, 0, 16, 0, 50, 6, 0, 0, 1]
    _check(live.marker_array([OBJ], h_live, speeds={7: 3.25}), bag.marker_array([OBJ], h_bag, speeds={7: 3.25}),
           "visualization_msgs/msg/MarkerArray")
    _check(live.odometry(T, h_live, "cam", twist=[1, 0, 0, 0, 0.1, 0]),
           bag.odometry(T, h_bag, "cam", twist=[1, 0, 0, 0, 0.1, 0]), "nav_msgs/msg/Odometry")
    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    colors = np.arange(12, dtype=np.uint8).reshape(4, 3)
    _check(live.point_cloud2(pts, h_live, colors), bag.point_cloud2(pts, h_bag, colors),
           "sensor_msgs/msg/PointCloud2")


@pytest.mark.parametrize("msgtype", ["vision_msgs/msg/Detection3DArray", "tf2_msgs/msg/TFMessage"])
def test_types_without_pip_wheels_build_where_they_import_and_raise_clearly_where_not(msgtype):
    live = rclpy_builder()
    header = live.header(0, "cam")
    build = {"vision_msgs": lambda: live.detection3d_array([OBJ], header),
             "tf2_msgs": lambda: live.tf_message(T, "odom", "cam", 0)}[msgtype.split("/")[0]]
    if importlib.util.find_spec(msgtype.split("/")[0]) is not None:  # a system ROS (or built interfaces)
        assert can_publish_live(msgtype)
        bag = MessageBuilder()
        want = {"vision_msgs": lambda: bag.detection3d_array([OBJ], bag.header(0, "cam")),
                "tf2_msgs": lambda: bag.tf_message(T, "odom", "cam", 0)}[msgtype.split("/")[0]]
        _check(build(), want(), msgtype)
    else:
        assert not can_publish_live(msgtype)
        with pytest.raises(LiveTypeUnavailableError, match=f"{msgtype.split('/')[0]}.*no pip wheel.*recording"):
            build()


def test_message_class_errors():
    assert can_publish_live("nav_msgs/msg/Odometry")
    assert not can_publish_live("sensor_msgs/msg/NoSuchMessage")
    with pytest.raises(ValueError, match="package/msg/Name"):
        message_class("Image")
