"""Writing bags of the project's schema (bag.schema): rosbag2 folders with MCAP storage.

`BagWriter` writes `Frame`s (ground truth) and `Prediction`s (outputs) with the message definitions
embedded, atomically: a bag appears at its path only when writing finished without an exception.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

from ..geometry.frames import KITTI_MOUNT_RPY, KITTI_MOUNT_XYZ, base_odometry, mount_transform
from ..msgs.builders import MessageBuilder, RosbagsFactory
from ..msgs.typestore import get_typestore
from ..records import Frame, Prediction
from .schema import (
    BASE_FRAME,
    MOUNT_TOPIC,
    ODOM_FRAME,
    TopicSpec,
    gt_topic,
    prediction_topic,
)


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
