"""One set of message builders for every topic this project writes, for bags (rosbags) and live (rclpy).

The builders only know message type names and field names. A `MessageFactory` turns those into objects of
one ROS binding: `RosbagsFactory` makes rosbags dataclasses (every field is mandatory there, so it fills
the ones a builder leaves out with their ROS defaults, and primitive arrays are NumPy arrays);
`ClassLookupFactory` wraps a binding whose message constructors already default every field, such as
rclpy (give it a `msgtype -> class` lookup; primitive arrays become array.array / lists). The difference between
the bindings stays in the factory, so bag files and live topics carry identical content.
"""

from __future__ import annotations

import array
import copy
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from rosbags.typesys.base import Nodetype

from ..class_colours import class_colour_unit
from ..records import ObjectBox
from .convert import (
    array_to_compressed_fields,
    array_to_image_fields,
    camera_info_fields,
    encode_object_extras,
    matrix_to_translation_quaternion,
    scale_camera_info,
    split_stamp,
    y_rotation_quaternion,
)
from .typestore import get_typestore

# visualization_msgs/Marker and sensor_msgs/PointField constants (fixed by the message definitions).
MARKER_LINE_LIST = 5
MARKER_TEXT_VIEW_FACING = 9
MARKER_ADD = 0
MARKER_DELETEALL = 3
POINTFIELD_FLOAT32 = 7



class MessageFactory(Protocol):
    """Makes messages of one ROS binding from a type name and field values."""

    def __call__(self, msgtype: str, **fields: Any) -> Any:
        """A `msgtype` message ('sensor_msgs/msg/Image') with `fields` set and the rest at ROS defaults."""
        ...

    def uint8_array(self, data: np.ndarray) -> Any:
        """A uint8[] field value (image/cloud bytes) from a flat uint8 array."""
        ...

    def float64_array(self, values: np.ndarray) -> Any:
        """A float64[N] / float64[] field value from a flat float array."""
        ...


class ClassLookupFactory:
    """Factory for bindings whose message constructors default every field (rclpy).

    `lookup('sensor_msgs/msg/Image')` returns the message class; for rclpy that is
    `getattr(importlib.import_module('sensor_msgs.msg'), 'Image')`.
    """

    def __init__(self, lookup: Callable[[str], type]):
        self.lookup = lookup

    def __call__(self, msgtype: str, **fields: Any) -> Any:
        return self.lookup(msgtype)(**fields)

    def uint8_array(self, data: np.ndarray) -> Any:
        # array.array, not bytes: rclpy's setters check a bytes value element by element (slow for images)
        out = array.array("B")
        out.frombytes(np.ascontiguousarray(data, dtype=np.uint8).tobytes())
        return out

    def float64_array(self, values: np.ndarray) -> Any:
        return [float(v) for v in np.asarray(values, dtype=np.float64).reshape(-1)]


_NUMPY_TYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}


class RosbagsFactory:
    """Factory for rosbags message dataclasses from a type store (default: `msgs.typestore.get_typestore()`)."""

    def __init__(self, typestore=None):
        self.store = typestore if typestore is not None else get_typestore()

    def __call__(self, msgtype: str, **fields: Any) -> Any:
        if msgtype not in self.store.types:
            raise KeyError(f"message type {msgtype!r} is not in the type store; register its .msg definition")
        for name, desc in self.store.fielddefs[msgtype][1]:
            if name not in fields:
                fields[name] = self._default(desc)
        return self.store.types[msgtype](**fields)

    def _default(self, desc: tuple) -> Any:
        """ROS default of one rosbags field description (zero, empty string, default message, zero array)."""
        kind, rest = desc
        if kind == Nodetype.BASE:
            name = rest[0]
            if name == "string":
                return ""
            if name == "bool":
                return False
            return 0.0 if name.startswith("float") else 0
        if kind == Nodetype.NAME:
            return self(rest)
        sub, count = rest
        length = count if kind == Nodetype.ARRAY else 0
        if sub[0] == Nodetype.BASE and sub[1][0] != "string":
            return np.zeros(length, dtype=_NUMPY_TYPES[sub[1][0]])
        return [self._default(sub) for _ in range(length)]

    def uint8_array(self, data: np.ndarray) -> Any:
        return np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)

    def float64_array(self, values: np.ndarray) -> Any:
        return np.asarray(values, dtype=np.float64).reshape(-1).copy()


