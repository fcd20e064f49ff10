"""The camera's mount on the robot for the node: from parameters, or looked up on /tf and /tf_static.

`MountTracker` holds T_base_camera (`geometry.frames`): the `camera_mount.xyz/rpy` parameters (a mount that
is no rigid transform is logged and replaced by the default, KITTI's camera on its car), or, with
`camera_mount.source: tf`, the chain base_frame -> camera frame that /tf and /tf_static provide, once it is
complete (mounts are rigid: the first complete chain is kept). Until then, or where tf2_msgs cannot be
imported, the parameters are used, and the node says so in one throttled log line. Transforms whose
quaternion is not a rotation are refused (as tf2 refuses them), also with a throttled line.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from ..geometry.frames import KITTI_MOUNT_RPY, KITTI_MOUNT_XYZ, MountError, TransformTree, check_rigid, mount_transform
from .factory import can_publish_live, message_class
from .params import MOUNT_SOURCES, camera_mount

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
MISSING_GRACE_S = 3.0  # a mount not on /tf this long after the first frame is reported


class MountTracker:
    """See the module docstring. `warn(key, text)` logs throttled per key."""

    def __init__(self, node, params: dict, warn: Callable[[str, str], None]) -> None:
        self.node = node
        self.warn = warn
        self.base_frame = str(params["base_frame"])
        self.camera_frame = str(params["camera_frame"])
        self.source = str(params["camera_mount.source"])
        if self.source not in MOUNT_SOURCES:
            raise ValueError(f"parameter camera_mount.source must be one of {MOUNT_SOURCES}, got {self.source!r}")
        try:
            self.T_param = camera_mount(params)
        except MountError as exc:
            self.T_param = mount_transform(KITTI_MOUNT_XYZ, KITTI_MOUNT_RPY)
            warn("mount-param", f"{exc}: the camera mount is no rigid transform; using the default mount "
                                    f"(KITTI's camera, xyz {list(KITTI_MOUNT_XYZ)}, rpy "
                                    f"{[round(v, 4) for v in KITTI_MOUNT_RPY]}) until the parameters are fixed")
        self.T = self.T_param
        self.from_tf = False
        self.tree: TransformTree | None = None
        self.subscriptions: list = []
        self._first_frame: float | None = None
        if self.source == "tf" and self.base_frame:
            if can_publish_live(TF_MESSAGE):
                self.tree = TransformTree()
                TFMessage = message_class(TF_MESSAGE)
                self.subscriptions = [node.create_subscription(TFMessage, "/tf", self._on_tf, TF_QOS),
                                      node.create_subscription(TFMessage, "/tf_static", self._on_tf, TF_STATIC_QOS)]
            else:
                warn("mount-no-tf2",
                     "camera_mount.source is 'tf' but tf2_msgs cannot be imported here (no pip wheel; a system ROS "
                     "has it): the mount comes from camera_mount.xyz/rpy")

    @property
    def enabled(self) -> bool:
        """False when base_frame is empty: odometry of the camera frame itself, no mount."""
        return bool(self.base_frame)

    def camera(self, image_frame: str) -> str:
        return self.camera_frame or image_frame

    def _on_tf(self, msg) -> None:
        for t in msg.transforms:
            r, p = t.transform.rotation, t.transform.translation
            try:
                self.tree.set(t.header.frame_id, t.child_frame_id, (p.x, p.y, p.z), (r.x, r.y, r.z, r.w))
            except MountError as exc:
                self.warn(f"tf-bad-{t.child_frame_id}", f"ignored a /tf transform: {exc}")

    def update(self, image_frame: str) -> bool:
        """Look the mount up on /tf (with source tf, until found); True when it changed."""
        if self._first_frame is None:
            self._first_frame = time.monotonic()
        if self.tree is None or self.from_tf:
            return False
        camera = self.camera(image_frame)
        T = self.tree.lookup(self.base_frame, camera)
        if T is None:
            if time.monotonic() - self._first_frame > MISSING_GRACE_S:
                self.warn("mount-missing",
                          f"no transform {self.base_frame} -> {camera} on /tf or /tf_static ({len(self.tree)} frames "
                          f"known): is base_frame right? ~/odom uses camera_mount.xyz/rpy meanwhile")
            return False
        try:
            T = check_rigid(T, f"/tf transform {self.base_frame} -> {camera}", atol=1e-4)
        except MountError as exc:
            self.warn("mount-bad", f"{exc}; ~/odom uses camera_mount.xyz/rpy meanwhile")
            return False
        self.T, self.from_tf = T, True
        self.node.get_logger().info(f"camera mount {self.base_frame} -> {camera} from /tf: xyz "
                                    f"{np.round(T[:3, 3], 3).tolist()}")
        return True
