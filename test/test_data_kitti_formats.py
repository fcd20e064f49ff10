"""KITTI file formats: small hand-written files in the published layouts, checked against hand-computed values."""

from __future__ import annotations

import math
from datetime import datetime, timezone

import numpy as np
import pytest

from objdepth_ros.geometry.angles import wrap_angle
from objdepth_ros.geometry.cuboid import box_corners, rotation_y
from objdepth_ros.kitti.calib import (
    format_timestamp,
    parse_timestamp,
    read_calib_file,
    read_raw_calibration,
    read_rigid_calib,
    read_timestamps,
)
from objdepth_ros.kitti.files import KittiFormatError
from objdepth_ros.kitti.labels import (
    camera_offset,
    format_label_line,
    parse_label_line,
    read_label_file,
    read_object_calib,
)
from objdepth_ros.kitti.lidar import lidar_depth_map, read_velodyne
from objdepth_ros.kitti.oxts import EARTH_RADIUS, camera_odometry, oxts_from_poses, oxts_poses, read_oxts
from objdepth_ros.kitti.tracklets import (
    Tracklet,
    camera_to_tracklet,
    cuboid_image_box,
    read_tracklets,
    tracklet_boxes,
    tracklet_corners,
    tracklet_speeds,
    tracklet_to_camera,
)
from objdepth_ros.records import ObjectBox

# KITTI's axes: velodyne x forward / y left / z up; camera x right / y down / z forward.
VELO_TO_CAM_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def write_calib(date_dir, P2="700 0 300 70 0 700 100 0 0 0 1 0", R_rect="1 0 0 0 1 0 0 0 1",
                velo_R="0 -1 0 0 0 -1 1 0 0", velo_T="0 -0.08 -0.27", size="600 200"):
    date_dir.mkdir(parents=True, exist_ok=True)
    (date_dir / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
        f"S_rect_00: {size}\nR_rect_00: {R_rect}\nP_rect_00: 700 0 300 0 0 700 100 0 0 0 1 0\n"
        f"S_rect_02: {size}\nR_rect_02: 1 0 0 0 1 0 0 0 1\nP_rect_02: {P2}\n"
    )
    (date_dir / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {velo_R}\nT: {velo_T}\n"
        "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n"
    )
    (date_dir / "calib_imu_to_velo.txt").write_text(
        "calib_time: 25-May-2012 16:47:16\nR: 1 0 0 0 1 0 0 0 1\nT: -0.81 0.32 -0.80\n"
    )


def test_raw_calibration_chain_matches_hand_computed_projection(tmp_path):
    write_calib(tmp_path)
    calib = read_raw_calibration(tmp_path)
    np.testing.assert_allclose(calib.K(2), [[700, 0, 300], [0, 700, 100], [0, 0, 1]])
    assert calib.S_rect[2] == (600, 200)
    # camera 2 sits t = K^-1 [70, 0, 0] = (0.1, 0, 0) from the rectified reference camera
    np.testing.assert_allclose(calib.rect_to_camera(2)[:3, 3], [0.1, 0, 0])
    # velodyne (10, 1, 0.5) -> camera 0 (-1, -0.5 - 0.08, 10 - 0.27) -> camera 2 (-0.9, -0.58, 9.73)
    p = calib.T_cam_velo(2) @ [10, 1, 0.5, 1]
    np.testing.assert_allclose(p[:3], [-0.9, -0.58, 9.73], atol=1e-12)
    uvw = calib.P_velo_to_image(2) @ [10, 1, 0.5, 1]
    np.testing.assert_allclose(uvw[:2] / uvw[2], [300 - 700 * 0.9 / 9.73, 100 - 700 * 0.58 / 9.73])
    np.testing.assert_allclose(uvw[2], 9.73)
    np.testing.assert_allclose(calib.T_velo_imu[:3, 3], [-0.81, 0.32, -0.80])
    T = calib.T_cam_imu(2)  # imu -> velo (translation) -> camera 2
    np.testing.assert_allclose(T @ [0.81, -0.32, 0.80, 1], [0.1, -0.08, -0.27, 1], atol=1e-12)
    assert read_calib_file(tmp_path / "calib_cam_to_cam.txt")["calib_time"] == "09-Jan-2012 13:57:47"


