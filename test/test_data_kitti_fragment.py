"""KITTI fragments: raw drives with images, velodyne and calibration but no OXTS and/or no timestamps.

They must convert into depth-only bags (no /gt/odom, nominal 10 Hz stamps where the drive has none) with a
one-line warning that says what is missing and what it costs, must train (windows chosen by image change),
and a drive broken in any other way must still fail by name.
"""

from __future__ import annotations

import calendar
import shutil

import cv2
import numpy as np
import pytest
from test_data_kitti_convert import STAMP0_NS, H, W, write_drive

from objdepth_ros.bag.inspect import inspect_bag
from objdepth_ros.bag.readers import read_frames
from objdepth_ros.cli import main
from objdepth_ros.kitti.convert import NOMINAL_PERIOD_NS, ConvertOptions, convert_raw
from objdepth_ros.train.frame_cache import load_bag_store
from objdepth_ros.train.windows import WindowConfig, WindowDataset, select_windows

DRIVE = "2011_09_26_drive_0001_sync"
MIDNIGHT_NS = calendar.timegm((2011, 9, 26, 0, 0, 0)) * 1_000_000_000


def fragment(root, frames=3, oxts=False, stamps=False, **kw):
    """`write_drive`'s drive (hand-computed ground truth) with its OXTS and/or timestamps removed."""
    drive = write_drive(root, DRIVE, frames=frames, **kw)
    if not oxts:
        shutil.rmtree(drive / "oxts")
    if not stamps:
        for f in drive.glob("*/timestamps.txt"):
            f.unlink()
    return drive


def convert(root, out, **kw):
    (outcome,) = convert_raw(root, out, options=ConvertOptions(progress=False, **kw))
    return outcome


