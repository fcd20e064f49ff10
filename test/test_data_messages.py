"""Message builders (rosbags binding) and the cuboid corners they draw: exact content, CDR round trips."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from objdepth_ros.class_colours import class_colour
from objdepth_ros.geometry.cuboid import BOX_EDGES, box_corners, project_points
from objdepth_ros.msgs.builders import (
    MARKER_DELETEALL,
    MARKER_LINE_LIST,
    MARKER_TEXT_VIEW_FACING,
    MessageBuilder,
    RosbagsFactory,
)
from objdepth_ros.msgs.convert import object_from_detection3d, point_cloud2_to_arrays, pose_to_matrix
from objdepth_ros.msgs.typestore import get_typestore
from objdepth_ros.records import ObjectBox

STORE = get_typestore()
B = MessageBuilder()


def _cdr_round_trip(msg):
    return STORE.deserialize_cdr(STORE.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)


CAR = ObjectBox("Car", 3, np.array([1.0, 1.5, 20.0]), np.array([4.0, 1.5, 1.7]), 0.7,
                np.array([100.5, 80.0, 160.25, 120.0]), score=0.9, truncation=0.25, occlusion=2, moving=True)
PED = ObjectBox("Pedestrian", 11, np.array([-3.0, 0.9, 8.0]), np.array([0.8, 1.8, 0.6]), -2.9,
                np.array([10.0, 20.0, 30.0, 90.0]), moving=False)
ODD = ObjectBox("Misc", 0, np.array([0.0, 1.0, 5.0]), np.array([1.0, 1.0, 1.0]), np.pi,
                np.array([0.0, 0.0, 1.0, 1.0]), occlusion=3, moving=None)


def test_box_corners_follow_the_documented_order():
    # ry = 0: object axes = camera axes; corner 0 is (+l/2, +h/2, +w/2) from the centre (bottom face, y down)
    c = box_corners(np.array([1.0, 2.0, 10.0]), np.array([4.0, 1.5, 2.0]), 0.0)
    np.testing.assert_allclose(c, [[3, 2.75, 11], [3, 2.75, 9], [-1, 2.75, 9], [-1, 2.75, 11],
                                   [3, 1.25, 11], [3, 1.25, 9], [-1, 1.25, 9], [-1, 1.25, 11]])
    # ry = pi/2: R_y maps object +x to camera -z, object +z to camera +x
    c = box_corners(np.zeros(3), np.array([4.0, 2.0, 2.0]), np.pi / 2)
    np.testing.assert_allclose(c[0], [1.0, 1.0, -2.0], atol=1e-12)
    np.testing.assert_allclose(c[6], [-1.0, -1.0, 2.0], atol=1e-12)


def test_box_corners_batched_and_torch_match_numpy():
    centers = np.array([[1.0, 1.5, 20.0], [-3.0, 0.9, 8.0]])
    sizes = np.array([[4.0, 1.5, 1.7], [0.8, 1.8, 0.6]])
    rys = np.array([0.7, -2.9])
    batched = box_corners(centers, sizes, rys)
    assert batched.shape == (2, 8, 3)
    np.testing.assert_allclose(batched[1], box_corners(centers[1], sizes[1], rys[1]))
    ry = torch.tensor(rys, requires_grad=True)
    out = box_corners(torch.tensor(centers), torch.tensor(sizes), ry)
    np.testing.assert_allclose(out.detach().numpy(), batched, atol=1e-12)
    out.sum().backward()
    assert ry.grad is not None and torch.isfinite(ry.grad).all()
    # every edge of BOX_EDGES is an edge of the box: its length is l, h or w
    lengths = np.linalg.norm(batched[0][BOX_EDGES[:, 0]] - batched[0][BOX_EDGES[:, 1]], axis=1)
    np.testing.assert_allclose(np.sort(lengths), np.sort(np.repeat(sizes[0], 4)))


def test_project_points_pinhole():
    K = np.array([[100.0, 0, 50], [0, 200, 40], [0, 0, 1]])
    np.testing.assert_allclose(project_points(np.array([[1.0, -2.0, 4.0]]), K), [[75.0, -60.0]])
    uv = project_points(torch.tensor([[[1.0, -2.0, 4.0]]]), K)
    assert isinstance(uv, torch.Tensor) and uv.shape == (1, 1, 2)


def test_marker_array_clears_then_draws_each_class_cuboids_and_each_label():
    header = B.header(5_000_000_123, "camera")
    car2 = ObjectBox("Car", 5, np.array([-4.0, 1.4, 30.0]), np.array([4.2, 1.6, 1.8]), -0.4,
                     np.array([1.0, 2.0, 3.0, 4.0]), score=0.6)
    objects = [CAR, PED, car2, ODD]
    msg = _cdr_round_trip(B.marker_array(objects, header, speeds={3: 4.25}))
    markers = msg.markers
    assert markers[0].action == MARKER_DELETEALL
    cuboids = [m for m in markers if m.type == MARKER_LINE_LIST]
    labels = [m for m in markers if m.type == MARKER_TEXT_VIEW_FACING]
    assert len(markers) == 1 + 3 + 4 and len(cuboids) == 3 and len(labels) == 4  # 3 classes, 4 objects
    # one line list per class, in name order, each with 24 points (12 edges) per box of its class, in object order
    by_class = {"Car": [CAR, car2], "Misc": [ODD], "Pedestrian": [PED]}
    for rank, (cuboid, (name, members)) in enumerate(zip(cuboids, sorted(by_class.items()))):
        assert cuboid.id == rank and len(cuboid.points) == 24 * len(members)
        assert cuboid.header.frame_id == "camera" and cuboid.header.stamp.nanosec == 123
        assert cuboid.pose.orientation.w == 1.0
        pts = np.array([[p.x, p.y, p.z] for p in cuboid.points])
        want = np.concatenate([box_corners(o.center, o.size, o.rotation_y)[BOX_EDGES.reshape(-1)] for o in members])
        np.testing.assert_allclose(pts, want, atol=1e-12)
        # RViz shows each class in the colour the pictures (viz) draw it in
        assert tuple(round(c * 255) for c in (cuboid.color.r, cuboid.color.g, cuboid.color.b)) == class_colour(name)
    for i, (label, obj) in enumerate(zip(labels, objects)):
        assert label.id == i and label.ns != cuboids[0].ns
        assert label.pose.position.y < obj.center[1] - obj.size[1] / 2  # above the box (y points down)
    assert [m.text for m in labels] == ["Car #3 moving 4.2 m/s", "Pedestrian #11 static", "Car #5", "Misc #0"]


def test_empty_marker_array_still_clears():
    msg = B.marker_array([], B.header(1, "camera"))
    assert [m.action for m in msg.markers] == [MARKER_DELETEALL]


@pytest.mark.parametrize("obj", [CAR, PED, ODD], ids=["moving", "static", "unknown"])
def test_detection3d_encoding_and_exact_inverse(obj):
    det = _cdr_round_trip(B.detection3d(obj, B.header(7, "camera")))
    assert det.id == str(obj.track_id) and det.results[0].hypothesis.class_id == obj.class_name
    q = det.bbox.center.orientation
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, np.sin(obj.rotation_y / 2), 0, np.cos(obj.rotation_y / 2)])
    assert (det.bbox.size.x, det.bbox.size.y, det.bbox.size.z) == tuple(obj.size)
    np.testing.assert_array_equal(pose_to_matrix(det.results[0].pose.pose), pose_to_matrix(det.bbox.center))
    cov = det.results[0].pose.covariance
    assert cov[:4].tolist() == obj.box2d.tolist()
    assert (cov[4], cov[5], cov[6]) == (obj.truncation, obj.occlusion, {True: 1, False: 0, None: -1}[obj.moving])
    assert not cov[7:].any()
    back = object_from_detection3d(det)
    assert (back.class_name, back.track_id, back.score, back.truncation, back.occlusion, back.moving) == (
        obj.class_name, obj.track_id, obj.score, obj.truncation, obj.occlusion, obj.moving)
    np.testing.assert_array_equal(back.center, obj.center)
    np.testing.assert_array_equal(back.size, obj.size)
    np.testing.assert_array_equal(back.box2d, obj.box2d)
    assert -np.pi < back.rotation_y <= np.pi
    assert abs((back.rotation_y - obj.rotation_y + np.pi) % (2 * np.pi) - np.pi) < 1e-14
    np.testing.assert_allclose(back.pose(), obj.pose(), atol=1e-14)


def test_detection3d_decoding_errors():
    det = B.detection3d(CAR, B.header(7, "camera"))
    det.id = "car-3"
    with pytest.raises(ValueError, match="Detection3D.id must be the integer track id, got 'car-3'"):
        object_from_detection3d(det)
    det.id, det.results = "3", []
    with pytest.raises(ValueError, match="Detection3D 3: results is empty"):
        object_from_detection3d(det)


def test_camera_and_motion_builders_round_trip_through_cdr():
    header = B.header(1_234_567_890_123, "camera")
    K = np.array([[100.0, 0, 32], [0, 100, 12], [0, 0, 1]])
    info = _cdr_round_trip(B.camera_info(K, 64, 24, header))
    np.testing.assert_array_equal(info.k, K.ravel())
    assert (info.header.stamp.sec, info.header.stamp.nanosec, info.width, info.height) == (1234, 567_890_123, 64, 24)
    half = B.scaled_camera_info(info, 32, 12)
    np.testing.assert_array_equal(half.p.reshape(3, 4)[:, :3], [[50, 0, 16], [0, 50, 6], [0, 0, 1]])
    assert half.header.frame_id == "camera"

    T = np.eye(4)
    T[:3, :3] = [[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]
    T[:3, 3] = [0.5, -0.1, 3.0]
    odom = _cdr_round_trip(B.odometry(T, B.header(9, "odom"), "camera", twist=[1, 2, 3, 0.1, 0.2, 0.3]))
    np.testing.assert_allclose(pose_to_matrix(odom.pose.pose), T, atol=1e-15)
    assert odom.child_frame_id == "camera" and odom.twist.twist.angular.z == 0.3
    tf = _cdr_round_trip(B.tf_message(T, "odom", "camera", 9)).transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "camera")
    np.testing.assert_allclose(pose_to_matrix(tf.transform), T, atol=1e-15)
    with pytest.raises(ValueError, match="twist must be"):
        B.odometry(T, header, "camera", twist=[1, 2])


def test_point_cloud2_packs_xyz_and_rgb():
    pts = np.array([[1.0, 2.0, 3.0], [-1.5, 0.0, np.nan]], np.float32)
    rgb = np.array([[255, 0, 10], [1, 2, 3]], np.uint8)
    msg = _cdr_round_trip(B.point_cloud2(pts, B.header(1, "camera"), rgb=rgb))
    assert (msg.point_step, msg.row_step, msg.width, msg.height, msg.is_dense) == (16, 32, 2, 1, False)
    assert [(f.name, f.offset) for f in msg.fields] == [("x", 0), ("y", 4), ("z", 8), ("rgb", 12)]
    assert msg.data[12:16].tobytes() == (0xFF000A).to_bytes(4, "little")
    xyz, back_rgb = point_cloud2_to_arrays(msg)
    np.testing.assert_array_equal(xyz, pts)
    np.testing.assert_array_equal(back_rgb, rgb)


def test_rosbags_factory_fills_unset_fields_with_ros_defaults():
    make = RosbagsFactory()
    info = make("sensor_msgs/msg/CameraInfo")
    assert info.k.shape == (9,) and info.d.shape == (0,) and info.distortion_model == ""
    assert info.header.stamp.sec == 0 and info.roi.do_rectify is False
    marker = make("visualization_msgs/msg/Marker", id=4)
    assert marker.id == 4 and marker.points == [] and marker.texture.data.dtype == np.uint8
    with pytest.raises(KeyError, match="not in the type store"):
        make("my_msgs/msg/Nope")
