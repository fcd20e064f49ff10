"""Reading and writing bags of the project's schema (data.schema): rosbag2 folders with MCAP storage.

`BagWriter` writes `Frame`s (ground truth) and `Prediction`s (outputs) with the message definitions
embedded, atomically: a bag appears at its path only when writing finished without an exception.
`read_frames` / `read_predictions` stream a bag back (bag folder or bare .mcap), pairing each frame's
messages by header stamp, and validate it on the way: problems raise `BagSchemaError`, which names the
topic and says what is wrong. `inspect_bag` scans a whole bag and lists every violation instead.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from ..geometry.frames import KITTI_MOUNT_RPY, KITTI_MOUNT_XYZ, base_odometry, camera_odometry, mount_transform
from .convert import (
    camera_info_to_K,
    compressed_to_array,
    image_to_array,
    objects_from_detection3d_array,
    pose_to_matrix,
    stamp_to_ns,
)
from .frame import Frame, Prediction
from .messages import MessageBuilder, RosbagsFactory
from .schema import (
    BASE_FRAME,
    COMPRESSED_IMAGE,
    GT_TOPICS,
    LEGACY_PREDICTION_TOPICS,
    MOUNT_TOPIC,
    ODOM_FRAME,
    PREDICTION_TOPICS,
    BagSchemaError,
    TopicSpec,
    check_frame_group,
    gt_topic,
    message_headers,
    message_problem,
    prediction_topic,
)
from .typestore import get_typestore

PAIRING_WINDOW_NS = 1_000_000_000  # messages of one frame further apart than this in log time cannot pair


# ----------------------------------------------------------------------------------------------- writing


class BagWriter:
    """Context manager writing one bag (folder, or a bare file when `path` ends in .mcap) atomically.

    The bag is written into a hidden temporary sibling and renamed onto `path` on a clean exit; on an
    exception the partial bag is removed and `path` is left as it was.
    `image_format` 'raw' writes /camera/image_raw rgb8; 'png'/'jpeg' write /camera/image_raw/compressed.
    `compress` zstd-compresses the MCAP chunks (as `ros2 bag record` does): a synthetic 640x192 frame takes
    0.62 instead of 1.11 MB for a third more CPU time writing (docs/bag-schema.md); every MCAP reader
    (rosbag2, Foxglove, the mcap library, rosbags) decompresses them.
    Predictions carry odometry of `base_frame` in `odom_frame` (REP 105), with the camera mount
    `T_base_camera` (default: KITTI's camera on its car, `geometry.frames`) on /tf_static; `base_frame` ""
    writes the camera's own odometry instead (odom -> camera frame, as bags before the base frame did).
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False, image_format: str = "raw",
                 odom_frame: str = ODOM_FRAME, compress: bool = True, base_frame: str = BASE_FRAME,
                 T_base_camera: np.ndarray | None = None):
        if image_format not in ("raw", "png", "jpeg"):
            raise ValueError(f"image_format must be 'raw', 'png' or 'jpeg', got {image_format!r}")
        self.path = Path(path)
        self.overwrite = overwrite
        self.image_format = image_format
        self.odom_frame = odom_frame
        self.compress = compress
        self.base_frame = str(base_frame)
        self.T_base_camera = (mount_transform(KITTI_MOUNT_XYZ, KITTI_MOUNT_RPY) if T_base_camera is None
                              else np.asarray(T_base_camera, dtype=np.float64))
        self._mount_written: tuple[str, str, bytes] | None = None
        self.store = get_typestore()
        self.build = MessageBuilder(RosbagsFactory(self.store))
        self._writer: Writer | None = None
        self._tmp: Path | None = None
        self._connections: dict[str, Any] = {}
        self._last_stamp: dict[str, int] = {}

    def _refuse_existing(self) -> None:
        if self.path.exists() and not self.overwrite:
            raise FileExistsError(
                f"{self.path} exists; pass overwrite=True (on the command line --overwrite) to replace it, "
                "or choose another path"
            )

    def __enter__(self) -> BagWriter:
        self._refuse_existing()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.partial-", dir=self.path.parent))
        name = self.path.stem if self.path.suffix == ".mcap" else self.path.name
        self._writer = Writer(self._tmp / name, version=9, storage_plugin=StoragePlugin.MCAP)
        if self.compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        writer, tmp = self._writer, self._tmp
        self._writer = None
        try:
            if exc_type is not None:
                return
            writer.close()
            self._refuse_existing()
            written = tmp / writer.path.name
            if self.path.suffix == ".mcap":
                written = written / f"{written.name}.mcap"
            trash = None
            if self.path.exists():
                trash = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.old-", dir=self.path.parent))
                os.replace(self.path, trash / "old")
            os.replace(written, self.path)
            if trash is not None:
                shutil.rmtree(trash)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def write(self, topic: str, msgtype: str, msg: Any, stamp_ns: int) -> None:
        """Write any message (a rosbags object of `msgtype`) on `topic` with log time `stamp_ns`."""
        if self._writer is None:
            raise RuntimeError("BagWriter is not open: use it as `with BagWriter(path) as bag:`")
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store)
        elif conn.msgtype != msgtype:
            raise ValueError(f"topic {topic} already carries {conn.msgtype}; cannot also write {msgtype} on it")
        self._writer.write(conn, int(stamp_ns), self.store.serialize_cdr(msg, msgtype))

    def _check_stamp(self, kind: str, stamp_ns: int) -> None:
        last = self._last_stamp.get(kind)
        if last is not None and stamp_ns <= last:
            raise ValueError(f"{kind} stamp {stamp_ns} ns is not after the previous one ({last} ns); "
                             "write frames in time order with distinct stamps")
        self._last_stamp[kind] = stamp_ns

    def _put(self, spec: TopicSpec, msg: Any, stamp_ns: int) -> None:
        self.write(spec.topic, spec.msgtype, msg, stamp_ns)

    def write_frame(self, frame: Frame) -> None:
        """Write every ground-truth topic `frame` has, all with one header (stamp, frame_id)."""
        image = np.asarray(frame.image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"Frame.image must be (H, W, 3) uint8 RGB, got shape {image.shape} dtype {image.dtype}")
        height, width = image.shape[:2]
        for name in ("depth", "instances"):
            value = getattr(frame, name)
            if value is not None and np.shape(value) != image.shape[:2]:
                raise ValueError(f"Frame.{name} has shape {np.shape(value)}; it must match the image {(height, width)}")
        stamp = int(frame.stamp_ns)
        self._check_stamp("frame", stamp)
        header = self.build.header(stamp, frame.frame_id)
        if self.image_format == "raw":
            self._put(gt_topic("image"), self.build.image(image, "rgb8", header), stamp)
        else:
            self._put(gt_topic("image", compressed=True), self.build.compressed_image(image, header, self.image_format),
                      stamp)
        self._put(gt_topic("camera_info"), self.build.camera_info(frame.K, width, height, header), stamp)
        if frame.instances is not None:
            self._put(gt_topic("instances"), self.build.image(frame.instances, "mono16", header), stamp)
        if frame.depth is not None:
            self._put(gt_topic("depth"), self.build.image(frame.depth, "32FC1", header), stamp)
        if frame.objects is not None:
            self._put(gt_topic("objects"), self.build.detection3d_array(frame.objects, header), stamp)
        if frame.T_odom_camera is not None:
            odom = self.build.odometry(frame.T_odom_camera, self.build.header(stamp, self.odom_frame), frame.frame_id)
            self._put(gt_topic("odom"), odom, stamp)

    def set_mount(self, T_base_camera: np.ndarray, base_frame: str | None = None) -> None:
        """Use another camera mount from the next prediction on (written to /tf_static again)."""
        self.T_base_camera = np.asarray(T_base_camera, dtype=np.float64)
        if base_frame is not None:
            self.base_frame = str(base_frame)

    def write_prediction(self, pred: Prediction, colormap: np.ndarray | None = None, *, markers: bool = True,
                         speeds: dict[int, float] | None = None) -> None:
        """Write the prediction topics of `pred`: depth, its CameraInfo, colormap, objects, markers and, when it
        has odometry, the base frame's odometry and /tf odom -> base frame (+ /tf_static base -> camera when
        the mount is new).

        `colormap` is an optional (h, w, 3) uint8 RGB rendering of the depth; `speeds` (track id -> m/s)
        goes into the marker labels.
        """
        depth = np.asarray(pred.depth)
        if depth.ndim != 2:
            raise ValueError(f"Prediction.depth must be (h, w), got shape {depth.shape}")
        stamp = int(pred.stamp_ns)
        self._check_stamp("prediction", stamp)
        header = self.build.header(stamp, pred.frame_id)
        self._put(prediction_topic("depth"), self.build.image(depth, "32FC1", header), stamp)
        self._put(prediction_topic("camera_info"),
                  self.build.camera_info(pred.K, depth.shape[1], depth.shape[0], header), stamp)
        if colormap is not None:
            self._put(prediction_topic("colormap"), self.build.image(colormap, "rgb8", header), stamp)
        self._put(prediction_topic("objects"), self.build.detection3d_array(pred.objects, header), stamp)
        if markers:
            self._put(prediction_topic("markers"), self.build.marker_array(pred.objects, header, speeds=speeds), stamp)
        if pred.T_odom_camera is not None:
            child, T = pred.frame_id, pred.T_odom_camera
            if self.base_frame and self.base_frame != pred.frame_id:
                key = (self.base_frame, pred.frame_id, self.T_base_camera.tobytes())
                if key != self._mount_written:
                    self._put(MOUNT_TOPIC, self.build.tf_message(self.T_base_camera, self.base_frame, pred.frame_id,
                                                                 stamp), stamp)
                    self._mount_written = key
                child, T = self.base_frame, base_odometry(pred.T_odom_camera, self.T_base_camera)
            odom_header = self.build.header(stamp, self.odom_frame)
            self._put(prediction_topic("odom"), self.build.odometry(T, odom_header, child), stamp)
            self._put(prediction_topic("tf"), self.build.tf_message(T, self.odom_frame, child, stamp), stamp)


