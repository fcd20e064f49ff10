"""Round trip: a synthetic drive written in the KITTI raw layout and converted back with `objdepth kitti2mcap`
equals the synthetic bag written directly."""

from __future__ import annotations

import numpy as np
import pytest

from objdepth_ros.bag.readers import read_frames
from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.cli import main
from objdepth_ros.geometry.angles import wrap_angle
from objdepth_ros.kitti.calib import read_timestamps
from objdepth_ros.kitti.lidar import read_velodyne
from objdepth_ros.kitti.oxts import read_oxts
from objdepth_ros.kitti.raw_writer import LidarConfig, write_kitti_raw, write_synth_kitti_raw
from objdepth_ros.kitti.tracklets import read_tracklets
from objdepth_ros.synth.config import CameraConfig
from objdepth_ros.synth.world import SynthConfig, generate_drive

SEED = 3
LIDAR = LidarConfig(beams=64, azimuth_steps=1000)


def config() -> SynthConfig:
    return SynthConfig(frames=8, camera=CameraConfig(width=160, height=48))


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """The direct bag, the KITTI raw folder and the two conversions (Eigen pixel shift and exact pixels)."""
    tmp = tmp_path_factory.mktemp("kitti_roundtrip")
    with BagWriter(tmp / "direct") as writer:
        for frame in generate_drive(config(), SEED):
            writer.write_frame(frame)
    drive = write_synth_kitti_raw(config(), SEED, tmp / "raw", lidar=LIDAR, progress=False)
    for name, extra in (("eigen", []), ("exact", ["--exact-pixels"])):
        args = ["kitti2mcap", "--raw", str(tmp / "raw"), "--out", str(tmp / name), "--frame-id", "camera",
                "--no-progress", *extra]
        assert main(args) == 0
    bag = drive.name
    return {"drive": drive, "direct": list(read_frames(tmp / "direct")),
            "eigen": list(read_frames(tmp / "eigen" / bag)), "exact": list(read_frames(tmp / "exact" / bag))}


def test_kitti_raw_layout_is_what_kitti_tools_expect(drives):
    drive = drives["drive"]
    n = config().frames
    assert drive.parent.name == drive.name[:10] and drive.name.endswith("_drive_0001_sync")
    for calib in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        assert (drive.parent / calib).is_file()
    for sub, ext in (("image_02", "png"), ("velodyne_points", "bin"), ("oxts", "txt"), ("instances_02", "png")):
        assert sorted(p.name for p in (drive / sub / "data").iterdir()) == [f"{i:010d}.{ext}" for i in range(n)]
    stamps = read_timestamps(drive / "velodyne_points" / "timestamps.txt")
    np.testing.assert_array_equal(stamps, [f.stamp_ns for f in drives["direct"]])
    scan = read_velodyne(drive / "velodyne_points" / "data" / "0000000003.bin")
    assert scan.shape[1] == 4 and len(scan) > 1000 and (scan[:, 0] > 0).all()  # in front, velodyne x forward
    assert ((scan[:, 3] >= 0) & (scan[:, 3] <= 1)).all()
    packets = np.stack([read_oxts(p) for p in sorted((drive / "oxts" / "data").iterdir())])
    np.testing.assert_allclose(packets[0, 3:5], 0.0, atol=1e-12)  # the IMU starts level
    speed = np.hypot(packets[:, 6], packets[:, 7])
    assert 7 < speed.mean() < 13  # the ego drives about 10 m/s
    np.testing.assert_allclose(packets[:, 13], 9.81, atol=0.5)  # specific force: gravity, up
    assert len(read_tracklets(drive / "tracklet_labels.xml")) >= max(
        o.track_id for f in drives["direct"] for o in f.objects)


def test_images_intrinsics_instances_and_poses_round_trip(drives):
    direct, back = drives["direct"], drives["eigen"]
    assert len(back) == len(direct)
    for a, b in zip(direct, back):
        assert (a.stamp_ns, a.frame_id) == (b.stamp_ns, b.frame_id)
        np.testing.assert_array_equal(b.image, a.image)
        np.testing.assert_array_equal(b.K, a.K)
        np.testing.assert_array_equal(b.instances, a.instances)
        np.testing.assert_allclose(b.T_odom_camera, a.T_odom_camera, atol=1e-6)  # lat/lon print ~1e-9 m


