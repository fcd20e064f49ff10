"""ROS message fields <-> NumPy arrays: images, compressed images, CameraInfo, stamps, poses, detections.

Pure NumPy/OpenCV, no rclpy. Readers are duck-typed: they only use field names, so they work on rosbags
message objects (primitive arrays are NumPy arrays) and rclpy ones (array.array / bytes / lists) alike.
Writers return plain dicts of field values (NumPy arrays for primitive arrays) that
`msgs.builders.MessageBuilder` turns into messages of either kind.

Every error says which message field is wrong and what was expected.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..geometry.intrinsics import scale_intrinsics
from ..records import ObjectBox

try:  # libspng: a PNG decodes in 0.72-0.84x OpenCV's libpng time, straight to RGB (docs/node.md, "Real image sizes")
    import pyspng
except ImportError:  # optional (pip extra `fast-png`); OpenCV decodes the same pixels
    pyspng = None
PNG_GREY_ALPHA = 4  # the PNG colour type that libspng's automatic format does not decode

# encoding -> (element dtype, channels). The ROS names of sensor_msgs/image_encodings.hpp.
IMAGE_ENCODINGS: dict[str, tuple[str, int]] = {
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "mono8": ("u1", 1),
    "mono16": ("u2", 1),
    "16UC1": ("u2", 1),
    "32FC1": ("f4", 1),
}
COMPRESSED_FORMATS = ("png", "jpeg")
NS_PER_S = 1_000_000_000


def _bytes_of(data: Any) -> np.ndarray:
    """A uint8 view of a message's byte array: NumPy (rosbags), array.array/bytes (rclpy) or a list."""
    if isinstance(data, np.ndarray):
        return data.reshape(-1).view(np.uint8)
    try:
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8)


def _encoding_spec(encoding: str, where: str) -> tuple[str, int]:
    if encoding not in IMAGE_ENCODINGS:
        raise ValueError(
            f"{where} {encoding!r} is not supported; supported encodings: {', '.join(IMAGE_ENCODINGS)}"
        )
    return IMAGE_ENCODINGS[encoding]


# ---------------------------------------------------------------------------------------------- images


def image_to_array(msg: Any, *, raw: bool = False) -> np.ndarray:
    """Pixels of a sensor_msgs/Image as a new array in native byte order, row padding (`step`) removed.

    rgb8/bgr8 -> (H, W, 3) uint8 RGB (bgr8 is reordered); mono8 -> (H, W) uint8; mono16 -> (H, W) uint16;
    32FC1 -> (H, W) float32 metres; 16UC1 (REP 118 millimetres) -> (H, W) float32 metres with 0 -> NaN,
    or the raw uint16 millimetres with `raw=True`.
    """
    encoding = str(msg.encoding)
    kind, channels = _encoding_spec(encoding, "Image.encoding")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise ValueError(f"Image.height x Image.width is {height} x {width}; both must be positive")
    dtype = np.dtype(kind)
    row_bytes = width * channels * dtype.itemsize
    if step < row_bytes:
        raise ValueError(
            f"Image.step is {step} bytes but one {encoding} row of width {width} needs {row_bytes} bytes"
        )
    data = _bytes_of(msg.data)
    if data.size != step * height:
        raise ValueError(
            f"Image.data has {data.size} bytes but Image.height * Image.step = {height} * {step} = {height * step}"
        )
    rows = np.ascontiguousarray(data.reshape(height, step)[:, :row_bytes])
    if dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    pixels = rows.view(dtype).reshape(height, width, channels).astype(dtype.newbyteorder("="))
    if encoding == "bgr8":
        pixels = np.ascontiguousarray(pixels[..., ::-1])
    if channels == 1:
        pixels = pixels[..., 0]
    if encoding == "16UC1" and not raw:
        metres = pixels.astype(np.float32) / np.float32(1000.0)
        metres[pixels == 0] = np.nan
        return metres
    return pixels