# ----------------------------------------------------------------------------------------------- reading


def _bag_source(path: str | os.PathLike) -> Path:
    """The path rosbags should open: a bag folder, a bare .mcap, or the lone .mcap of a folder whose
    metadata.yaml is missing (a recording that was cut off)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist; pass a rosbag2 folder or an .mcap file")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        mcaps = sorted(path.glob("*.mcap"))
        if len(mcaps) != 1:
            raise BagSchemaError(f"{path} has no metadata.yaml and {len(mcaps)} .mcap files; "
                                 "pass a rosbag2 folder or one .mcap file")
        return mcaps[0]
    return path


def _corrupt(path: Path, err: BaseException) -> BagSchemaError:
    return BagSchemaError(f"{path}: the bag is truncated or corrupt ({type(err).__name__}: {err}); "
                          "re-record it or convert it again")


class _Bag:
    """An open bag: its connections and a stream of (connection, log time, decoded message)."""

    def __init__(self, path: str | os.PathLike):
        self.path = _bag_source(path)
        try:
            self.reader = AnyReader([self.path], default_typestore=get_typestore())
            self.reader.open()
        except Exception as err:  # rosbags raises several error types for damaged files
            raise _corrupt(self.path, err) from err
        self.topics = {c.topic: c.msgtype for c in self.reader.connections}

    def close(self) -> None:
        self.reader.close()

    def messages(self, topics: Sequence[str], stats: Callable[[str, int], None] | None = None
                 ) -> Iterator[tuple[str, int, Any]]:
        """Decoded messages of `topics` in log-time order; `stats(topic, log_ns)` sees every message of the bag."""
        want = set(topics)
        connections = [c for c in self.reader.connections if stats is not None or c.topic in want]
        stream = self.reader.messages(connections=connections)
        while True:
            try:
                conn, log_ns, raw = next(stream)
                if stats is not None:
                    stats(conn.topic, log_ns)
                msg = self.reader.deserialize(raw, conn.msgtype) if conn.topic in want else None
            except StopIteration:
                return
            except Exception as err:
                raise _corrupt(self.path, err) from err
            if msg is not None:
                yield conn.topic, log_ns, msg


def _select_topics(bag: _Bag, specs: Sequence[TopicSpec], required: Sequence[str],
                   report: Callable[[BagSchemaError], None]) -> dict[str, TopicSpec]:
    """The schema topics present in `bag` (one per part; raw image preferred), checking types and presence."""
    chosen: dict[str, TopicSpec] = {}
    for spec in specs:
        if spec.topic not in bag.topics or spec.part in chosen:
            continue
        if bag.topics[spec.topic] != spec.msgtype:
            report(BagSchemaError(f"has type {bag.topics[spec.topic]}, the schema requires {spec.msgtype}", spec.topic))
            continue
        chosen[spec.part] = spec
    for part in required:
        if part not in chosen:
            names = " or ".join(f"{s.topic} ({s.msgtype})" for s in specs if s.part == part)
            report(BagSchemaError(f"missing topic {names}; the bag has {sorted(bag.topics) or 'no topics'}",
                                  next(s.topic for s in specs if s.part == part)))
    return {spec.topic: spec for spec in chosen.values()}


def _frame_groups(messages: Iterator[tuple[str, int, Any]], chosen: dict[str, TopicSpec], anchors: tuple[str, str],
                  report: Callable[[BagSchemaError], None]) -> Iterator[tuple[int, dict[str, tuple[TopicSpec, Any]]]]:
    """Stream (stamp, {part: (spec, message)}) groups, one per header stamp, in log-time order.

    A message that violates the schema is reported and kept as (spec, None), so its partners still pair
    and consumers skip the group. A group is complete when every chosen topic has delivered; incomplete
    groups are released once the log time has moved `PAIRING_WINDOW_NS` past them, so memory stays bounded.
    Both `anchors` (the image and its CameraInfo) must be in every group: a lone one is reported with the
    stamps nearby.
    """
    pending: dict[int, tuple[int, dict[str, tuple[TopicSpec, Any]]]] = {}
    parts = {spec.part for spec in chosen.values()}

    def release(stamp: int) -> tuple[int, dict]:
        _, group = pending.pop(stamp)
        missing = [a for a in anchors if a in parts and a not in group]
        if missing:
            have = next(iter(group.values()))[0]
            lone = sorted(s for s, (_, g) in pending.items() if missing[0] in g)[:5]
            want = next(s.topic for s in chosen.values() if s.part == missing[0])
            report(BagSchemaError(
                f"no {missing[0]} message has header stamp {stamp} ns, the stamp of {have.topic} "
                f"(nearby {missing[0]} stamps: {lone or 'none'}); the schema requires identical stamps", want))
        return stamp, group

    for topic, log_ns, msg in messages:
        spec = chosen[topic]
        headers = message_headers(msg)
        stamp = stamp_to_ns(headers[0][0].stamp) if headers else log_ns
        problem = message_problem(spec, msg)
        if problem:
            report(BagSchemaError(f"stamp {stamp} ns: {problem}", topic))
        _, group = pending.setdefault(stamp, (log_ns, {}))
        if spec.part in group:
            report(BagSchemaError(f"two messages with header stamp {stamp} ns", topic))
        group[spec.part] = (spec, None if problem else msg)
        for key in list(pending):
            first, g = pending[key]
            if len(g) == len(parts) or log_ns - first > PAIRING_WINDOW_NS:
                yield release(key)
            else:
                break
    for key in list(pending):
        yield release(key)


def _raise(err: BagSchemaError) -> None:
    raise err


def _convert(spec: TopicSpec, stamp: int, fn: Callable[[Any], Any], msg: Any) -> Any:
    try:
        return fn(msg)
    except ValueError as err:
        raise BagSchemaError(f"stamp {stamp} ns: {err}", spec.topic) from err


def _decode(group: dict[str, tuple[TopicSpec, Any]], part: str, stamp: int, fn: Callable[[Any], Any]) -> Any:
    """`fn` of the group's `part` message (None when the frame has none), errors naming the topic."""
    if part not in group:
        return None
    spec, msg = group[part]
    return _convert(spec, stamp, fn, msg)