def _variant(template: Any, **fields: Any) -> Any:
    """A shallow copy of message `template` with `fields` replaced (any binding: rclpy or rosbags)."""
    msg = copy.copy(template)
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


class MessageBuilder:
    """Builds every message the project publishes or records, through one `MessageFactory`."""

    def __init__(self, factory: MessageFactory | None = None):
        self.make = factory if factory is not None else RosbagsFactory()

    # ------------------------------------------------------------------------------------ basics

    def header(self, stamp_ns: int, frame_id: str) -> Any:
        """std_msgs/Header with an integer-nanosecond stamp."""
        sec, nanosec = split_stamp(stamp_ns)
        stamp = self.make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)
        return self.make("std_msgs/msg/Header", stamp=stamp, frame_id=str(frame_id))

    def point(self, xyz: Sequence[float]) -> Any:
        return self.make("geometry_msgs/msg/Point", x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))

    def _quaternion(self, q: Sequence[float]) -> Any:
        return self.make("geometry_msgs/msg/Quaternion", x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def _vector3(self, v: Sequence[float]) -> Any:
        return self.make("geometry_msgs/msg/Vector3", x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def pose(self, T: np.ndarray) -> Any:
        """geometry_msgs/Pose of a rigid 4x4 transform."""
        t, q = matrix_to_translation_quaternion(T)
        return self.make("geometry_msgs/msg/Pose", position=self.point(t), orientation=self._quaternion(q))

    def _object_pose(self, obj: ObjectBox) -> Any:
        return self.make(
            "geometry_msgs/msg/Pose",
            position=self.point(obj.center),
            orientation=self._quaternion(y_rotation_quaternion(obj.rotation_y)),
        )

    # ------------------------------------------------------------------------------------ camera

    def image(self, arr: np.ndarray, encoding: str, header: Any, *, step: int | None = None,
              is_bigendian: bool = False) -> Any:
        """sensor_msgs/Image of `arr` (RGB for rgb8/bgr8; metres for 32FC1; see convert.array_to_image_fields)."""
        fields = array_to_image_fields(arr, encoding, step=step, is_bigendian=is_bigendian)
        fields["data"] = self.make.uint8_array(fields["data"])
        return self.make("sensor_msgs/msg/Image", header=header, **fields)

    def compressed_image(self, arr: np.ndarray, header: Any, fmt: str = "png", *, jpeg_quality: int = 95) -> Any:
        """sensor_msgs/CompressedImage (png lossless, jpeg lossy) of an RGB or mono array."""
        fields = array_to_compressed_fields(arr, fmt, jpeg_quality=jpeg_quality)
        return self.make("sensor_msgs/msg/CompressedImage", header=header, format=fields["format"],
                         data=self.make.uint8_array(fields["data"]))

    def _camera_info(self, fields: dict, header: Any) -> Any:
        for name in ("d", "k", "r", "p"):
            fields[name] = self.make.float64_array(fields[name])
        return self.make("sensor_msgs/msg/CameraInfo", header=header, **fields)

    def camera_info(self, K: np.ndarray, width: int, height: int, header: Any, *, P: np.ndarray | None = None) -> Any:
        """sensor_msgs/CameraInfo of a rectified image: k = K, p = [K | 0] (or P), r = I, plumb_bob zeros."""
        return self._camera_info(camera_info_fields(K, width, height, P=P), header)

    def scaled_camera_info(self, msg: Any, width: int, height: int, header: Any | None = None) -> Any:
        """`msg` (any binding) for the image resized to (width, height): k, p scaled; header kept unless given."""
        return self._camera_info(scale_camera_info(msg, width, height), msg.header if header is None else header)

    # ----------------------------------------------------------------------------------- objects

    def detection3d(self, obj: ObjectBox, header: Any) -> Any:
        """vision_msgs/Detection3D in the project's encoding (bag.schema docstring)."""
        hypothesis = self.make("vision_msgs/msg/ObjectHypothesis", class_id=str(obj.class_name), score=float(obj.score))
        pose_cov = self.make("geometry_msgs/msg/PoseWithCovariance", pose=self._object_pose(obj),
                             covariance=self.make.float64_array(encode_object_extras(obj)))
        result = self.make("vision_msgs/msg/ObjectHypothesisWithPose", hypothesis=hypothesis, pose=pose_cov)
        bbox = self.make("vision_msgs/msg/BoundingBox3D", center=self._object_pose(obj),
                         size=self._vector3(obj.size))
        return self.make("vision_msgs/msg/Detection3D", header=header, results=[result], bbox=bbox,
                         id=str(int(obj.track_id)))

    def detection3d_array(self, objects: Sequence[ObjectBox], header: Any) -> Any:
        """vision_msgs/Detection3DArray of `objects`, every detection with the array's header."""
        return self.make("vision_msgs/msg/Detection3DArray", header=header,
                         detections=[self.detection3d(obj, header) for obj in objects])

    def marker_array(
        self,
        objects: Sequence[ObjectBox],
        header: Any,
        *,
        speeds: Mapping[int, float] | None = None,
        line_width: float = 0.05,
        text_height: float = 0.5,
        ns: str = "objdepth",
    ) -> Any:
        """visualization_msgs/MarkerArray: DELETEALL (clears stale boxes), then per class one 12-edge LINE_LIST
        of all its cuboids (24 points at each box's corners, in the class's colour; ns "<ns>/cuboids", id =
        the class's rank in name order), then per object a TEXT_VIEW_FACING label above it (ns "<ns>/labels",
        id = the object's index).

        One line list per class rather than per box: RViz draws the same lines, and the array has a few
        markers instead of one per box, which halves its build and serialisation (the node publishes it
        every frame someone views it). The label reads "<class> #<track id>", plus "moving"/"static" when
        known and "<v> m/s" when `speeds` (track id -> metres per second) has the object.
        """
        from ..geometry.cuboid import BOX_EDGES, box_corners

        speeds = speeds or {}
        identity = self.make("geometry_msgs/msg/Pose", orientation=self._quaternion((0.0, 0.0, 0.0, 1.0)))
        markers = [self.make("visualization_msgs/msg/Marker", header=header, ns=ns, id=0, action=MARKER_DELETEALL,
                             pose=identity)]
        if not objects:
            return self.make("visualization_msgs/msg/MarkerArray", markers=markers)
        # One template per marker kind, shallow-copied with only its own fields replaced: a message constructor
        # builds every default sub-message first (about 20 us a Marker in rclpy), a copy does not. The shared
        # sub-messages (header, identity pose, scale, white) are never modified.
        cuboid = self.make("visualization_msgs/msg/Marker", header=header, ns=f"{ns}/cuboids", type=MARKER_LINE_LIST,
                           action=MARKER_ADD, pose=identity, scale=self._vector3((line_width, 0.0, 0.0)))
        text = self.make("visualization_msgs/msg/Marker", header=header, ns=f"{ns}/labels",
                         type=MARKER_TEXT_VIEW_FACING, action=MARKER_ADD, scale=self._vector3((0.0, 0.0, text_height)),
                         color=self.make("std_msgs/msg/ColorRGBA", r=1.0, g=1.0, b=1.0, a=1.0))
        # every box's corners in one call; each corner's point message is made once and listed by its 3 edges
        order = BOX_EDGES.reshape(-1).tolist()
        every_corner = box_corners(np.stack([o.center for o in objects]), np.stack([o.size for o in objects]),
                                   np.array([o.rotation_y for o in objects], dtype=np.float64)).tolist()
        edges_by_class: dict[str, list] = {}  # class -> its boxes' edge endpoints, in the objects' order
        for obj, corners in zip(objects, every_corner):
            points = [self.point(c) for c in corners]
            edges_by_class.setdefault(obj.class_name, []).extend(points[c] for c in order)
        for rank, name in enumerate(sorted(edges_by_class)):
            r, g, b = class_colour_unit(name)  # the pictures' colours (class_colours)
            markers.append(_variant(cuboid, id=rank, color=self.make("std_msgs/msg/ColorRGBA", r=r, g=g, b=b, a=1.0),
                                    points=edges_by_class[name]))
        for i, obj in enumerate(objects):
            label = f"{obj.class_name} #{int(obj.track_id)}"
            if obj.moving is not None:
                label += " moving" if obj.moving else " static"
            if int(obj.track_id) in speeds:
                label += f" {speeds[int(obj.track_id)]:.1f} m/s"
            above = np.asarray(obj.center, dtype=np.float64) - [0.0, obj.size[1] / 2 + text_height, 0.0]
            markers.append(_variant(text, id=i, text=label, pose=self.make(
                "geometry_msgs/msg/Pose", position=self.point(above), orientation=identity.orientation)))
        return self.make("visualization_msgs/msg/MarkerArray", markers=markers)

    # ------------------------------------------------------------------------------------ motion

    def odometry(self, T_odom_cam: np.ndarray, header: Any, child_frame_id: str,
                 twist: Sequence[float] | None = None) -> Any:
        """nav_msgs/Odometry: pose T_odom_cam in header.frame_id (`odom`); optional twist
        (vx, vy, vz, wx, wy, wz) in the child (camera) frame. Covariances are zero (unknown)."""
        zeros = np.zeros(36)
        pose = self.make("geometry_msgs/msg/PoseWithCovariance", pose=self.pose(T_odom_cam),
                         covariance=self.make.float64_array(zeros))
        fields: dict[str, Any] = {}
        if twist is not None:
            twist = np.asarray(twist, dtype=np.float64).reshape(-1)
            if twist.size != 6:
                raise ValueError(f"twist must be (vx, vy, vz, wx, wy, wz), got {twist.size} values")
            fields["twist"] = self.make(
                "geometry_msgs/msg/TwistWithCovariance",
                twist=self.make("geometry_msgs/msg/Twist", linear=self._vector3(twist[:3]),
                                angular=self._vector3(twist[3:])),
                covariance=self.make.float64_array(zeros),
            )
        return self.make("nav_msgs/msg/Odometry", header=header, child_frame_id=str(child_frame_id), pose=pose,
                         **fields)

    def transform_stamped(self, T: np.ndarray, parent: str, child: str, stamp_ns: int) -> Any:
        """geometry_msgs/TransformStamped: T maps `child` coordinates to `parent` coordinates."""
        t, q = matrix_to_translation_quaternion(T)
        transform = self.make("geometry_msgs/msg/Transform", translation=self._vector3(t), rotation=self._quaternion(q))
        return self.make("geometry_msgs/msg/TransformStamped", header=self.header(stamp_ns, parent),
                         child_frame_id=str(child), transform=transform)

    def tf_message(self, T: np.ndarray, parent: str, child: str, stamp_ns: int) -> Any:
        """tf2_msgs/TFMessage with the one transform parent <- child."""
        return self.make("tf2_msgs/msg/TFMessage", transforms=[self.transform_stamped(T, parent, child, stamp_ns)])

    # -------------------------------------------------------------------------------- point cloud

    def point_cloud2(self, points: np.ndarray, header: Any, rgb: np.ndarray | None = None) -> Any:
        """sensor_msgs/PointCloud2 (unorganised) with float32 x, y, z and, given `rgb` (N, 3) uint8, the packed
        float32 `rgb` field of PCL/RViz (0x00RRGGBB bits)."""
        points = np.asarray(points, dtype=np.float32)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3), got shape {points.shape}")
        names = ["x", "y", "z"] + ([] if rgb is None else ["rgb"])
        record = np.zeros(len(points), dtype=[(n, "<f4") for n in names[:3]] + [(n, "<u4") for n in names[3:]])
        for i, name in enumerate(names[:3]):
            record[name] = points[:, i]
        if rgb is not None:
            rgb = np.asarray(rgb)
            if rgb.shape != points.shape or rgb.dtype != np.uint8:
                raise ValueError(f"rgb must be (N, 3) uint8 like points {points.shape}, got {rgb.shape} {rgb.dtype}")
            c = rgb.astype(np.uint32)
            record["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
        fields = [self.make("sensor_msgs/msg/PointField", name=n, offset=4 * i, datatype=POINTFIELD_FLOAT32, count=1)
                  for i, n in enumerate(names)]
        return self.make(
            "sensor_msgs/msg/PointCloud2", header=header, height=1, width=len(points), fields=fields,
            is_bigendian=False, point_step=4 * len(names), row_step=4 * len(names) * len(points),
            data=self.make.uint8_array(record.view(np.uint8)), is_dense=bool(np.isfinite(points).all()),
        )