def _pixels_for_encoding(arr: np.ndarray, encoding: str) -> np.ndarray:
    """Check `arr` against `encoding` and return the element array to serialise (bgr8 reordered)."""
    kind, channels = _encoding_spec(encoding, "encoding")
    arr = np.asarray(arr)
    if channels == 1 and arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    want_shape = "(H, W, 3)" if channels == 3 else "(H, W)"
    if arr.ndim != (3 if channels == 3 else 2) or (channels == 3 and arr.shape[2] != 3):
        raise ValueError(f"an image array for encoding {encoding!r} must be {want_shape}, got shape {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ValueError(f"an image array must not be empty, got shape {arr.shape}")
    if encoding == "16UC1" and arr.dtype.kind == "f":
        mm = np.where(np.isfinite(arr) & (arr > 0), np.round(arr * 1000.0), 0.0)
        if mm.max(initial=0.0) > np.iinfo(np.uint16).max:
            raise ValueError(
                f"depth up to {np.nanmax(arr):.3f} m does not fit 16UC1 millimetres (max 65.535 m); use 32FC1"
            )
        return mm.astype(np.uint16)
    if encoding == "32FC1":
        if arr.dtype.kind != "f":
            raise ValueError(f"an image array for encoding '32FC1' must be floating point metres, got {arr.dtype}")
        return arr.astype(np.float32)
    if arr.dtype != np.dtype(kind):
        raise ValueError(
            f"an image array for encoding {encoding!r} must have dtype {np.dtype(kind).name}, got {arr.dtype}"
            + (" (16UC1 also takes float metres)" if encoding == "16UC1" else "")
        )
    return arr[..., ::-1] if encoding == "bgr8" else arr


def array_to_image_fields(
    arr: np.ndarray, encoding: str, *, step: int | None = None, is_bigendian: bool = False
) -> dict[str, Any]:
    """sensor_msgs/Image fields (height, width, encoding, is_bigendian, step, data) holding `arr`.

    `arr` is RGB for rgb8 and bgr8 (bgr8 stores it reordered); 16UC1 takes uint16 millimetres or float
    metres (NaN/<=0 -> 0 = invalid). `step` > the packed row size pads rows with zeros (as drivers do);
    `is_bigendian` writes multi-byte pixels big-endian. `data` is a flat uint8 NumPy array.
    """
    pixels = _pixels_for_encoding(arr, encoding)
    height, width = pixels.shape[:2]
    dtype = pixels.dtype.newbyteorder(">" if is_bigendian and pixels.dtype.itemsize > 1 else "<")
    packed = np.ascontiguousarray(pixels, dtype=dtype).view(np.uint8).reshape(height, -1)
    row_bytes = packed.shape[1]
    step = row_bytes if step is None else int(step)
    if step < row_bytes:
        raise ValueError(f"step {step} is smaller than one packed {encoding} row of width {width} ({row_bytes} bytes)")
    if step > row_bytes:
        packed = np.concatenate([packed, np.zeros((height, step - row_bytes), np.uint8)], axis=1)
    return {
        "height": int(height),
        "width": int(width),
        "encoding": encoding,
        "is_bigendian": int(bool(is_bigendian)),
        "step": step,
        "data": packed.reshape(-1),
    }


_JPEG_REDUCED = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


def is_jpeg(msg: Any) -> bool:
    """Whether a CompressedImage's format string names jpeg (image_transport writes "... jpeg compressed ...")."""
    fmt = str(msg.format).lower()
    return "jpeg" in fmt or "jpg" in fmt


def jpeg_reduced_size(size: tuple[int, int], r: int) -> tuple[int, int]:
    """(w, h) of a `size` JPEG decoded at 1/r: ceil(w / r) x ceil(h / r), libjpeg's rounding."""
    return -(-size[0] // r), -(-size[1] // r)


def jpeg_reduction(size: tuple[int, int], covers: tuple[int, int]) -> int:
    """The largest libjpeg DCT scaling 1/r (r in 1, 2, 4, 8) whose output of a `size` (w, h) JPEG
    (`jpeg_reduced_size`) is still at least `covers` (w, h) in both directions."""
    for r in (8, 4, 2):
        w, h = jpeg_reduced_size(size, r)
        if w >= covers[0] and h >= covers[1]:
            return r
    return 1


def compressed_to_array(msg: Any, reduction: int = 1) -> np.ndarray:
    """Decode a sensor_msgs/CompressedImage (png or jpeg): colour -> (H, W, 3) uint8 RGB, grey -> (H, W).

    `reduction` 2, 4 or 8 decodes a JPEG at that fraction of its size in libjpeg's DCT domain (as colour), several
    times faster than a full decode and a resize; png ignores it.
    """
    fmt = str(msg.format).lower()
    if not any(name in fmt for name in ("png", "jpeg", "jpg")):
        raise ValueError(f"CompressedImage.format {msg.format!r} is not supported; expected png or jpeg")
    if reduction != 1 and reduction not in _JPEG_REDUCED:
        raise ValueError(f"JPEG decode reduction must be 1, 2, 4 or 8, got {reduction}")
    data = _bytes_of(msg.data)
    if data.size == 0:
        raise ValueError("CompressedImage.data is empty")
    if pyspng is not None and not is_jpeg(msg):
        pixels = _png_with_spng(data)
        if pixels is not None:
            return pixels
    flag = _JPEG_REDUCED[reduction] if reduction > 1 and is_jpeg(msg) else cv2.IMREAD_UNCHANGED
    pixels = cv2.imdecode(data, flag)
    if pixels is None:
        raise ValueError(f"CompressedImage.data ({data.size} bytes) does not decode as {msg.format!r}")
    if pixels.ndim == 3 and pixels.shape[2] == 4:
        return cv2.cvtColor(pixels, cv2.COLOR_BGRA2RGB)
    if pixels.ndim == 3:
        return cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB)
    return pixels


def _png_with_spng(data: np.ndarray) -> np.ndarray | None:
    """A PNG through libspng with OpenCV's results (colour -> RGB with the alpha dropped, grey -> (H, W), 8 or
    16 bit); None where libspng does not take it (grey + alpha, broken data): OpenCV decides those."""
    if data.size < 26 or data[25] == PNG_GREY_ALPHA:  # IHDR's colour type is byte 25 of the file
        return None
    try:
        pixels = pyspng.load(data.tobytes())
    except Exception:  # pyspng raises plain RuntimeErrors naming libspng's error
        return None
    if pixels.ndim == 3 and pixels.shape[2] == 2:  # 16-bit grey comes with a constant alpha
        pixels = pixels[..., 0]
    elif pixels.ndim == 3 and pixels.shape[2] == 4:
        pixels = pixels[..., :3]
    return np.ascontiguousarray(pixels)


def array_to_compressed_fields(arr: np.ndarray, fmt: str = "png", *, jpeg_quality: int = 95) -> dict[str, Any]:
    """sensor_msgs/CompressedImage fields (format, data): RGB (H, W, 3) uint8, mono8 or (png) mono16.

    The format string follows image_transport ("rgb8; png compressed bgr8") so ROS tools and Foxglove
    recognise it. png is lossless; jpeg is lossy.
    """
    if fmt not in COMPRESSED_FORMATS:
        raise ValueError(f"compressed format {fmt!r} is not supported; expected one of {COMPRESSED_FORMATS}")
    arr = np.asarray(arr)
    if arr.ndim == 3 and arr.shape[2] == 3 and arr.dtype == np.uint8:
        source, stored, pixels = "rgb8", "bgr8", cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    elif arr.ndim == 2 and arr.dtype == np.uint8:
        source, stored, pixels = "mono8", "mono8", arr
    elif arr.ndim == 2 and arr.dtype == np.uint16 and fmt == "png":
        source, stored, pixels = "mono16", "mono16", arr
    else:
        raise ValueError(
            f"a {fmt} CompressedImage takes (H, W, 3) uint8 RGB or (H, W) uint8"
            f"{' or uint16' if fmt == 'png' else ''}, got shape {arr.shape} dtype {arr.dtype}"
        )
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == "jpeg" else []
    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", pixels, params)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {arr.shape} {arr.dtype} array as {fmt}")
    return {"format": f"{source}; {fmt} compressed {stored}", "data": buf.reshape(-1).astype(np.uint8)}