def _odometry_pose(msg: Any) -> np.ndarray:
    return pose_to_matrix(msg.pose.pose)


def _read_image(spec: TopicSpec, stamp: int, msg: Any) -> np.ndarray:
    image = _convert(spec, stamp, compressed_to_array if spec.msgtype == COMPRESSED_IMAGE else image_to_array, msg)
    if image.ndim != 3:
        raise BagSchemaError(f"stamp {stamp} ns: a grey image; the schema requires colour (rgb8/bgr8)", spec.topic)
    return image


def read_frames(path: str | os.PathLike, *, require: Sequence[str] = ("image", "camera_info")) -> Iterator[Frame]:
    """Stream the ground-truth `Frame`s of a bag; fields whose topic the bag lacks are None.

    `require` lists parts (image, camera_info, depth, instances, objects, odom) that must exist for
    every frame. Raises `BagSchemaError` at the first violation of the schema.
    """
    if not {"image", "camera_info"} <= set(require):
        raise ValueError(f"require must include 'image' and 'camera_info' (a Frame needs both), got {tuple(require)}")
    bag = _Bag(path)
    try:
        chosen = _select_topics(bag, GT_TOPICS, require, _raise)
        for stamp, group in _frame_groups(bag.messages(list(chosen)), chosen, ("image", "camera_info"), _raise):
            missing = [p for p in require if p not in group]
            if missing:
                spec = next(s for s in chosen.values() if s.part == missing[0])
                raise BagSchemaError(f"no message with header stamp {stamp} ns, which the image has", spec.topic)
            image_spec, image_msg = group["image"]
            image = _read_image(image_spec, stamp, image_msg)
            frame_id = str(image_msg.header.frame_id)
            check_frame_group(stamp, group, frame_id, (image.shape[1], image.shape[0]), _raise)
            yield Frame(
                stamp_ns=stamp,
                frame_id=frame_id,
                image=image,
                K=_decode(group, "camera_info", stamp, camera_info_to_K),
                depth=_decode(group, "depth", stamp, image_to_array),
                instances=_decode(group, "instances", stamp, image_to_array),
                objects=_decode(group, "objects", stamp, objects_from_detection3d_array),
                T_odom_camera=_decode(group, "odom", stamp, _odometry_pose),
            )
    finally:
        bag.close()