def test_fragment_converts_to_a_depth_only_bag_at_the_nominal_10_hz(tmp_path, capsys):
    fragment(tmp_path / "raw", cameras=(2,))
    assert main(["kitti2mcap", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    # one warning line that names what is missing and what it costs
    assert len(err) == 1 and err[0].startswith(f"warning  2011_09_26/{DRIVE} camera 2: no oxts/ and no "
                                               "image_02/timestamps.txt")
    for cost in ("no odometry ground truth", "/gt/odom", "no min_translation filter", "image change",
                 "nominal 10 Hz"):
        assert cost in err[0]
    bag = tmp_path / "out" / DRIVE
    frames = list(read_frames(bag))
    assert [f.stamp_ns for f in frames] == [MIDNIGHT_NS + i * NOMINAL_PERIOD_NS for i in range(3)]
    assert all(f.T_odom_camera is None for f in frames)
    assert "/gt/odom" not in {t.topic for t in inspect_bag(bag).topics}
    # the geometry is the complete drive's: velodyne (10, 0, 0) -> camera 2 (0.1, 0, 9.73) -> pixel (10, 4)
    expected = np.full((H, W), np.nan, dtype=np.float32)
    expected[4, 10] = 9.73
    np.testing.assert_array_equal(frames[1].depth, expected)
    np.testing.assert_allclose(frames[1].K, [[100.0, 0, 10], [0, 100, 5], [0, 0, 1]])
    # the tracklet's car is still there, without a moving flag (that needs the car's motion in odom)
    (car,) = frames[1].objects
    np.testing.assert_allclose(car.center, [0.1, 0.25, 7.73], atol=1e-12)
    assert car.moving is None


def test_missing_oxts_keeps_the_recorded_stamps_and_missing_stamps_keep_the_odometry(tmp_path):
    no_oxts = convert(fragment(tmp_path / "a", stamps=True, cameras=(2,)).parents[1], tmp_path / "out_a")
    assert no_oxts.status == "written" and no_oxts.warning.startswith("no oxts/:")
    assert "timestamps" not in no_oxts.warning and "nominal" not in no_oxts.warning
    frames = list(read_frames(no_oxts.path))
    assert [f.stamp_ns for f in frames] == [STAMP0_NS + i * 100_000_000 for i in range(3)]
    assert all(f.T_odom_camera is None for f in frames)

    no_stamps = convert(fragment(tmp_path / "b", oxts=True, cameras=(2,)).parents[1], tmp_path / "out_b")
    assert no_stamps.status == "written" and no_stamps.warning.startswith("no image_02/timestamps.txt:")
    assert "odometry" not in no_stamps.warning
    frames = list(read_frames(no_stamps.path))
    assert [f.stamp_ns for f in frames] == [MIDNIGHT_NS + i * NOMINAL_PERIOD_NS for i in range(3)]
    np.testing.assert_allclose(frames[2].T_odom_camera[:3, 3], [0, 0, 2.0], atol=1e-6)  # 1 m per frame
    assert frames[2].objects[0].moving is True


def test_complete_drive_has_no_warning(tmp_path):
    outcome = convert(write_drive(tmp_path / "raw", DRIVE, cameras=(2,)).parents[1], tmp_path / "out")
    assert outcome.status == "written" and outcome.warning == ""


def test_sub_range_fragment_keeps_the_drive_frame_numbers_and_stamps(tmp_path):
    """Frames 2-4 of a drive (a fragment laid out without renumbering) are stamped as in the whole drive, so
    bags of sub-ranges (training 0-39, test 40-77) pair by stamp with a bag of the whole fragment."""
    drive = fragment(tmp_path / "raw", frames=5, cameras=(2,))
    for i in (0, 1):
        (drive / "image_02" / "data" / f"{i:010d}.png").unlink()
        (drive / "velodyne_points" / "data" / f"{i:010d}.bin").unlink()
    outcome = convert(tmp_path / "raw", tmp_path / "out")
    assert (outcome.status, outcome.frames) == ("written", 3)
    frames = list(read_frames(outcome.path))
    assert [(f.stamp_ns - MIDNIGHT_NS) // NOMINAL_PERIOD_NS for f in frames] == [2, 3, 4]
    assert [int(f.image[0, 0, 0]) for f in frames] == [20, 30, 40]  # write_drive's red = 10 x frame


@pytest.mark.parametrize("breakage, message", [
    ("calib", "2011_09_26/calib_velo_to_cam.txt: file is missing"),
    ("image", "image_02/data/0000000001.png: file is missing"),
    ("velodyne", "velodyne_points/data/0000000002.bin: size 10 bytes is not a whole number of 16-byte points"),
    ("extra scan", "image_02/data/0000000003.png: file is missing"),
    ("stamps", "image_02/timestamps.txt: has 2 stamps, the drive's images and scans are numbered 0..2"),
    ("empty oxts", "oxts/data: no OXTS packets (*.txt)"),
    ("no frames", "image_02/data: no frames (0000000000.png ...) and no oxts/ to count them by"),
])
def test_a_fragment_broken_in_another_way_fails_by_name(tmp_path, breakage, message):
    drive = fragment(tmp_path / "raw", cameras=(2,), stamps=breakage == "stamps")
    if breakage == "calib":
        (drive.parent / "calib_velo_to_cam.txt").unlink()
    elif breakage == "image":
        (drive / "image_02" / "data" / "0000000001.png").unlink()
    elif breakage == "velodyne":
        (drive / "velodyne_points" / "data" / "0000000002.bin").write_bytes(b"0123456789")
    elif breakage == "extra scan":  # one scan more than images: counts differ
        np.zeros((4, 4), np.float32).tofile(drive / "velodyne_points" / "data" / "0000000003.bin")
    elif breakage == "stamps":
        path = drive / "image_02" / "timestamps.txt"
        path.write_text("".join(path.read_text().splitlines(keepends=True)[:2]))
    elif breakage == "empty oxts":
        (drive / "oxts" / "data").mkdir(parents=True)
    else:
        shutil.rmtree(drive / "image_02")
        shutil.rmtree(drive / "velodyne_points")
    outcome = convert(tmp_path / "raw", tmp_path / "out")
    assert outcome.status == "failed" and message in outcome.message, outcome.message
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def test_fragment_trains_on_windows_chosen_by_image_change(tmp_path):
    """Without /gt/odom the windows skip a standing camera by image change (no min_translation), and the
    windows carry no ground-truth motion."""
    drive = fragment(tmp_path / "raw", frames=7, cameras=(2,))
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    for i in range(7):  # frames 0-3: the camera stands (identical images); 3-6: the scene slides by 2 px a frame
        shift = 2 * max(0, i - 3)
        cv2.imwrite(str(drive / "image_02" / "data" / f"{i:010d}.png"), np.roll(texture, shift, axis=1)[..., ::-1])
    outcome = convert(tmp_path / "raw", tmp_path / "out")
    config = WindowConfig(size=(W, H), min_translation=1e9)  # would skip every window if it were applied
    store = load_bag_store(outcome.path, config.size)
    assert store.poses is None
    centres, skipped = select_windows(store, config)
    # centres 1, 2 see no change on either side, 3 only after it: skipped as static; 4 and 5 move both ways
    assert centres.tolist() == [4, 5] and skipped == {"gap": 0, "static": 3}
    dataset = WindowDataset([store], config)
    item = dataset[0]
    assert "T_gt" not in item and item["color"].shape == (3, 3, H, W) and "depth" in item