# ------------------------------------------------------------------------------------------ CameraInfo


def _matrix_field(values: Any, rows: int, cols: int, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if arr.size != rows * cols:
        raise ValueError(f"CameraInfo.{name} must have {rows * cols} values, got {arr.size}")
    return arr.reshape(rows, cols)


def camera_info_to_K(msg: Any) -> np.ndarray:
    """Intrinsics (3x3) of the rectified image: P[:3, :3] when `p` is set (as image_geometry does), else `k`."""
    P = _matrix_field(msg.p, 3, 4, "p")
    if P[0, 0] != 0.0:
        return P[:, :3].copy()
    K = _matrix_field(msg.k, 3, 3, "k")
    if K[0, 0] == 0.0:
        raise ValueError("CameraInfo.k and CameraInfo.p have fx = 0: the camera is uncalibrated; calibrate it first")
    return K


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite 3x3 intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    return K


def camera_info_fields(K: np.ndarray, width: int, height: int, *, P: np.ndarray | None = None) -> dict[str, Any]:
    """sensor_msgs/CameraInfo fields for a rectified image: k = K, p = [K | 0] (or `P`), r = I, plumb_bob zeros."""
    K = _check_K(K)
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"CameraInfo width x height must be positive, got {width} x {height}")
    P = np.hstack([K, np.zeros((3, 1))]) if P is None else np.asarray(P, dtype=np.float64)
    if P.shape != (3, 4):
        raise ValueError(f"P must be 3x4, got shape {P.shape}")
    return {
        "height": int(height),
        "width": int(width),
        "distortion_model": "plumb_bob",
        "d": np.zeros(5),
        "k": K.reshape(-1).copy(),
        "r": np.eye(3).reshape(-1),
        "p": P.reshape(-1).copy(),
    }


