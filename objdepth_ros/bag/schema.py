"""The bag schema (docs/architecture.md, "Bag schema") as data: which topics a bag holds, their types and
encodings.

Ground-truth topics (what `Frame` carries; synthetic drives and converted KITTI):

    /camera/image_raw             sensor_msgs/msg/Image rgb8|bgr8  (or /camera/image_raw/compressed, png|jpeg)
    /camera/camera_info           sensor_msgs/msg/CameraInfo, same stamp; k and p of the rectified image
    /camera/instances             sensor_msgs/msg/Image mono16, track id per pixel, 0 = background
    /gt/depth                     sensor_msgs/msg/Image 32FC1 metres, NaN unknown
    /gt/objects                   vision_msgs/msg/Detection3DArray (encoding below)
    /gt/odom                      nav_msgs/msg/Odometry, T_odom_camera

Prediction topics (what `Prediction` carries; `objdepth infer` and node recordings; the live node's names
in the root namespace, so a recording and the live topics are named alike):

    /objdepth/depth/image         sensor_msgs/msg/Image 32FC1 metres at the network resolution
    /objdepth/depth/camera_info   sensor_msgs/msg/CameraInfo scaled to the depth resolution (sibling of the
                                  image, as image_transport and depth_image_proc expect)
    /objdepth/depth_colormap      sensor_msgs/msg/Image rgb8 (optional)
    /objdepth/objects             vision_msgs/msg/Detection3DArray
    /objdepth/objects/markers     visualization_msgs/msg/MarkerArray (optional, for RViz/Foxglove)
    /objdepth/odom                nav_msgs/msg/Odometry: base frame in odom (REP 105, REP 103 axes)
    /tf                           tf2_msgs/msg/TFMessage odom -> base frame, per frame
    /tf_static                    tf2_msgs/msg/TFMessage base frame -> camera frame (the mount), once

Bags written before the rename name two of them `/objdepth/depth` and `/objdepth/depth/colormap`, and
their odometry and /tf go straight to the camera frame (no /tf_static); the readers take both
(`LEGACY_PREDICTION_TOPICS`).

Headers: every message of one frame has the same stamp, and every message about the camera image has the
camera's frame_id. Odometry and /tf are the exception REP 105 requires: header.frame_id is the fixed
frame `odom` (pose expressed there), child_frame_id the base frame, which /tf_static joins to the camera
frame (or, in older bags, the camera frame itself).

Detection3D encoding (one per object, all in the camera optical frame):

    id                                   str(track_id)
    results[0].hypothesis.class_id       KITTI class name (Car, Van, Truck, Pedestrian, Cyclist, ...)
    results[0].hypothesis.score          score (1 for ground truth)
    bbox.center                          pose of the box's geometric centre; orientation = quaternion of
                                         R_y(rotation_y) = (0, sin(ry/2), 0, cos(ry/2))
    bbox.size                            (l, h, w) along the object's x, y, z
    results[0].pose.pose                 the same pose as bbox.center
    results[0].pose.covariance[0..3]     2D box left, top, right, bottom (pixels)
    results[0].pose.covariance[4]        truncation (0..1)
    results[0].pose.covariance[5]        occlusion level (KITTI 0..3)
    results[0].pose.covariance[6]        moving flag: 1 moving, 0 static, -1 unknown
    results[0].pose.covariance[7..35]    0
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the schema. `part` names the Frame/Prediction field it fills."""

    topic: str
    msgtype: str
    part: str
    required: bool
    encodings: tuple[str, ...] = ()  # allowed Image encodings / CompressedImage formats; () = any
    description: str = ""


GT_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("/camera/image_raw", IMAGE, "image", True, ("rgb8", "bgr8"), "rectified colour image"),
    TopicSpec("/camera/image_raw/compressed", COMPRESSED_IMAGE, "image", True, ("png", "jpeg"),
              "rectified colour image, compressed (instead of /camera/image_raw)"),
    TopicSpec("/camera/camera_info", CAMERA_INFO, "camera_info", True, (), "k, p of the rectified image"),
    TopicSpec("/camera/instances", IMAGE, "instances", False, ("mono16",), "track id per pixel, 0 background"),
    TopicSpec("/gt/depth", IMAGE, "depth", False, ("32FC1",), "metric z depth, NaN unknown"),
    TopicSpec("/gt/objects", DETECTION3D_ARRAY, "objects", False, (), "3D boxes, camera frame"),
    TopicSpec("/gt/odom", ODOMETRY, "odom", False, (), "T_odom_camera"),
)

PREDICTION_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("/objdepth/depth/image", IMAGE, "depth", True, ("32FC1",), "predicted metric depth"),
    TopicSpec("/objdepth/depth/camera_info", CAMERA_INFO, "camera_info", True, (), "K at the depth resolution"),
    TopicSpec("/objdepth/depth_colormap", IMAGE, "colormap", False, ("rgb8",), "colourised depth"),
    TopicSpec("/objdepth/objects", DETECTION3D_ARRAY, "objects", False, (), "detected 3D boxes"),
    TopicSpec("/objdepth/objects/markers", MARKER_ARRAY, "markers", False, (), "cuboid markers"),
    TopicSpec("/objdepth/odom", ODOMETRY, "odom", False, (), "scale-corrected ego-motion of the base frame"),
    TopicSpec("/tf", TF_MESSAGE, "tf", False, (), "odom -> base frame"),
)