def test_kitti_published_p_rect_02_offset_is_exact_not_just_x(tmp_path):
    write_calib(tmp_path, P2="7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 "
                "1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03")
    t = read_raw_calibration(tmp_path).rect_to_camera(2)[:3, 3]
    tz = 2.745884e-03
    expected = [(44.85728 - 609.5593 * tz) / 721.5377, (0.2163791 - 172.854 * tz) / 721.5377, tz]
    np.testing.assert_allclose(t, expected, rtol=1e-12)
    assert abs(t[0] - 0.0598) < 1e-4  # pykitti's x-only offset would say 44.857 / 721.54 = 0.0622


def test_calibration_errors_name_the_file_and_key(tmp_path):
    write_calib(tmp_path, P2="700 0 300 70 0 700 100")
    with pytest.raises(KittiFormatError, match=r"calib_cam_to_cam.txt: P_rect_02 needs 12 numbers"):
        read_raw_calibration(tmp_path)
    (tmp_path / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\n")
    with pytest.raises(KittiFormatError, match=r"calib_velo_to_cam.txt: missing key 'T'"):
        read_rigid_calib(tmp_path / "calib_velo_to_cam.txt")
    with pytest.raises(KittiFormatError, match="file is missing"):
        read_rigid_calib(tmp_path / "nope.txt")


def test_timestamps_keep_all_nine_digits(tmp_path):
    path = tmp_path / "timestamps.txt"
    path.write_text("2011-09-26 13:02:25.961661696\n2011-09-26 13:02:25.961661697\n2011-09-26 13:02:26.5\n\n")
    stamps = read_timestamps(path)
    base = int(datetime(2011, 9, 26, 13, 2, 25, tzinfo=timezone.utc).timestamp()) * 1_000_000_000
    assert stamps.dtype == np.int64
    assert stamps.tolist() == [base + 961661696, base + 961661697, base + 1_500_000_000]
    assert format_timestamp(int(stamps[0])) == "2011-09-26 13:02:25.961661696"
    assert parse_timestamp(format_timestamp(1317042145000000001)) == 1317042145000000001
    path.write_text("2011-09-26 13:02:25.961661696\n13:02:26\n")
    with pytest.raises(KittiFormatError, match="timestamps.txt: line 2: not a KITTI timestamp"):
        read_timestamps(path)


def oxts_packet(lat, lon, alt, roll=0.0, pitch=0.0, yaw=0.0):
    return [lat, lon, alt, roll, pitch, yaw] + [0.0] * 19 + [4, 10, 4, 4, 6]


def test_oxts_packets_to_poses_pykitti_mercator(tmp_path):
    lat0, lon0 = 49.0, 8.4
    scale = math.cos(math.radians(lat0))
    dlon = 10.0 * 180.0 / (scale * math.pi * EARTH_RADIUS)  # 10 m east at the origin's latitude
    packets = [oxts_packet(lat0, lon0, 100.0), oxts_packet(lat0, lon0 + dlon, 102.0, yaw=math.pi / 2),
               oxts_packet(lat0 + 1e-5, lon0, 100.0, roll=0.1, pitch=-0.2, yaw=0.3)]
    for i, p in enumerate(packets):
        (tmp_path / f"{i:010d}.txt").write_text(" ".join(repr(float(v)) for v in p[:25]) + " "
                                                + " ".join(str(v) for v in p[25:]) + "\n")
    read = np.stack([read_oxts(tmp_path / f"{i:010d}.txt") for i in range(3)])
    poses = oxts_poses(read)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)  # origin at the first pose
    np.testing.assert_allclose(poses[1][:3, 3], [10.0, 0.0, 2.0], atol=1e-6)
    np.testing.assert_allclose(poses[1][:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # yaw 90 deg: x faces north
    # 1e-5 deg of latitude north is er * 1e-5 * pi / 180 m (Mercator scale / cos(lat) = 1 at lat0)
    assert abs(poses[2][1, 3] - EARTH_RADIUS * math.radians(1e-5)) < 1e-4
    c, s = math.cos, math.sin
    Rx = np.array([[1, 0, 0], [0, c(0.1), -s(0.1)], [0, s(0.1), c(0.1)]])
    Ry = np.array([[c(-0.2), 0, s(-0.2)], [0, 1, 0], [-s(-0.2), 0, c(-0.2)]])
    Rz = np.array([[c(0.3), -s(0.3), 0], [s(0.3), c(0.3), 0], [0, 0, 1]])
    np.testing.assert_allclose(poses[2][:3, :3], Rz @ Ry @ Rx, atol=1e-12)
    back = oxts_from_poses(poses, lat0, lon0, 100.0)
    np.testing.assert_allclose(back, read[:, :6], rtol=0, atol=1e-9)
    (tmp_path / "bad.txt").write_text("49.0 8.4 100\n")
    with pytest.raises(KittiFormatError, match="bad.txt: an OXTS packet has 30 values, found 3"):
        read_oxts(tmp_path / "bad.txt")


def test_camera_odometry_starts_at_identity_and_follows_the_imu():
    T_cam_imu = np.eye(4)
    T_cam_imu[:3, :3] = VELO_TO_CAM_AXES
    T_cam_imu[:3, 3] = [0.0, 1.0, -1.5]
    T_w_imu = np.tile(np.eye(4), (2, 1, 1))
    T_w_imu[1, 0, 3] = 2.0  # the vehicle drives 2 m along its x (forward)
    odom = camera_odometry(T_w_imu, T_cam_imu)
    np.testing.assert_allclose(odom[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(odom[1][:3, 3], [0, 0, 2.0], atol=1e-12)  # forward is camera z
    np.testing.assert_allclose(odom[1][:3, :3], np.eye(3), atol=1e-12)


def test_velodyne_bin_and_eigen_depth_projection(tmp_path):
    pts = np.array([[10, 0, 0, 0.5], [5, 0, 0, 0.1], [-10, 0, 0, 0.2], [10, -0.26, 0, 0.3], [0.1, 0, 0, 1]],
                   dtype=np.float32)
    pts.tofile(tmp_path / "0000000000.bin")
    scan = read_velodyne(tmp_path / "0000000000.bin")
    np.testing.assert_array_equal(scan, pts)
    P = np.zeros((3, 4))
    P[:, :3] = np.array([[100, 0, 10], [0, 100, 5], [0, 0, 1]]) @ VELO_TO_CAM_AXES
    P[:, 3] = [100 * 0 + 10 * -0.27, 5 * -0.27, -0.27]  # K @ (0, 0, -0.27): camera 0.27 m ahead of the lidar
    depth = lidar_depth_map(scan, P, (20, 10))
    # (10,0,0) and (5,0,0) both land on u=10, v=5 -> (9, 4) after round-minus-one; the nearest (z = 5 - 0.27) wins;
    # (10,-0.26,0): camera x = 0.26, z = 9.73, u = 10 + 100*0.26/9.73 = 12.67 -> 13 - 1; x<0 and z<=0 are dropped.
    expected = np.full((10, 20), np.nan, dtype=np.float32)
    expected[4, 9] = 5 - 0.27
    expected[4, 12] = 10 - 0.27
    np.testing.assert_array_equal(depth, expected)
    exact = lidar_depth_map(scan, P, (20, 10), eigen_pixel_shift=False)
    assert exact[5, 10] == np.float32(4.73) and exact[5, 13] == np.float32(9.73)
    velo_x = lidar_depth_map(scan, P, (20, 10), velodyne_depth=True)
    assert velo_x[4, 9] == 5 and velo_x[4, 12] == 10
    (tmp_path / "bad.bin").write_bytes(b"\0" * 10)
    with pytest.raises(KittiFormatError, match="not a whole number of 16-byte points"):
        read_velodyne(tmp_path / "bad.bin")


TRACKLETS = """<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>
<!DOCTYPE boost_serialization>
<boost_serialization signature="serialization::archive" version="9">
<tracklets class_id="0" tracking_level="0" version="0">
\t<count>2</count>
\t<item_version>1</item_version>
\t<item class_id="1" tracking_level="0" version="1">
\t\t<objectType>Car</objectType>
\t\t<h>1.5</h>
\t\t<w>1.6</w>
\t\t<l>4.0</l>
\t\t<first_frame>1</first_frame>
\t\t<poses class_id="2" tracking_level="0" version="0">
\t\t\t<count>2</count>
\t\t\t<item_version>2</item_version>
{poses}
\t\t</poses>
\t\t<finished>1</finished>
\t</item>
\t<item>
\t\t<objectType>Pedestrian</objectType>
\t\t<h>1.8</h>
\t\t<w>0.6</w>
\t\t<l>0.8</l>
\t\t<first_frame>0</first_frame>
\t\t<poses>
\t\t\t<count>1</count>
\t\t\t<item_version>2</item_version>
{ped}
\t\t</poses>
\t\t<finished>1</finished>
\t</item>
</tracklets>
</boost_serialization>
"""


def pose_xml(tx, ty, tz, rz, occlusion=0, truncation=0, first=False):
    attrs = ' class_id="3" tracking_level="0" version="2"' if first else ""
    values = dict(tx=tx, ty=ty, tz=tz, rx=0, ry=0, rz=rz, state=1, occlusion=occlusion, occlusion_kf=0,
                  truncation=truncation, amt_occlusion=0.0, amt_occlusion_kf=-1, amt_border_l=0.0,
                  amt_border_r=0.0, amt_border_kf=-1)
    body = "".join(f"\t\t\t\t<{k}>{v}</{k}>\n" for k, v in values.items())
    return f"\t\t\t<item{attrs}>\n{body}\t\t\t</item>"


def test_tracklet_xml_to_camera_boxes_with_the_lidar_to_camera_rotation(tmp_path):
    poses = "\n".join([pose_xml(10, 2, -1.7, 0.3, first=True), pose_xml(10, 2, -1.7, -math.pi / 2, occlusion=-1)])
    path = tmp_path / "tracklet_labels.xml"
    path.write_text(TRACKLETS.format(poses=poses, ped=pose_xml(-5, 0, -1.7, 0.0, truncation=99)))
    tracklets = read_tracklets(path)
    assert [t.object_type for t in tracklets] == ["Car", "Pedestrian"]
    car = tracklets[0]
    assert (car.h, car.w, car.l, car.first_frame, list(car.frames)) == (1.5, 1.6, 4.0, 1, [1, 2])
    np.testing.assert_allclose(car.poses[0], [10, 2, -1.7, 0, 0, 0.3])
    assert car.occlusion(0) == 0 and car.occlusion(1) == 3  # -1 (unset) -> KITTI "unknown"

    T_cam_velo = np.eye(4)
    T_cam_velo[:3, :3] = VELO_TO_CAM_AXES
    # bottom centre (10, 2, -1.7) + h/2 up -> (10, 2, -0.95) in the velodyne frame -> camera (-2, 0.95, 10)
    center, ry, R = tracklet_to_camera(car.poses[0], car.h, T_cam_velo)
    np.testing.assert_allclose(center, [-2, 0.95, 10], atol=1e-12)
    assert math.isclose(ry, -0.3 - math.pi / 2, abs_tol=1e-12)  # ry = -rz - pi/2 for KITTI's axes
    np.testing.assert_allclose(R, rotation_y(ry), atol=1e-12)  # level with the camera: a pure R_y
    np.testing.assert_allclose(camera_to_tracklet(center, R, car.h, T_cam_velo), car.poses[0], atol=1e-12)
    # the corners built in the velodyne frame are the camera-frame cuboid of (center, size, ry)
    np.testing.assert_allclose(tracklet_corners(car.poses[0], np.array([4.0, 1.5, 1.6]), T_cam_velo),
                               box_corners(center, np.array([4.0, 1.5, 1.6]), ry), atol=1e-12)

    # frame 2: rz = -pi/2 (heading to the velodyne's right = camera +x) gives ry = 0, an axis-aligned box:
    # x in [-4, 0], y in [0.2, 1.7], z in [9.2, 10.8]; K f=700, c=(300, 100), image 600x200
    K = np.array([[700.0, 0, 300], [0, 700, 100], [0, 0, 1]])
    boxes = tracklet_boxes(tracklets, 2, T_cam_velo, K, (600, 200))
    assert len(boxes) == 1  # the pedestrian has only frame 0
    car2 = boxes[0]
    assert (car2.class_name, car2.track_id, car2.occlusion) == ("Car", 1, 3)
    assert abs(car2.rotation_y) < 1e-12
    np.testing.assert_allclose(car2.size, [4.0, 1.5, 1.6])
    left, top, right, bottom = -4 * 700 / 9.2 + 300, 0.2 * 700 / 10.8 + 100, 300.0, 1.7 * 700 / 9.2 + 100
    np.testing.assert_allclose(car2.box2d, [0, top, 300, 199], atol=1e-9)
    np.testing.assert_allclose(car2.truncation, 1 - 300 * (199 - top) / ((right - left) * (bottom - top)))
    # the pedestrian at frame 0 stands 5 m behind the lidar (camera z = -5): not in view, left out
    assert tracklet_boxes(tracklets, 0, T_cam_velo, K, (600, 200)) == []
    # in front of the camera it is listed while its truncation state is unset (99), and left out when the
    # tracklet marks the pose out of the image (2)
    for truncation, listed in ((99, ["Pedestrian"]), (2, [])):
        path.write_text(TRACKLETS.format(poses=poses, ped=pose_xml(8, 0, -1.7, 0.0, truncation=truncation)))
        boxes = tracklet_boxes(read_tracklets(path), 0, T_cam_velo, K, (600, 200))
        assert [b.class_name for b in boxes] == listed
        assert all(b.track_id == 2 for b in boxes)


def test_tracklet_direction_follows_a_tilted_calibration_exactly():
    # a real KITTI calibration chain (2011_09_26): the heading picks up the calibration's small yaw
    R = np.array([7.533745e-03, -9.999714e-01, -6.166020e-04, 1.480249e-02, 7.280733e-04, -9.998902e-01,
                  9.998621e-01, 7.523790e-03, 1.480755e-02]).reshape(3, 3)
    T_cam_velo = np.eye(4)
    T_cam_velo[:3, :3] = R
    T_cam_velo[:3, 3] = [-4.069766e-03, -7.631618e-02, -2.717806e-01]
    for rz in np.linspace(-3.1, 3.1, 13):
        pose = np.array([12.0, -3.0, -1.6, 0, 0, rz])
        center, ry, R_co = tracklet_to_camera(pose, 1.5, T_cam_velo)
        d = R @ [math.cos(rz), math.sin(rz), 0]
        heading = np.array([math.cos(ry), 0, -math.sin(ry)])
        np.testing.assert_allclose(heading, np.array([d[0], 0, d[2]]) / math.hypot(d[0], d[2]), atol=1e-12)
        assert abs(wrap_angle(ry - (-rz - math.pi / 2))) < 0.02  # close to the axis-permutation rule
        np.testing.assert_allclose(camera_to_tracklet(center, R_co, 1.5, T_cam_velo), pose, atol=1e-12)
    # a box tilted in the camera (as the synthetic world's pitching camera sees cars) survives the round trip
    tilt = np.array([[1, 0, 0], [0, math.cos(0.01), -math.sin(0.01)], [0, math.sin(0.01), math.cos(0.01)]])
    R_co = tilt @ rotation_y(0.4)
    pose = camera_to_tracklet(np.array([1.0, 0.8, 15.0]), R_co, 1.5, T_cam_velo)
    center, ry, R_back = tracklet_to_camera(pose, 1.5, T_cam_velo)
    np.testing.assert_allclose(center, [1.0, 0.8, 15.0], atol=1e-9)
    np.testing.assert_allclose(R_back, R_co, atol=1e-5)  # KITTI prints R with 7 digits: orthonormal to ~1e-6
    assert abs(ry - math.atan2(-R_co[2, 0], R_co[0, 0])) < 1e-5


def test_tracklet_speeds_label_parked_and_moving_objects():
    tracklets = [Tracklet("Car", 1.5, 1.6, 4.0, 0, np.array([[10.0 - k, 3, -1.7, 0, 0, 0] for k in range(4)]),
                                np.zeros((4, 9))),
                 Tracklet("Car", 1.5, 1.6, 4.0, 1, np.array([[20.0, -3, -1.7, 0, 0, 0]] * 3), np.zeros((3, 9))),
                 Tracklet("Car", 1.5, 1.6, 4.0, 2, np.array([[5.0, -3, -1.7, 0, 0, 0]]), np.zeros((1, 9)))]
    # the lidar drives 1 m per 0.1 s along its x: the first car stands still in odom, the second keeps pace
    T_odom_velo = np.tile(np.eye(4), (4, 1, 1))
    T_odom_velo[:, 0, 3] = np.arange(4.0)
    stamps = np.arange(4) * 100_000_000
    speeds = tracklet_speeds(tracklets, T_odom_velo, stamps, window=1)
    np.testing.assert_allclose(speeds[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(speeds[1], 10.0)
    assert np.isnan(speeds[2]).all()
    T_cam_velo = np.eye(4)
    T_cam_velo[:3, :3] = VELO_TO_CAM_AXES
    K = np.array([[700.0, 0, 300], [0, 700, 100], [0, 0, 1]])
    boxes = tracklet_boxes(tracklets, 2, T_cam_velo, K, (600, 200), speeds)
    assert [(b.track_id, b.moving) for b in boxes] == [(1, False), (2, True), (3, None)]


def test_malformed_tracklets_name_the_problem(tmp_path):
    path = tmp_path / "tracklet_labels.xml"
    path.write_text(TRACKLETS.format(poses=pose_xml(10, 2, -1.7, 0.3), ped=pose_xml(-5, 0, -1.7, 0.0)))
    with pytest.raises(KittiFormatError, match=r"tracklet 0: <poses><count> says 2, found 1"):
        read_tracklets(path)
    path.write_text(TRACKLETS.format(poses="", ped="")[:400])
    with pytest.raises(KittiFormatError, match="tracklet_labels.xml: not well-formed XML"):
        read_tracklets(path)


def test_label_2_lines_to_boxes_and_back():
    line = "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59"
    box = parse_label_line(line, offset=np.array([0.06, 0.0, 0.0]), track_id=1)
    assert box.class_name == "Car" and box.occlusion == 0 and box.truncation == 0.0 and box.score == 1.0
    np.testing.assert_allclose(box.size, [3.64, 1.65, 1.67])  # (l, h, w) from KITTI's h, w, l
    np.testing.assert_allclose(box.center, [-0.65 - 0.06, 1.71 - 1.65 / 2, 46.70])
    np.testing.assert_allclose(box.box2d, [587.01, 173.33, 614.12, 200.12])
    assert box.rotation_y == -1.59
    assert format_label_line(box, offset=np.array([0.06, 0.0, 0.0])) == line
    dc = parse_label_line("DontCare -1 -1 -10 503.89 169.71 590.61 190.13 -1 -1 -1 -1000 -1000 -1000 -10")
    assert dc.class_name == "DontCare"
    np.testing.assert_allclose(dc.box2d, [503.89, 169.71, 590.61, 190.13])
    result = parse_label_line(line + " 0.93")
    assert result.score == 0.93
    with pytest.raises(ValueError, match="15 or 16 fields, got 4"):
        parse_label_line("Car 0 0 1")


def test_object_calib_and_label_file(tmp_path):
    (tmp_path / "calib.txt").write_text(
        "P0: 700 0 300 0 0 700 100 0 0 0 1 0\nP1: 700 0 300 -380 0 700 100 0 0 0 1 0\n"
        "P2: 700 0 300 42 0 700 100 0 0 0 1 0\nP3: 700 0 300 -338 0 700 100 0 0 0 1 0\n"
        "R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27\n"
        "Tr_imu_to_velo: 1 0 0 -0.81 0 1 0 0.32 0 0 1 -0.8\n\n"
    )
    calib = read_object_calib(tmp_path / "calib.txt")
    np.testing.assert_allclose(camera_offset(calib["P2"]), [0.06, 0, 0])
    assert calib["Tr_velo_to_cam"].shape == (3, 4)
    (tmp_path / "label.txt").write_text(
        "Pedestrian 0.00 0 -0.20 712.40 143.00 810.73 307.92 1.89 0.48 1.20 1.84 1.47 8.41 0.01\n"
        "Car 0.00 0 -1.58 587.01 173.33 614.12 200.12 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\nbroken line\n"
    )
    with pytest.raises(KittiFormatError, match="label.txt: line 3: a KITTI label line has 15 or 16"):
        read_label_file(tmp_path / "label.txt")


def test_cuboid_image_box_clips_edges_at_the_near_plane():
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    # a box from z = -1 to z = 3 straight ahead: the near-plane clip keeps its front part in view
    box = ObjectBox("Car", 1, np.array([0.0, 0, 1]), np.array([4.0, 1, 1.0]), -math.pi / 2, np.zeros(4))
    corners = box_corners(box.center, box.size, box.rotation_y)
    assert corners[:, 2].min() < 0
    box2d, truncation = cuboid_image_box(corners, K, (100, 100))
    np.testing.assert_allclose(box2d, [0, 0, 99, 99])  # at z = 0.1 the +-0.5 m faces span +-500 px
    assert truncation > 0.9