def scale_camera_info(msg: Any, width: int, height: int) -> dict[str, Any]:
    """CameraInfo fields for the image resized to (width, height): k and p scaled as image_proc's resize does."""
    old_w, old_h = int(msg.width), int(msg.height)
    if old_w <= 0 or old_h <= 0:
        raise ValueError(f"CameraInfo.width x CameraInfo.height is {old_w} x {old_h}; cannot rescale")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"the target size must be positive, got {width} x {height}")
    sx, sy = int(width) / old_w, int(height) / old_h
    return {
        "height": int(height),
        "width": int(width),
        "distortion_model": str(msg.distortion_model),
        "d": np.asarray(msg.d, dtype=np.float64).copy(),
        "k": scale_intrinsics(_matrix_field(msg.k, 3, 3, "k"), sx, sy).reshape(-1),
        "r": _matrix_field(msg.r, 3, 3, "r").reshape(-1),
        "p": scale_intrinsics(_matrix_field(msg.p, 3, 4, "p"), sx, sy).reshape(-1),
    }


# ------------------------------------------------------------------------------------ stamps and poses


def split_stamp(stamp_ns: int) -> tuple[int, int]:
    """(sec, nanosec) of a non-negative integer nanosecond stamp."""
    stamp_ns = int(stamp_ns)
    if stamp_ns < 0:
        raise ValueError(f"stamp must be >= 0 ns, got {stamp_ns}")
    return stamp_ns // NS_PER_S, stamp_ns % NS_PER_S


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def pose_to_matrix(pose: Any) -> np.ndarray:
    """4x4 transform of a geometry_msgs/Pose (or Transform: translation/rotation)."""
    from ..geometry.se3 import quaternion_to_matrix

    p = pose.position if hasattr(pose, "position") else pose.translation
    q = pose.orientation if hasattr(pose, "orientation") else pose.rotation
    quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = quaternion_to_matrix(quat) if np.any(quat) else np.eye(3)
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def matrix_to_translation_quaternion(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translation (3,), quaternion (x, y, z, w)) of a rigid 4x4 transform."""
    from ..geometry.se3 import matrix_to_quaternion

    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"a pose must be a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    eye = np.eye(3)
    # np.allclose(R @ R.T, eye, atol=1e-6) written out: the function call costs 70 us, twice a frame in the node
    if (np.abs(R @ R.T - eye) > 1e-6 + 1e-5 * eye).any() or np.linalg.det(R) < 0:
        raise ValueError("the pose's rotation block is not a proper rotation (R R^T != I or det < 0)")
    return T[:3, 3].copy(), np.asarray(matrix_to_quaternion(R), dtype=np.float64)


def y_rotation_quaternion(rotation_y: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of R_y(rotation_y), exact: (0, sin(a/2), 0, cos(a/2))."""
    half = 0.5 * float(rotation_y)
    return np.array([0.0, np.sin(half), 0.0, np.cos(half)])


def rotation_y_of_quaternion(q: Any) -> float:
    """The yaw about y, atan2(R[0, 2], R[0, 0]) of the rotation of a geometry_msgs/Quaternion (exact
    inverse of `y_rotation_quaternion`; an all-zero quaternion counts as identity)."""
    x, y, z, w = float(q.x), float(q.y), float(q.z), float(q.w)
    norm2 = x * x + y * y + z * z + w * w
    if norm2 == 0.0:
        return 0.0
    return float(np.arctan2(2.0 * (x * z + y * w) / norm2, 1.0 - 2.0 * (y * y + z * z) / norm2))


# -------------------------------------------------------------------------------------- detections