def test_lidar_depth_equals_the_rendered_depth_at_lidar_pixels(drives):
    for a, exact, eigen in zip(drives["direct"], drives["exact"], drives["eigen"]):
        hit = np.isfinite(exact.depth)
        assert hit.sum() > 500
        assert np.isfinite(a.depth[hit]).all()
        np.testing.assert_allclose(exact.depth[hit], a.depth[hit], rtol=1e-6)  # float32 points: rounding
        # the Eigen protocol stores each point at (round(v) - 1, round(u) - 1)
        np.testing.assert_array_equal(np.isfinite(eigen.depth[:-1, :-1]), hit[1:, 1:])
        assert np.isnan(eigen.depth[-1]).all() and np.isnan(eigen.depth[:, -1]).all()
        np.testing.assert_allclose(eigen.depth[:-1, :-1][hit[1:, 1:]], a.depth[1:, 1:][hit[1:, 1:]], rtol=1e-6)


def assert_boxes_equal(a_objects, b_objects, exact=True):
    """Exact: to float precision. Otherwise (no true tilt): 2D boxes within a pixel, truncation within 0.01,
    and motion unknown (None) for tracks listed in a single frame."""
    assert [(o.track_id, o.class_name) for o in b_objects] == [(o.track_id, o.class_name) for o in a_objects]
    for a, b in zip(a_objects, b_objects):
        np.testing.assert_allclose(b.center, a.center, atol=1e-9)
        np.testing.assert_allclose(b.size, a.size, rtol=1e-15)
        assert abs(wrap_angle(b.rotation_y - a.rotation_y)) < 1e-7
        np.testing.assert_allclose(b.box2d, a.box2d, atol=1e-5 if exact else 1.0)
        assert abs(b.truncation - a.truncation) < (1e-6 if exact else 0.01)
        assert b.occlusion == a.occlusion
        assert b.moving == a.moving or (not exact and b.moving is None)


def test_boxes_round_trip_with_motion_truncation_and_occlusion(drives):
    direct = drives["direct"]
    for a, b in zip(direct, drives["eigen"]):
        assert_boxes_equal(a.objects, b.objects)
    everything = [o for f in direct for o in f.objects]
    assert any(o.moving for o in everything) and not all(o.moving for o in everything)
    assert {o.occlusion for o in everything} >= {0, 2} and any(o.truncation > 0 for o in everything)


def test_frames_without_exact_poses_and_hidden_frames(drives, tmp_path):
    """Plain Frames (no object_poses): boxes level with the camera; a track missing from a middle frame is
    written as an out-of-image pose there and stays out of that frame."""
    frames = list(generate_drive(config(), SEED))
    listed = [{o.track_id for o in f.objects} for f in frames]
    tid = next(t for t in listed[2] if t in listed[1] and t in listed[3])
    frames[2].objects = [o for o in frames[2].objects if o.track_id != tid]
    frames[2].instances = np.where(frames[2].instances == tid, 0, frames[2].instances).astype(np.uint16)
    write_kitti_raw(frames, tmp_path / "raw", lidar=LIDAR, progress=False)
    assert main(["kitti2mcap", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "out"), "--frame-id", "camera",
                 "--no-progress"]) == 0
    back = list(read_frames(next((tmp_path / "out").iterdir())))
    assert tid not in {o.track_id for o in back[2].objects}
    for a, b in zip(frames, back):
        assert_boxes_equal(a.objects, b.objects, exact=False)
    seen = {}
    for f in frames:
        for o in f.objects:
            seen[o.track_id] = seen.get(o.track_id, 0) + 1
    unknown = {o.track_id for f in back for o in f.objects if o.moving is None}
    assert all(seen[t] == 1 for t in unknown)
    assert next(o for o in back[1].objects if o.track_id == tid).moving is not None


def test_synth_command_writes_the_kitti_raw_layout(tmp_path, capsys):
    args = ["synth", "--format", "kitti-raw", "--out", str(tmp_path / "raw"), "--frames", "2", "--size", "64x24",
            "--seed", "5", "--drive", "7", "--date", "2011_09_26"]
    assert main(args) == 0
    drive = tmp_path / "raw" / "2011_09_26" / "2011_09_26_drive_0007_sync"
    assert sorted(p.name for p in (drive / "image_02" / "data").iterdir()) == ["0000000000.png", "0000000001.png"]
    assert main(args) == 1 and "exists" in capsys.readouterr().err  # never replaced without --force
    assert main(["kitti2mcap", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert len(list(read_frames(tmp_path / "out" / "2011_09_26_drive_0007_sync"))) == 2


def test_frames_without_labels_give_a_drive_without_tracklets(tmp_path):
    frames = list(generate_drive(SynthConfig(frames=3, camera=CameraConfig(width=64, height=24)), SEED))
    for f in frames:
        f.objects, f.instances = None, None
    drive = write_kitti_raw(frames, tmp_path / "raw", lidar=LIDAR, progress=False)
    assert not (drive / "tracklet_labels.xml").exists() and not (drive / "instances_02").exists()
    assert main(["kitti2mcap", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    back = list(read_frames(tmp_path / "out" / drive.name))
    assert len(back) == 3 and all(f.objects is None and f.instances is None for f in back)