def _read_mounts(bag: _Bag) -> dict[str, tuple[str, np.ndarray]]:
    """camera frame -> (base frame, T_base_camera) from the bag's /tf_static (newest wins)."""
    mounts: dict[str, tuple[str, np.ndarray]] = {}
    if bag.topics.get(MOUNT_TOPIC.topic) != MOUNT_TOPIC.msgtype:
        return mounts
    for _, _, msg in bag.messages([MOUNT_TOPIC.topic]):
        for t in msg.transforms:
            mounts[str(t.child_frame_id)] = (str(t.header.frame_id), pose_to_matrix(t.transform))
    return mounts


def _prediction_odometry(msg: Any, frame_id: str, mounts: dict[str, tuple[str, np.ndarray]], stamp: int) -> np.ndarray:
    """T_odom_camera (odom = the camera at the first frame) of a recorded Odometry of the camera or the base."""
    pose = _odometry_pose(msg)
    child = str(msg.child_frame_id)
    if child == frame_id:
        return pose
    mount = mounts.get(frame_id)
    if mount is None or mount[0] != child:
        raise BagSchemaError(f"stamp {stamp} ns: child_frame_id {child!r} is neither the camera frame {frame_id!r} "
                             f"nor the parent of a {MOUNT_TOPIC.topic} transform to it", prediction_topic("odom").topic)
    return camera_odometry(pose, mount[1])