def object_from_detection3d(det: Any) -> ObjectBox:
    """Invert the project's Detection3D encoding (bag.schema docstring) into an ObjectBox."""
    try:
        track_id = int(str(det.id))
    except ValueError:
        raise ValueError(f"Detection3D.id must be the integer track id, got {det.id!r}") from None
    if len(det.results) == 0:
        raise ValueError(f"Detection3D {det.id}: results is empty; expected one hypothesis with the class name")
    result = det.results[0]
    p, q, size = det.bbox.center.position, det.bbox.center.orientation, det.bbox.size
    extras = decode_object_extras(result.pose.covariance)
    return ObjectBox(
        class_name=str(result.hypothesis.class_id),
        track_id=track_id,
        center=np.array([p.x, p.y, p.z], dtype=np.float64),
        size=np.array([size.x, size.y, size.z], dtype=np.float64),
        rotation_y=rotation_y_of_quaternion(q),
        box2d=extras["box2d"],
        score=float(result.hypothesis.score),
        truncation=extras["truncation"],
        occlusion=extras["occlusion"],
        moving=extras["moving"],
    )


def objects_from_detection3d_array(msg: Any) -> list[ObjectBox]:
    """All ObjectBoxes of a vision_msgs/Detection3DArray."""
    return [object_from_detection3d(det) for det in msg.detections]


# ------------------------------------------------------------------------------------- point clouds

_POINTFIELD_FLOAT32 = 7


def point_cloud2_to_arrays(msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(xyz (N, 3) float32, rgb (N, 3) uint8 or None) of a PointCloud2 with float32 x, y, z [+ packed rgb]."""
    fields = {f.name: f for f in msg.fields}
    for name in ("x", "y", "z"):
        if name not in fields or int(fields[name].datatype) != _POINTFIELD_FLOAT32:
            raise ValueError(f"PointCloud2.fields needs float32 '{name}', got {sorted(fields)}")
    count = int(msg.width) * int(msg.height)
    point_step = int(msg.point_step)
    data = _bytes_of(msg.data)
    if data.size != count * point_step:
        raise ValueError(
            f"PointCloud2.data has {data.size} bytes, expected width * height * point_step = {count * point_step}"
        )
    rows = data.reshape(count, point_step)
    order = ">" if msg.is_bigendian else "<"

    def column(name: str, dtype: str) -> np.ndarray:
        offset = int(fields[name].offset)
        return np.ascontiguousarray(rows[:, offset : offset + 4]).view(order + dtype)[:, 0]

    xyz = np.stack([column(n, "f4") for n in ("x", "y", "z")], axis=1).astype(np.float32)
    if "rgb" not in fields:
        return xyz, None
    packed = column("rgb", "u4")
    rgb = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    return xyz, rgb


# Detection3D KITTI extras inside results[0].pose.covariance (the layout: bag.schema's module docstring).
COV_BOX2D = slice(0, 4)
COV_TRUNCATION = 4
COV_OCCLUSION = 5
COV_MOVING = 6


def encode_object_extras(obj: ObjectBox) -> np.ndarray:
    """The 36 covariance doubles that carry an object's 2D box, truncation, occlusion and moving flag."""
    box2d = np.asarray(obj.box2d, dtype=np.float64).reshape(-1)
    if box2d.size != 4:
        raise ValueError(f"ObjectBox.box2d of track {obj.track_id} must be (left, top, right, bottom), got {box2d}")
    cov = np.zeros(36)
    cov[COV_BOX2D] = box2d
    cov[COV_TRUNCATION] = float(obj.truncation)
    cov[COV_OCCLUSION] = float(obj.occlusion)
    cov[COV_MOVING] = -1.0 if obj.moving is None else float(bool(obj.moving))
    return cov


def decode_object_extras(covariance) -> dict:
    """Inverse of `encode_object_extras`: box2d, truncation, occlusion, moving (True/False/None)."""
    cov = np.asarray(covariance, dtype=np.float64).reshape(-1)
    if cov.size != 36:
        raise ValueError(f"ObjectHypothesisWithPose.pose.covariance must have 36 values, got {cov.size}")
    flag = cov[COV_MOVING]
    return {
        "box2d": cov[COV_BOX2D].copy(),
        "truncation": float(cov[COV_TRUNCATION]),
        "occlusion": int(round(cov[COV_OCCLUSION])),
        "moving": None if flag < -0.5 else bool(flag > 0.5),
    }
