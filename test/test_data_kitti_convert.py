"""`objdepth kitti2mcap` on tiny hand-written KITTI raw drives and object-benchmark folders."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from objdepth_ros.bag.readers import read_frames
from objdepth_ros.cli import main
from objdepth_ros.kitti.calib import format_timestamp, parse_timestamp
from objdepth_ros.kitti.convert import ConvertOptions, convert_raw, raw_split_selection, read_kitti_object
from objdepth_ros.kitti.oxts import EARTH_RADIUS
from objdepth_ros.kitti.splits import split_key

W, H = 20, 10
K = np.array([[100.0, 0, 10], [0, 100, 5], [0, 0, 1]])
STAMP0 = "2011-09-26 13:02:25.961661696"
STAMP0_NS = parse_timestamp(STAMP0)


def write_day(day):
    """Calibration with KITTI's axes, no rotation residue: velodyne (x, y, z) -> camera 0 (-y, -z, x), camera 0
    0.27 m ahead of the lidar; camera 2 0.1 m right of camera 0, camera 3 0.4 m left."""
    day.mkdir(parents=True, exist_ok=True)
    (day / "calib_cam_to_cam.txt").write_text(
        "calib_time: 09-Jan-2012 13:57:47\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
        f"S_rect_02: {W} {H}\nP_rect_02: 100 0 10 10 0 100 5 0 0 0 1 0\n"
        f"S_rect_03: {W} {H}\nP_rect_03: 100 0 10 -40 0 100 5 0 0 0 1 0\n")
    (day / "calib_velo_to_cam.txt").write_text("R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 -0.27\n")
    (day / "calib_imu_to_velo.txt").write_text("R: 1 0 0 0 1 0 0 0 1\nT: -0.8 0 0\n")


def pose_item(tx, ty, tz, rz):
    fields = dict(tx=tx, ty=ty, tz=tz, rx=0, ry=0, rz=rz, state=2, occlusion=1, occlusion_kf=0, truncation=0,
                  amt_occlusion=0, amt_occlusion_kf=-1, amt_border_l=0, amt_border_r=0, amt_border_kf=-1)
    return "<item>" + "".join(f"<{k}>{v}</{k}>" for k, v in fields.items()) + "</item>"


def write_drive(root, name="2011_09_26_drive_0001_sync", frames=3, cameras=(2, 3)):
    """A drive driving 1 m per frame north (yaw 90 deg), one point 10 m ahead, one car tracklet."""
    day = root / name[:10]
    write_day(day)
    drive = day / name
    lat0, lon0 = 49.0, 8.4
    north = 180.0 / math.pi / EARTH_RADIUS  # degrees of latitude per metre at the origin (scale/cos = 1)
    stamps = "".join(format_timestamp(STAMP0_NS + i * 100_000_000) + "\n" for i in range(frames))
    for sub in ("oxts", "velodyne_points"):
        (drive / sub / "data").mkdir(parents=True)
        (drive / sub / "timestamps.txt").write_text(stamps)
    for i in range(frames):
        lat = lat0 + i * north  # Mercator y ~ er * ln tan(...) : 1 m per frame to first order
        packet = [lat, lon0, 100.0, 0.0, 0.0, math.pi / 2] + [0.0] * 19 + [4, 10, 4, 4, 6]
        (drive / "oxts" / "data" / f"{i:010d}.txt").write_text(" ".join(repr(float(v)) for v in packet))
        np.array([[10.0, 0.0, 0.0, 0.5], [-5.0, 0.0, 0.0, 0.5]], dtype=np.float32).tofile(
            drive / "velodyne_points" / "data" / f"{i:010d}.bin")
    for cam in cameras:
        (drive / f"image_0{cam}" / "data").mkdir(parents=True)
        (drive / f"image_0{cam}" / "timestamps.txt").write_text(stamps)
        for i in range(frames):
            image = np.full((H, W, 3), (10 * i, 20 * cam, 30), dtype=np.uint8)  # RGB
            cv2.imwrite(str(drive / f"image_0{cam}" / "data" / f"{i:010d}.png"), image[..., ::-1])
    poses = "".join(pose_item(8.0, 0.0, -1.0, -math.pi / 2) for _ in range(frames))
    (drive / "tracklet_labels.xml").write_text(
        "<?xml version='1.0'?><boost_serialization><tracklets><count>1</count><item_version>1</item_version>"
        "<item><objectType>Car</objectType><h>1.5</h><w>1.6</w><l>4.0</l><first_frame>0</first_frame>"
        f"<poses><count>{frames}</count><item_version>2</item_version>{poses}</poses><finished>1</finished>"
        "</item></tracklets></boost_serialization>")
    return drive


def test_drive_converts_to_a_bag_with_hand_computed_ground_truth(tmp_path):
    write_drive(tmp_path / "raw")
    assert main(["kitti2mcap", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    frames = list(read_frames(tmp_path / "out" / "2011_09_26_drive_0001_sync"))
    assert len(frames) == 3
    f = frames[1]
    assert f.stamp_ns == STAMP0_NS + 100_000_000 and f.frame_id == "camera_color_left"
    np.testing.assert_array_equal(f.image[0, 0], [10, 40, 30])
    np.testing.assert_allclose(f.K, K)
    # velodyne (10, 0, 0) -> camera 2 (0.1, 0, 9.73): u = 10 + 100 * 0.1 / 9.73 = 11.03 -> 11 - 1, v = 5 - 1
    expected = np.full((H, W), np.nan, dtype=np.float32)
    expected[4, 10] = 9.73
    np.testing.assert_array_equal(f.depth, expected)
    # odom: 1 m per frame forward = camera +z (to 1e-6: the Mercator northing is 1 m only to first order)
    np.testing.assert_allclose(f.T_odom_camera[:3, 3], [0, 0, 1.0], atol=1e-6)
    np.testing.assert_allclose(f.T_odom_camera[:3, :3], np.eye(3), atol=1e-9)
    # the car: bottom centre (8, 0, -1) + h/2 -> (8, 0, -0.25) -> camera 2 (0.1, 0.25, 7.73), heading camera +x
    (car,) = f.objects
    assert (car.class_name, car.track_id, car.occlusion) == ("Car", 1, 1)
    np.testing.assert_allclose(car.center, [0.1, 0.25, 7.73], atol=1e-12)
    assert abs(car.rotation_y) < 1e-12
    # corners x 0.1 +- 2, y 0.25 +- 0.75, z 7.73 +- 0.8: the 2D box covers the 20x10 image
    np.testing.assert_allclose(car.box2d, [0, 0, W - 1, H - 1])
    assert car.moving is True  # it keeps 1 m ahead of the lidar, which drives 10 m/s


def test_malformed_drive_is_reported_by_name_and_skipped_then_resumed(tmp_path, capsys):
    raw, out = tmp_path / "raw", tmp_path / "out"
    write_drive(raw, "2011_09_26_drive_0001_sync")
    bad = write_drive(raw, "2011_09_26_drive_0002_sync")
    write_drive(raw, "2011_09_26_drive_0003_sync")
    packet = bad / "oxts" / "data" / "0000000001.txt"
    good = packet.read_bytes()
    packet.write_text("49.0 8.4 100.0\n")
    args = ["kitti2mcap", "--raw", str(raw), "--out", str(out), "--no-progress"]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "2011_09_26/2011_09_26_drive_0002_sync camera 2" in err
    assert "oxts/data/0000000001.txt: an OXTS packet has 30 values, found 3" in err
    assert sorted(p.name for p in out.iterdir()) == ["2011_09_26_drive_0001_sync",
                                                     "2011_09_26_drive_0003_sync"]  # no partial bag
    # a second run skips the finished bags; once the drive is fixed it converts
    packet.write_bytes(good)
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert printed.count("skipped") == 2
    assert "written  2011_09_26/2011_09_26_drive_0002_sync camera 2: 3 frames" in printed


@pytest.mark.parametrize("breakage, message", [
    ("image", "image_02/data/0000000002.png: cannot be decoded as an image"),
    ("velodyne", "velodyne_points/data/0000000001.bin: file is missing"),
    ("stamps", "image_02/timestamps.txt: has 2 stamps, oxts/data has 3 packets"),
    ("tracklets", "tracklet_labels.xml: tracklet 0: <poses><count> says 3, found 2"),
    ("calib", "calib_cam_to_cam.txt: missing key 'P_rect_02'"),
])
def test_each_broken_file_is_named_and_leaves_no_bag(tmp_path, breakage, message):
    drive = write_drive(tmp_path / "raw", cameras=(2,))
    if breakage == "image":  # found only while writing: the bag being written must disappear
        (drive / "image_02" / "data" / "0000000002.png").write_bytes(b"not a png")
    elif breakage == "velodyne":
        (drive / "velodyne_points" / "data" / "0000000001.bin").unlink()
    elif breakage == "stamps":
        path = drive / "image_02" / "timestamps.txt"
        path.write_text("".join(path.read_text().splitlines(keepends=True)[:2]))
    elif breakage == "tracklets":
        path = drive / "tracklet_labels.xml"
        path.write_text(path.read_text().replace(pose_item(8.0, 0.0, -1.0, -math.pi / 2), "", 1))
    else:
        path = drive.parent / "calib_cam_to_cam.txt"
        path.write_text(path.read_text().replace("P_rect_02", "P_rect_09"))
    (outcome,) = convert_raw(tmp_path / "raw", tmp_path / "out", options=ConvertOptions(progress=False))
    assert outcome.status == "failed" and message in outcome.message
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_split_file_selects_frames_and_cameras(tmp_path):
    write_drive(tmp_path / "raw", frames=5)
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0001_sync 0000000002 l\n"
                     "2011_09_26/2011_09_26_drive_0001_sync 4 r\n2011_09_26/2011_09_26_drive_0099_sync 1 l\n")
    selection = raw_split_selection(split)
    assert {ref.name: cams for ref, cams in selection.items()} == {
        "2011_09_26_drive_0001_sync": {2: {2}, 3: {4}}, "2011_09_26_drive_0099_sync": {2: {1}}}
    outcomes = convert_raw(tmp_path / "raw", tmp_path / "out", split=split,
                           options=ConvertOptions(cameras=(2, 3), neighbors=1, progress=False))
    status = {(o.drive.split("/")[1], o.camera): o.status for o in outcomes}
    assert status == {("2011_09_26_drive_0001_sync", 2): "written", ("2011_09_26_drive_0001_sync", 3): "written",
                      ("2011_09_26_drive_0099_sync", 2): "failed"}
    stamps = lambda bag: [(f.stamp_ns - STAMP0_NS) // 100_000_000  # noqa: E731
                          for f in read_frames(tmp_path / "out" / bag)]
    assert stamps("2011_09_26_drive_0001_sync") == [1, 2, 3]
    assert stamps("2011_09_26_drive_0001_sync_image_03") == [3, 4]  # +-1 neighbour, clipped at the drive's end
    # odometry stays anchored at the drive's frame 0, whatever the selection
    first = next(read_frames(tmp_path / "out" / "2011_09_26_drive_0001_sync"))
    np.testing.assert_allclose(first.T_odom_camera[:3, 3], [0, 0, 1.0], atol=1e-6)
    # bag names are those `objdepth eval --split` looks up for sides l and r
    assert {o.path.name for o in outcomes if o.status == "written"} == {
        split_key("2011_09_26_drive_0001_sync", "l"), split_key("2011_09_26_drive_0001_sync", "r")}
    (tmp_path / "odom.txt").write_text("9 0 l\n")
    with pytest.raises(ValueError, match="line 1 is not 'YYYY_MM_DD/<drive>_sync FRAME l|r'"):
        raw_split_selection(tmp_path / "odom.txt")


def test_velodyne_depth_option_stores_velodyne_x(tmp_path):
    write_drive(tmp_path / "raw", cameras=(2,))
    outcomes = convert_raw(tmp_path / "raw", tmp_path / "out",
                           options=ConvertOptions(velodyne_depth=True, eigen_pixel_shift=False, progress=False))
    assert outcomes[0].status == "written"
    depth = next(read_frames(outcomes[0].path)).depth
    assert depth[5, 11] == 10.0 and np.isfinite(depth).sum() == 1


def write_object_split(root):
    base = root / "training"
    for sub in ("image_2", "label_2", "calib"):
        (base / sub).mkdir(parents=True)
    for i in (0, 7):
        cv2.imwrite(str(base / "image_2" / f"{i:06d}.png"), np.full((H, W, 3), i, dtype=np.uint8))
        (base / "calib" / f"{i:06d}.txt").write_text(
            "P0: 100 0 10 0 0 100 5 0 0 0 1 0\nP1: 100 0 10 -54 0 100 5 0 0 0 1 0\n"
            "P2: 100 0 10 6 0 100 5 0 0 0 1 0\nP3: 100 0 10 -48 0 100 5 0 0 0 1 0\n"
            "R0_rect: 1 0 0 0 1 0 0 0 1\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 -0.27\n")
        (base / "label_2" / f"{i:06d}.txt").write_text(
            "Car 0.00 0 -1.58 5.0 2.0 9.0 8.0 1.65 1.67 3.64 -0.65 1.71 46.70 -1.59\n"
            "DontCare -1 -1 -10 1.0 1.0 3.0 3.0 -1 -1 -1 -1000 -1000 -1000 -10\n")


def test_object_benchmark_frames_and_bag(tmp_path):
    write_object_split(tmp_path / "object")
    frames = list(read_kitti_object(tmp_path / "object"))
    assert [f.stamp_ns for f in frames] == [0, 700_000_000]
    car, dont_care = frames[1].objects
    np.testing.assert_allclose(frames[1].K, K)
    # label location is in the rectified reference frame; camera 2 sits 6 / 100 = 0.06 m right of it
    np.testing.assert_allclose(car.center, [-0.65 - 0.06, 1.71 - 1.65 / 2, 46.70])
    assert dont_care.class_name == "DontCare" and (car.track_id, dont_care.track_id) == (1, 2)
    (tmp_path / "val.txt").write_text("000007\n")
    assert [f.stamp_ns for f in read_kitti_object(tmp_path / "object", tmp_path / "val.txt")] == [700_000_000]
    assert main(["kitti2mcap", "--object", str(tmp_path / "object"), "--object-split", str(tmp_path / "val.txt"),
                 "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    (back,) = read_frames(tmp_path / "out" / "kitti_object_val")
    assert [o.class_name for o in back.objects] == ["Car", "DontCare"]
    np.testing.assert_allclose(back.objects[0].center, car.center)
    with pytest.raises(FileNotFoundError, match="image_2 is missing"):
        next(read_kitti_object(tmp_path / "nothing"))
