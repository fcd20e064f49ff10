"""Bags of the schema: written frames read back equal (ours, rosbags, mcap), atomic writes, clear errors."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from objdepth_ros.bag.inspect import inspect_bag
from objdepth_ros.bag.readers import read_frames, read_predictions
from objdepth_ros.bag.schema import BagSchemaError
from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.cli import main
from objdepth_ros.records import Frame, ObjectBox, Prediction

H, W = 12, 20
K = np.array([[30.0, 0.0, 10.5], [0.0, 31.0, 6.25], [0.0, 0.0, 1.0]])
OBJECTS = [
    ObjectBox("Car", 4, np.array([1.0, 1.2, 15.0]), np.array([4.1, 1.5, 1.7]), 0.4, np.array([2.5, 3.0, 9.0, 8.5]),
              score=1.0, truncation=0.1, occlusion=1, moving=True),
    ObjectBox("Cyclist", 9, np.array([-2.0, 0.8, 9.0]), np.array([1.8, 1.7, 0.6]), -1.2,
              np.array([0.0, 1.0, 4.0, 11.0]), truncation=0.5, occlusion=2, moving=False),
    ObjectBox("Van", 12, np.array([3.0, 1.0, 30.0]), np.array([5.0, 2.0, 2.0]), 3.0, np.array([15.0, 4.0, 19.0, 7.0]),
              occlusion=3, moving=None),
]


def _frame(i: int, rng: np.random.Generator) -> Frame:
    depth = rng.uniform(1.0, 80.0, (H, W)).astype(np.float32)
    depth[:2] = np.nan  # sky
    T = np.eye(4)
    a = 0.05 * i
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = [0.1 * i, 0.0, 1.0 * i]
    return Frame(
        stamp_ns=1_700_000_000_000_000_000 + i * 100_000_000,
        frame_id="camera_optical",
        image=rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
        K=K.copy(),
        depth=depth,
        instances=rng.integers(0, 13, (H, W)).astype(np.uint16),
        objects=OBJECTS[: i % 4],
        T_odom_camera=T,
    )


@pytest.fixture(scope="module")
def frames() -> list[Frame]:
    rng = np.random.default_rng(3)
    return [_frame(i, rng) for i in range(4)]


@pytest.fixture(scope="module")
def bag(tmp_path_factory, frames) -> Path:
    path = tmp_path_factory.mktemp("bags") / "drive"
    with BagWriter(path) as writer:
        for f in frames:
            writer.write_frame(f)
    return path


def _assert_objects_equal(got: list[ObjectBox], want: list[ObjectBox]) -> None:
    assert len(got) == len(want)
    for a, b in zip(got, want):
        assert (a.class_name, a.track_id, a.score, a.truncation, a.occlusion, a.moving) == (
            b.class_name, b.track_id, b.score, b.truncation, b.occlusion, b.moving)
        np.testing.assert_array_equal(a.center, b.center)
        np.testing.assert_array_equal(a.size, b.size)
        np.testing.assert_array_equal(a.box2d, b.box2d)
        assert a.rotation_y == pytest.approx(b.rotation_y, abs=1e-14)


def test_written_frames_read_back_equal(bag, frames):
    assert sorted(os.listdir(bag)) == ["drive.mcap", "metadata.yaml"]
    assert not [p for p in os.listdir(bag.parent) if p.startswith(".")]  # no temporary left behind
    back = list(read_frames(bag))
    assert len(back) == len(frames)
    for got, want in zip(back, frames):
        assert (got.stamp_ns, got.frame_id) == (want.stamp_ns, want.frame_id)
        np.testing.assert_array_equal(got.image, want.image)
        np.testing.assert_array_equal(got.K, want.K)
        np.testing.assert_array_equal(got.depth, want.depth)  # NaN where NaN
        assert got.instances.dtype == np.uint16
        np.testing.assert_array_equal(got.instances, want.instances)
        _assert_objects_equal(got.objects, want.objects)
        np.testing.assert_allclose(got.T_odom_camera, want.T_odom_camera, atol=1e-15)
    # the bare .mcap inside the folder reads the same
    assert [f.stamp_ns for f in read_frames(bag / "drive.mcap")] == [f.stamp_ns for f in frames]


def test_rosbags_anyreader_decodes_the_bag_without_project_code(bag, frames):
    want = frames[3]
    with AnyReader([bag]) as reader:  # no type store given: the embedded definitions decode everything
        msgs = {}
        for conn, t_ns, raw in reader.messages():
            if t_ns == want.stamp_ns:
                msgs[conn.topic] = reader.deserialize(raw, conn.msgtype)
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types["/gt/objects"] == "vision_msgs/msg/Detection3DArray"
    img = msgs["/camera/image_raw"]
    assert (img.encoding, img.height, img.width, img.step) == ("rgb8", H, W, 3 * W)
    np.testing.assert_array_equal(img.data.reshape(H, W, 3), want.image)
    depth = msgs["/gt/depth"]
    assert depth.encoding == "32FC1" and depth.is_bigendian == 0
    np.testing.assert_array_equal(depth.data.view("<f4").reshape(H, W), want.depth)
    inst = msgs["/camera/instances"]
    assert inst.encoding == "mono16"
    np.testing.assert_array_equal(inst.data.view("<u2").reshape(H, W), want.instances)
    np.testing.assert_array_equal(msgs["/camera/camera_info"].k.reshape(3, 3), K)
    np.testing.assert_array_equal(msgs["/camera/camera_info"].p.reshape(3, 4)[:, :3], K)
    for topic in ("/camera/image_raw", "/camera/camera_info", "/camera/instances", "/gt/depth", "/gt/objects"):
        header = msgs[topic].header
        assert (header.frame_id, header.stamp.sec * 10**9 + header.stamp.nanosec) == ("camera_optical", want.stamp_ns)
    dets = msgs["/gt/objects"].detections
    assert [d.id for d in dets] == ["4", "9", "12"]
    car = dets[0]
    assert car.results[0].hypothesis.class_id == "Car"
    assert (car.bbox.center.position.x, car.bbox.center.position.y, car.bbox.center.position.z) == (1.0, 1.2, 15.0)
    assert car.bbox.center.orientation.y == pytest.approx(np.sin(0.2))
    assert list(car.results[0].pose.covariance[:7]) == [2.5, 3.0, 9.0, 8.5, 0.1, 1.0, 1.0]
    assert dets[2].results[0].pose.covariance[6] == -1.0
    odom = msgs["/gt/odom"]
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "camera_optical")
    p = odom.pose.pose.position
    assert (p.x, p.y, p.z) == pytest.approx((0.3, 0.0, 3.0))
    assert odom.pose.pose.orientation.y == pytest.approx(np.sin(0.075))


def test_mcap_reader_decodes_the_bag_without_project_code(bag, frames):
    seen = {}
    for rec in read_ros2_messages(str(bag / "drive.mcap")):
        if rec.log_time_ns == frames[1].stamp_ns:
            seen[rec.channel.topic] = (rec.schema.name, rec.ros_msg)
    assert seen["/gt/depth"][0] == "sensor_msgs/msg/Image"
    img = seen["/camera/image_raw"][1]
    np.testing.assert_array_equal(np.frombuffer(bytes(img.data), np.uint8).reshape(H, W, 3), frames[1].image)
    depth = np.frombuffer(bytes(seen["/gt/depth"][1].data), "<f4").reshape(H, W)
    np.testing.assert_array_equal(depth, frames[1].depth)
    inst = np.frombuffer(bytes(seen["/camera/instances"][1].data), "<u2").reshape(H, W)
    np.testing.assert_array_equal(inst, frames[1].instances)
    det = seen["/gt/objects"][1].detections[0]
    assert (det.id, det.results[0].hypothesis.class_id, det.bbox.size.x) == ("4", "Car", 4.1)
    assert list(det.results[0].pose.covariance[:7]) == [2.5, 3.0, 9.0, 8.5, 0.1, 1.0, 1.0]
    np.testing.assert_array_equal(np.asarray(seen["/camera/camera_info"][1].k).reshape(3, 3), K)
    assert seen["/gt/odom"][1].pose.pose.position.z == pytest.approx(1.0)


def test_chunks_are_zstd_compressed_unless_asked_not_to(bag, frames, tmp_path):
    from mcap.reader import make_reader

    def chunk_compressions(path):
        with open(path, "rb") as f:
            return {c.compression for c in make_reader(f).get_summary().chunk_indexes}

    assert chunk_compressions(bag / "drive.mcap") == {"zstd"}
    with BagWriter(tmp_path / "raw.mcap", compress=False) as writer:
        for frame in frames:
            writer.write_frame(frame)
    assert chunk_compressions(tmp_path / "raw.mcap") == {""}
    assert (tmp_path / "raw.mcap").stat().st_size > (bag / "drive.mcap").stat().st_size
    assert [f.stamp_ns for f in read_frames(tmp_path / "raw.mcap")] == [f.stamp_ns for f in frames]


def test_predictions_round_trip_with_tf(tmp_path):
    depth = np.full((6, 10), 7.5, np.float32)
    depth[0, 0] = np.nan
    T = np.eye(4)
    T[2, 3] = 2.0
    preds = [Prediction(100 + i, "cam", depth + i, K / 2, OBJECTS[:i], T if i else None) for i in range(3)]
    colormap = np.zeros((6, 10, 3), np.uint8)
    with BagWriter(tmp_path / "out.mcap") as writer:  # a bare .mcap file
        for p in preds:
            writer.write_prediction(p, colormap=colormap, speeds={4: 3.0})
    assert (tmp_path / "out.mcap").is_file()
    back = list(read_predictions(tmp_path / "out.mcap"))
    assert [p.stamp_ns for p in back] == [100, 101, 102]
    for got, want in zip(back, preds):
        np.testing.assert_array_equal(got.depth, want.depth)
        np.testing.assert_array_equal(got.K, K / 2)
        _assert_objects_equal(got.objects, want.objects)
        assert (got.T_odom_camera is None) == (want.T_odom_camera is None)
    np.testing.assert_allclose(back[2].T_odom_camera, T, atol=1e-12)  # back from the base frame's odometry
    with AnyReader([tmp_path / "out.mcap"]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        msgs = {}
        for c, _, raw in reader.messages():
            msgs.setdefault(c.topic, []).append(reader.deserialize(raw, c.msgtype))
    assert counts == {"/objdepth/depth/image": 3, "/objdepth/depth/camera_info": 3, "/objdepth/depth_colormap": 3,
                      "/objdepth/objects": 3, "/objdepth/objects/markers": 3, "/objdepth/odom": 2, "/tf": 2,
                      "/tf_static": 1}
    tf, odom, mount = msgs["/tf"][1].transforms[0], msgs["/objdepth/odom"][1], msgs["/tf_static"][0].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert (mount.header.frame_id, mount.child_frame_id) == ("base_link", "cam")
    # REP 103: the camera's 2 m along its optical z are 2 m along the base's x (forward)
    p = odom.pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], [2.0, 0.0, 0.0], atol=1e-12)
    report = inspect_bag(tmp_path / "out.mcap")
    assert report.predictions == 3 and report.ok, report.violations


def test_predictions_of_the_old_names_and_camera_odometry_still_read(tmp_path):
    depth = np.full((6, 10), 7.5, np.float32)
    T = np.eye(4)
    T[2, 3] = 2.0
    preds = [Prediction(100 + i, "cam", depth, K / 2, [], T) for i in range(2)]
    old = {"depth": "/objdepth/depth", "colormap": "/objdepth/depth/colormap"}
    with BagWriter(tmp_path / "old.mcap", base_frame="") as writer:  # camera odometry, no /tf_static
        for p in preds:
            header = writer.build.header(p.stamp_ns, "cam")
            writer.write(old["depth"], "sensor_msgs/msg/Image", writer.build.image(depth, "32FC1", header), p.stamp_ns)
            writer.write("/objdepth/depth/camera_info", "sensor_msgs/msg/CameraInfo",
                         writer.build.camera_info(p.K, 10, 6, header), p.stamp_ns)
            writer.write("/objdepth/odom", "nav_msgs/msg/Odometry",
                         writer.build.odometry(T, writer.build.header(p.stamp_ns, "odom"), "cam"), p.stamp_ns)
    back = list(read_predictions(tmp_path / "old.mcap"))
    assert [p.stamp_ns for p in back] == [100, 101]
    np.testing.assert_array_equal(back[1].T_odom_camera, T)
    assert inspect_bag(tmp_path / "old.mcap").predictions == 2


def test_compressed_png_images_are_lossless(tmp_path, frames):
    with BagWriter(tmp_path / "png", image_format="png") as writer:
        writer.write_frame(frames[1])
    (got,) = read_frames(tmp_path / "png")
    np.testing.assert_array_equal(got.image, frames[1].image)
    assert "/camera/image_raw/compressed" in {t.topic for t in inspect_bag(tmp_path / "png").topics}


def test_writer_is_atomic_and_refuses_to_overwrite(tmp_path, frames):
    path = tmp_path / "bag"
    with pytest.raises(RuntimeError, match="boom"), BagWriter(path) as writer:
        writer.write_frame(frames[0])
        raise RuntimeError("boom")
    assert os.listdir(tmp_path) == []  # neither the bag nor a partial one
    with BagWriter(path) as writer:
        writer.write_frame(frames[0])
    with pytest.raises(FileExistsError, match="exists; pass overwrite=True"), BagWriter(path):
        pass
    with BagWriter(path, overwrite=True) as writer:
        writer.write_frame(frames[2])
        writer.write_frame(frames[3])
    assert [f.stamp_ns for f in read_frames(path)] == [frames[2].stamp_ns, frames[3].stamp_ns]
    assert sorted(os.listdir(tmp_path)) == ["bag"]


def test_writer_rejects_bad_frames(tmp_path, frames):
    with BagWriter(tmp_path / "b") as writer:
        writer.write_frame(frames[1])
        with pytest.raises(ValueError, match="not after the previous one"):
            writer.write_frame(frames[0])
        bad = Frame(frames[2].stamp_ns, "c", frames[2].image, K, depth=np.zeros((3, 3), np.float32))
        with pytest.raises(ValueError, match=r"Frame.depth has shape \(3, 3\); it must match the image"):
            writer.write_frame(bad)
        with pytest.raises(ValueError, match=r"Frame.image must be \(H, W, 3\) uint8"):
            writer.write_frame(Frame(frames[3].stamp_ns, "c", frames[3].image[..., 0], K))


# ------------------------------------------------------------------------------------ bad input


def _raw_bag(path: Path, messages) -> Path:
    """A bag from (topic, msgtype, message builder -> msg, stamp) tuples, for malformed bags."""
    with BagWriter(path) as writer:
        for topic, msgtype, make, stamp in messages:
            writer.write(topic, msgtype, make(writer.build), stamp)
    return path


IMG = "sensor_msgs/msg/Image"
INFO = "sensor_msgs/msg/CameraInfo"
RGB = np.zeros((H, W, 3), np.uint8)


def _image(stamp, encoding="rgb8", arr=RGB, frame_id="cam"):
    return ("/camera/image_raw", IMG, lambda b: b.image(arr, encoding, b.header(stamp, frame_id)), stamp)


def _info(stamp, frame_id="cam", size=(W, H)):
    return ("/camera/camera_info", INFO, lambda b: b.camera_info(K, *size, b.header(stamp, frame_id)), stamp)


def test_truncated_bag_says_so(bag, tmp_path):
    data = (bag / "drive.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(BagSchemaError, match=r"cut.mcap: the bag is truncated or corrupt .*re-record it or convert"):
        next(read_frames(cut))
    report = inspect_bag(cut)
    assert not report.ok and "truncated" in report.violations[0]
    assert main(["bag", "info", str(cut)]) == 1
    folder = tmp_path / "folder"  # a bag folder whose .mcap was cut (disk full, killed recorder)
    folder.mkdir()
    (folder / "metadata.yaml").write_bytes((bag / "metadata.yaml").read_bytes())
    (folder / "drive.mcap").write_bytes(data[:-100])
    with pytest.raises(BagSchemaError, match=r"the bag is truncated or corrupt"):
        list(read_frames(folder))


def test_folder_without_metadata_reads_its_lone_mcap(bag, tmp_path, frames):
    folder = tmp_path / "nometa"
    folder.mkdir()
    (folder / "drive.mcap").write_bytes((bag / "drive.mcap").read_bytes())
    assert len(list(read_frames(folder))) == len(frames)
    (folder / "other.mcap").write_bytes(b"")
    with pytest.raises(BagSchemaError, match=r"has no metadata.yaml and 2 .mcap files"):
        next(read_frames(folder))


def test_missing_topic_is_named(tmp_path):
    path = _raw_bag(tmp_path / "noinfo", [_image(10)])
    with pytest.raises(BagSchemaError, match=r"^/camera/camera_info: missing topic /camera/camera_info "
                                             r"\(sensor_msgs/msg/CameraInfo\); the bag has \['/camera/image_raw'\]"):
        next(read_frames(path))
    good = _raw_bag(tmp_path / "nodepth", [_image(10), _info(10)])
    with pytest.raises(BagSchemaError, match=r"^/gt/depth: missing topic /gt/depth"):
        next(read_frames(good, require=("image", "camera_info", "depth")))
    assert next(read_frames(good)).depth is None
    noimage = _raw_bag(tmp_path / "noimage", [_info(10)])
    with pytest.raises(BagSchemaError, match=r"missing topic /camera/image_raw \(sensor_msgs/msg/Image\) or "
                                             r"/camera/image_raw/compressed"):
        next(read_frames(noimage))


def test_wrong_encoding_and_type_are_named(tmp_path):
    mono = _raw_bag(tmp_path / "mono", [_image(10, "mono8", RGB[..., 0]), _info(10)])
    with pytest.raises(BagSchemaError, match=r"^/camera/image_raw: stamp 10 ns: encoding 'mono8', "
                                             r"the schema allows rgb8, bgr8"):
        next(read_frames(mono))
    wrong_type = _raw_bag(tmp_path / "type", [_image(10), ("/camera/camera_info", IMG,
                                                           lambda b: b.image(RGB, "rgb8", b.header(10, "cam")), 10)])
    with pytest.raises(BagSchemaError, match=r"^/camera/camera_info: has type sensor_msgs/msg/Image, "
                                             r"the schema requires sensor_msgs/msg/CameraInfo"):
        next(read_frames(wrong_type))


def test_unpaired_stamps_are_named(tmp_path):
    path = _raw_bag(tmp_path / "unpaired", [_image(1000), _info(1000), _image(2000), _info(2500)])
    frames = read_frames(path)
    assert next(frames).stamp_ns == 1000
    with pytest.raises(BagSchemaError, match=r"^/camera/camera_info: no camera_info message has header stamp "
                                             r"2000 ns, the stamp of /camera/image_raw \(nearby camera_info "
                                             r"stamps: \[2500\]\)"):
        next(frames)
    report = inspect_bag(path)
    assert report.frames == 1 and len(report.violations) == 2  # the lone image and the lone CameraInfo
    assert "no image message has header stamp 2500 ns" in report.violations[1]


def test_frame_ids_and_sizes_must_agree(tmp_path):
    path = _raw_bag(tmp_path / "ids", [_image(10), _info(10, frame_id="other")])
    with pytest.raises(BagSchemaError, match=r"/camera/camera_info: stamp 10 ns: header.frame_id 'other' differs "
                                             r"from the image's 'cam'"):
        next(read_frames(path))
    path = _raw_bag(tmp_path / "size", [_image(10), _info(10, size=(W * 2, H * 2))])
    with pytest.raises(BagSchemaError, match=r"/camera/camera_info: stamp 10 ns: size 40x24 differs from the "
                                             r"image's 20x12"):
        next(read_frames(path))


def test_bag_info_reports_and_exit_codes(bag, tmp_path, capsys):
    report = inspect_bag(bag)
    assert report.ok and report.frames == 4 and report.resolution == (W, H)
    np.testing.assert_array_equal(report.K, K)
    assert report.objects_per_frame == (0, 1.5, 3)
    rates = {t.topic: t.rate_hz for t in report.topics}
    assert rates["/camera/image_raw"] == pytest.approx(10.0)
    assert report.duration_s == pytest.approx(0.3)
    assert main(["bag", "info", str(bag)]) == 0
    out = capsys.readouterr().out
    assert "/gt/objects" in out and "vision_msgs/msg/Detection3DArray" in out and "schema     OK" in out
    assert "resolution 20 x 12" in out and "fx 30.000" in out
    bad = _raw_bag(tmp_path / "bad", [_image(10, "mono8", RGB[..., 0]), _info(10)])
    assert main(["bag", "info", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "VIOLATED (1 problem)" in out and "encoding 'mono8'" in out
    assert main(["bag", "info", str(tmp_path / "nothing")]) == 1
    assert "does not exist" in capsys.readouterr().err


def test_bgr8_images_read_back_as_rgb(tmp_path):
    rgb = np.arange(H * W * 3, dtype=np.uint8).reshape(H, W, 3)
    path = _raw_bag(tmp_path / "bgr", [_image(10, "bgr8", rgb), _info(10)])
    (frame,) = read_frames(path)
    np.testing.assert_array_equal(frame.image, rgb)
    assert frame.depth is None and frame.objects is None and frame.T_odom_camera is None


def test_bag_info_does_not_import_torch(bag):
    """Checking a bag is a quick tool: it must not pay torch's 2-3 s import (nor need torch at all)."""
    import subprocess
    import sys

    code = ("import sys; from objdepth_ros.cli import main; code = main(['bag', 'info', sys.argv[1]]); "
            "assert 'torch' not in sys.modules, 'torch was imported'; raise SystemExit(code)")
    proc = subprocess.run([sys.executable, "-c", code, str(bag)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "schema" in proc.stdout and "OK" in proc.stdout