# Read (never written): the names of bags recorded before the image_transport-style rename.
LEGACY_PREDICTION_TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("/objdepth/depth", IMAGE, "depth", True, ("32FC1",), "predicted metric depth (old name)"),
    TopicSpec("/objdepth/depth/colormap", IMAGE, "colormap", False, ("rgb8",), "colourised depth (old name)"),
)

# Not per frame: the camera mount (base frame -> camera frame), written once (again when it changes).
MOUNT_TOPIC = TopicSpec("/tf_static", TF_MESSAGE, "mount", False, (), "base frame -> camera frame")

TOPICS_BY_NAME: dict[str, TopicSpec] = {
    spec.topic: spec for spec in GT_TOPICS + PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS + (MOUNT_TOPIC,)}


def gt_topic(part: str, compressed: bool = False) -> TopicSpec:
    """The ground-truth TopicSpec that fills `part` ('image' has a raw and a compressed variant)."""
    for spec in GT_TOPICS:
        if spec.part == part and (part != "image" or (spec.msgtype == COMPRESSED_IMAGE) == compressed):
            return spec
    raise KeyError(f"no ground-truth topic for {part!r}; parts: {sorted({s.part for s in GT_TOPICS})}")


def prediction_topic(part: str) -> TopicSpec:
    """The prediction TopicSpec that fills `part`."""
    for spec in PREDICTION_TOPICS:
        if spec.part == part:
            return spec
    raise KeyError(f"no prediction topic for {part!r}; parts: {[s.part for s in PREDICTION_TOPICS]}")


# ---------------------------------------------------------------------------------------------- validation
# Checks shared by the bag readers and `inspect_bag`; each problem goes to a `report` callback, which
# raises (readers) or collects (inspection).


class BagSchemaError(ValueError):
    """A bag does not follow the schema; `topic` is the offending topic (None for the whole bag)."""

    def __init__(self, message: str, topic: str | None = None):
        super().__init__(f"{topic}: {message}" if topic else message)
        self.topic = topic


def message_problem(spec: TopicSpec, msg: Any) -> str | None:
    """What is wrong with one message of `spec` beyond its type, or None (cheap: no pixel decoding)."""
    if spec.msgtype == IMAGE:
        if spec.encodings and msg.encoding not in spec.encodings:
            return f"encoding {msg.encoding!r}, the schema allows {', '.join(spec.encodings)}"
        if len(msg.data) != int(msg.height) * int(msg.step):
            return f"Image.data has {len(msg.data)} bytes, height * step = {int(msg.height) * int(msg.step)}"
    if spec.msgtype == COMPRESSED_IMAGE and not any(f in str(msg.format).lower() for f in ("png", "jpeg", "jpg")):
        return f"format {msg.format!r}, the schema allows png or jpeg"
    return None


def message_headers(msg: Any) -> list[tuple[Any, str | None]]:
    """(header, child_frame_id or None) of a message, of each marker / transform for the header-less arrays.

    Odometry and transforms live in `odom`, so their camera frame is the child frame (REP 105).
    """
    if hasattr(msg, "markers"):
        return [(m.header, None) for m in msg.markers]
    if hasattr(msg, "transforms"):
        return [(t.header, t.child_frame_id) for t in msg.transforms]
    return [(msg.header, getattr(msg, "child_frame_id", None))]


def check_frame_group(stamp: int, group: dict[str, tuple[TopicSpec, Any]], frame_id: str, size: tuple[int, int],
                      report: Callable[[BagSchemaError], None], child_frames: frozenset[str] = frozenset()) -> None:
    """Same frame_id on every message of the frame; camera_info/depth/instances at the image's size.

    Odometry and transforms may also name one of `child_frames` (the base frames that /tf_static joins to
    the camera frame) as their child.
    """
    for part, (spec, msg) in group.items():
        for header, child in message_headers(msg):
            fid, name = (child, "child_frame_id") if child is not None else (header.frame_id, "header.frame_id")
            if fid != frame_id and not (child is not None and fid in child_frames):
                report(BagSchemaError(f"stamp {stamp} ns: {name} {fid!r} differs from the image's {frame_id!r}"
                                      + (f" and from the base frame(s) {sorted(child_frames)}" if child_frames else ""),
                                      spec.topic))
                break
        if part in ("camera_info", "depth", "instances") and (int(msg.width), int(msg.height)) != size:
            report(BagSchemaError(f"stamp {stamp} ns: size {int(msg.width)}x{int(msg.height)} differs from the "
                                  f"image's {size[0]}x{size[1]}", spec.topic))