def read_predictions(path: str | os.PathLike) -> Iterator[Prediction]:
    """Stream the `Prediction`s of a bag written by `BagWriter.write_prediction` or a node recording.

    Odometry of a base frame is turned back into the camera's (`geometry.frames.camera_odometry`) with the
    mount the bag holds on /tf_static, so `T_odom_camera` means the same in every bag, old or new.
    """
    bag = _Bag(path)
    try:
        mounts = _read_mounts(bag)
        specs = [s for s in PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS
                 if s.part in ("depth", "camera_info", "objects", "odom")]
        chosen = _select_topics(bag, specs, ("depth", "camera_info"), _raise)
        for stamp, group in _frame_groups(bag.messages(list(chosen)), chosen, ("depth", "camera_info"), _raise):
            depth_spec, depth_msg = group["depth"]
            depth = _convert(depth_spec, stamp, image_to_array, depth_msg)
            frame_id = str(depth_msg.header.frame_id)
            bases = frozenset(m[0] for c, m in mounts.items() if c == frame_id)
            check_frame_group(stamp, group, frame_id, (depth.shape[1], depth.shape[0]), _raise, bases)
            yield Prediction(
                stamp_ns=stamp,
                frame_id=frame_id,
                depth=depth,
                K=_decode(group, "camera_info", stamp, camera_info_to_K),
                objects=_decode(group, "objects", stamp, objects_from_detection3d_array) or [],
                T_odom_camera=_decode(group, "odom", stamp,
                                      lambda m, f=frame_id, t=stamp: _prediction_odometry(m, f, mounts, t)),
            )
    finally:
        bag.close()


# -------------------------------------------------------------------------------------------- inspection

MAX_VIOLATIONS = 20
SCHEMA_TOPICS = frozenset(s.topic for s in GT_TOPICS + PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS
                           + (MOUNT_TOPIC,))


