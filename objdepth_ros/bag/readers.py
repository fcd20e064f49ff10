"""Reading bags of the project's schema (bag.schema) back: bag folders or bare .mcap files.

`read_frames` / `read_predictions` stream a bag, pairing each frame's messages by header stamp, and
validate it on the way: problems raise `BagSchemaError`, which names the topic and says what is wrong.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader

from ..geometry.frames import camera_odometry
from ..msgs.convert import (
    camera_info_to_K,
    compressed_to_array,
    image_to_array,
    objects_from_detection3d_array,
    pose_to_matrix,
    stamp_to_ns,
)
from ..msgs.typestore import get_typestore
from ..records import Frame, Prediction
from .schema import (
    COMPRESSED_IMAGE,
    GT_TOPICS,
    LEGACY_PREDICTION_TOPICS,
    MOUNT_TOPIC,
    PREDICTION_TOPICS,
    BagSchemaError,
    TopicSpec,
    check_frame_group,
    message_headers,
    message_problem,
    prediction_topic,
)

PAIRING_WINDOW_NS = 1_000_000_000  # messages of one frame further apart than this in log time cannot pair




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


class OpenBag:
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


def select_topics(bag: OpenBag, specs: Sequence[TopicSpec], required: Sequence[str],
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


def frame_groups(messages: Iterator[tuple[str, int, Any]], chosen: dict[str, TopicSpec], anchors: tuple[str, str],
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


def decode_part(group: dict[str, tuple[TopicSpec, Any]], part: str, stamp: int, fn: Callable[[Any], Any]) -> Any:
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
    bag = OpenBag(path)
    try:
        chosen = select_topics(bag, GT_TOPICS, require, _raise)
        for stamp, group in frame_groups(bag.messages(list(chosen)), chosen, ("image", "camera_info"), _raise):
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
                K=decode_part(group, "camera_info", stamp, camera_info_to_K),
                depth=decode_part(group, "depth", stamp, image_to_array),
                instances=decode_part(group, "instances", stamp, image_to_array),
                objects=decode_part(group, "objects", stamp, objects_from_detection3d_array),
                T_odom_camera=decode_part(group, "odom", stamp, _odometry_pose),
            )
    finally:
        bag.close()


def read_mounts(bag: OpenBag) -> dict[str, tuple[str, np.ndarray]]:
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
    bag = OpenBag(path)
    try:
        mounts = read_mounts(bag)
        specs = [s for s in PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS
                 if s.part in ("depth", "camera_info", "objects", "odom")]
        chosen = select_topics(bag, specs, ("depth", "camera_info"), _raise)
        for stamp, group in frame_groups(bag.messages(list(chosen)), chosen, ("depth", "camera_info"), _raise):
            depth_spec, depth_msg = group["depth"]
            depth = _convert(depth_spec, stamp, image_to_array, depth_msg)
            frame_id = str(depth_msg.header.frame_id)
            bases = frozenset(m[0] for c, m in mounts.items() if c == frame_id)
            check_frame_group(stamp, group, frame_id, (depth.shape[1], depth.shape[0]), _raise, bases)
            yield Prediction(
                stamp_ns=stamp,
                frame_id=frame_id,
                depth=depth,
                K=decode_part(group, "camera_info", stamp, camera_info_to_K),
                objects=decode_part(group, "objects", stamp, objects_from_detection3d_array) or [],
                T_odom_camera=decode_part(group, "odom", stamp,
                                      lambda m, f=frame_id, t=stamp: _prediction_odometry(m, f, mounts, t)),
            )
    finally:
        bag.close()