@dataclass
class TopicReport:
    """One topic of a bag: type, message count, mean rate over its span (None for < 2 messages)."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float | None
    in_schema: bool


@dataclass
class BagReport:
    """What `objdepth bag info` shows: contents of a bag and every way it violates the schema."""

    path: Path
    topics: list[TopicReport] = field(default_factory=list)
    duration_s: float = 0.0
    frames: int = 0  # paired image + CameraInfo (ground truth)
    predictions: int = 0  # paired depth + CameraInfo (outputs)
    resolution: tuple[int, int] | None = None  # (width, height) of the images
    K: np.ndarray | None = None  # intrinsics of the first frame
    objects_per_frame: tuple[int, float, int] | None = None  # min, mean, max over frames with /gt/objects
    violations: list[str] = field(default_factory=list)
    more_violations: int = 0  # violations beyond the first MAX_VIOLATIONS

    @property
    def ok(self) -> bool:
        return not self.violations


def _scan(bag: _Bag, report: BagReport, specs: Sequence[TopicSpec], anchors: tuple[str, str],
          violation: Callable[[BagSchemaError], None], stats: Callable[[str, int], None] | None,
          mounts: dict[str, tuple[str, np.ndarray]] | None = None) -> list[int]:
    """Check every frame group of one schema (ground truth or predictions); returns objects per frame."""
    mounts = mounts or {}
    chosen = _select_topics(bag, specs, anchors, violation)
    object_counts: list[int] = []
    for stamp, group in _frame_groups(bag.messages(list(chosen), stats), chosen, anchors, violation):
        if not all(a in group for a in anchors) or any(m is None for _, m in group.values()):
            continue  # already reported
        spec, anchor = group[anchors[0]]
        try:
            size = (compressed_to_array(anchor).shape[1::-1] if spec.msgtype == COMPRESSED_IMAGE
                    else (int(anchor.width), int(anchor.height)))
            K = _decode(group, "camera_info", stamp, camera_info_to_K)
            objects = _decode(group, "objects", stamp, objects_from_detection3d_array)
        except BagSchemaError as err:
            violation(err)
            continue
        except ValueError as err:
            violation(BagSchemaError(f"stamp {stamp} ns: {err}", spec.topic))
            continue
        frame_id = str(anchor.header.frame_id)
        bases = frozenset(m[0] for c, m in mounts.items() if c == frame_id)
        check_frame_group(stamp, group, frame_id, size, violation, bases)
        if anchors[0] == "depth":
            report.predictions += 1
            continue
        report.frames += 1
        if report.resolution is None:
            report.resolution, report.K = size, K
        if objects is not None:
            object_counts.append(len(objects))
    return object_counts


def inspect_bag(path: str | os.PathLike) -> BagReport:
    """Scan a whole bag (streaming) and report its contents and schema violations; never raises on them.

    A bag is checked as ground truth when it has an image topic or no prediction depth topic, and as a
    recording of predictions when it has /objdepth/depth/image (or the older /objdepth/depth; both when it
    has both).
    """
    report = BagReport(path=Path(path))

    def violation(err: BagSchemaError) -> None:
        if len(report.violations) < MAX_VIOLATIONS:
            report.violations.append(str(err))
        else:
            report.more_violations += 1

    try:
        bag = _Bag(path)
    except BagSchemaError as err:
        violation(err)
        return report
    times: dict[str, list[int]] = {}

    def stats(topic: str, log_ns: int) -> None:
        span = times.setdefault(topic, [log_ns, log_ns, 0])
        span[0], span[1], span[2] = min(span[0], log_ns), max(span[1], log_ns), span[2] + 1

    has_pred = any(s.topic in bag.topics for s in PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS if s.part == "depth")
    has_gt = any(s.topic in bag.topics for s in GT_TOPICS if s.part == "image") or not has_pred
    try:
        if has_gt:
            counts = _scan(bag, report, GT_TOPICS, ("image", "camera_info"), violation, stats)
            if counts:
                report.objects_per_frame = (min(counts), float(np.mean(counts)), max(counts))
        if has_pred:
            _scan(bag, report, PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS, ("depth", "camera_info"), violation,
                  None if has_gt else stats, _read_mounts(bag))
    except BagSchemaError as err:  # truncated or corrupt part way: report what was read
        violation(err)
    finally:
        bag.close()
    for topic, msgtype in sorted(bag.topics.items()):
        first, last, count = times.get(topic, (0, 0, 0))
        rate = (count - 1) / ((last - first) / 1e9) if count > 1 and last > first else None
        report.topics.append(TopicReport(topic, msgtype, count, rate, topic in SCHEMA_TOPICS))
    if times:
        report.duration_s = (max(t[1] for t in times.values()) - min(t[0] for t in times.values())) / 1e9
    return report
