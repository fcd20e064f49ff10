"""`tracklet_labels.xml`: tracklets, their poses in the camera frame, 2D boxes, speeds and per-frame boxes.

Conventions as `kitti.files` says: rectified camera frames, geometric box centres, proper R_y, integer
nanoseconds; errors are `KittiFormatError` naming the file.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geometry.angles import wrap_angle
from ..geometry.cuboid import BOX_CORNER_SIGNS, BOX_EDGES
from ..records import ObjectBox
from .calib import nearest_rigid
from .files import KittiFormatError, read_text
from .oxts import rotation_rpy

TRACKLET_POSE_FIELDS = (
    "tx", "ty", "tz", "rx", "ry", "rz", "state", "occlusion", "occlusion_kf", "truncation", "amt_occlusion",
    "amt_occlusion_kf", "amt_border_l", "amt_border_r", "amt_border_kf",
)
MOVING_SPEED = 1.0  # m/s: a tracked object faster than this in the odom frame is labelled moving
MOTION_WINDOW = 5  # frames either side for the speed estimate
TRUNCATION_OUT_OF_IMAGE, TRUNCATION_BEHIND_IMAGE = 2, 3  # tracklet truncation states (99 = unset)
# Cuboid edges are clipped at this camera z before projection (points behind cannot be imaged); the synthetic
# world's default camera near plane, so converted synthetic drives reproduce its 2D boxes and truncation.
NEAR_PLANE = 0.05
# KITTI object axes (x length, y down, z width) -> tracklet object axes (x length, y width to the left, z up)
KITTI_TO_TRACKLET_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])




@dataclass
class Tracklet:
    """One object of a raw drive's `tracklet_labels.xml`: a box size and one pose per frame it is seen in.

    Poses are in the velodyne frame: (tx, ty, tz) is the bottom-face centre, rz the yaw about velodyne z
    (rx, ry are always 0 in KITTI); the box spans x +-l/2, y +-w/2, z 0..h in the object frame.
    """

    object_type: str
    h: float
    w: float
    l: float
    first_frame: int
    poses: np.ndarray  # (n, 6) tx ty tz rx ry rz
    states: np.ndarray  # (n, 9) int/float: state occlusion occlusion_kf truncation amt_* (TRACKLET_POSE_FIELDS[6:])

    @property
    def frames(self) -> range:
        return range(self.first_frame, self.first_frame + len(self.poses))

    def occlusion(self, k: int) -> int:
        """KITTI occlusion level of pose k: 0 visible, 1 partly, 2 largely (tracklet 'fully'), 3 unknown."""
        value = int(self.states[k, 1])
        return value if value in (0, 1, 2) else 3


def _child_text(node: ET.Element, tag: str, where: str, path: Path) -> str:
    child = node.find(tag)
    if child is None or child.text is None:
        raise KittiFormatError(path, f"{where}: missing <{tag}>")
    return child.text.strip()


def _child_number(node: ET.Element, tag: str, where: str, path: Path, kind=float):
    text = _child_text(node, tag, where, path)
    try:
        value = kind(text)
    except ValueError:
        raise KittiFormatError(path, f"{where}: <{tag}> is not a number: {text[:30]!r}") from None
    if kind is float and not math.isfinite(value):
        raise KittiFormatError(path, f"{where}: <{tag}> is not finite")
    return value


def read_tracklets(path: Path | str) -> list[Tracklet]:
    """Parse a boost-serialization `tracklet_labels.xml` (layout of the KITTI raw devkit's parseTrackletXML)."""
    path = Path(path)
    try:
        root = ET.fromstring(read_text(path))
    except ET.ParseError as exc:
        raise KittiFormatError(path, f"not well-formed XML ({exc})") from None
    node = root if root.tag == "tracklets" else root.find("tracklets")
    if node is None:
        raise KittiFormatError(path, "no <tracklets> element")
    items = node.findall("item")
    count = _child_number(node, "count", "<tracklets>", path, int)
    if count != len(items):
        raise KittiFormatError(path, f"<count> says {count} tracklets, found {len(items)} <item>")
    tracklets = []
    for i, item in enumerate(items):
        where = f"tracklet {i}"
        size = {k: _child_number(item, k, where, path) for k in ("h", "w", "l")}
        first = _child_number(item, "first_frame", where, path, int)
        poses_node = item.find("poses")
        if poses_node is None:
            raise KittiFormatError(path, f"{where}: missing <poses>")
        pose_items = poses_node.findall("item")
        n = _child_number(poses_node, "count", f"{where} <poses>", path, int)
        if n != len(pose_items):
            raise KittiFormatError(path, f"{where}: <poses><count> says {n}, found {len(pose_items)} <item>")
        values = np.zeros((n, len(TRACKLET_POSE_FIELDS)))
        for k, pose in enumerate(pose_items):
            for j, field in enumerate(TRACKLET_POSE_FIELDS):
                values[k, j] = _child_number(pose, field, f"{where} pose {k}", path)
        if first < 0 or min(size.values()) <= 0:
            raise KittiFormatError(path, f"{where}: first_frame must be >= 0 and h, w, l > 0")
        tracklets.append(Tracklet(_child_text(item, "objectType", where, path), size["h"], size["w"], size["l"],
                                  first, values[:, :6], values[:, 6:]))
    return tracklets


def tracklet_rotation(pose: np.ndarray) -> np.ndarray:
    """Object-to-velodyne rotation of a tracklet pose: Rz(rz) Ry(ry) Rx(rx) (KITTI's rx = ry = 0: Rz(rz))."""
    return rotation_rpy(float(pose[3]), float(pose[4]), float(pose[5]))


def rotation_rpy_angles(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll) (OXTS and tracklet convention)."""
    pitch = -math.asin(max(-1.0, min(1.0, float(R[2, 0]))))
    return math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])


def tracklet_to_camera(pose: np.ndarray, h: float, T_cam_velo: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
    """Geometric centre (3,), rotation_y and object-to-camera rotation (3, 3) of a tracklet pose in a camera.

    The centre is the box's middle (the bottom centre plus h/2 along the object's up axis) moved by
    T_cam_velo. rotation_y is the camera-frame heading of the object's length axis d = R_cam_velo R (1, 0, 0):
    ry = atan2(-d_z, d_x). For KITTI's axes (velodyne x = camera z, y = -x, z = -y) this is ry = -rz - pi/2;
    a real calibration adds its small yaw. The rotation maps KITTI object axes (x length, y down, z width).
    """
    R_vo = tracklet_rotation(pose)
    center = T_cam_velo[:3, :3] @ (pose[:3] + R_vo[:, 2] * (h / 2.0)) + T_cam_velo[:3, 3]
    R_co = T_cam_velo[:3, :3] @ R_vo @ KITTI_TO_TRACKLET_AXES
    return center, float(wrap_angle(math.atan2(-R_co[2, 0], R_co[0, 0]))), R_co


def camera_to_tracklet(center: np.ndarray, R_camera_object: np.ndarray, h: float, T_cam_velo: np.ndarray
                       ) -> np.ndarray:
    """Inverse of `tracklet_to_camera`: tracklet pose (tx, ty, tz, rx, ry, rz) of a camera-frame box.

    `R_camera_object` maps KITTI object axes to the camera (R_y(rotation_y) for a box level with the camera).
    """
    T_velo_cam = np.linalg.inv(T_cam_velo)
    R_vo = nearest_rigid(_rigid(T_velo_cam[:3, :3] @ R_camera_object @ KITTI_TO_TRACKLET_AXES.T))[:3, :3]
    c = T_velo_cam[:3, :3] @ np.asarray(center, dtype=np.float64) + T_velo_cam[:3, 3]
    return np.array([*(c - R_vo[:, 2] * (h / 2.0)), *rotation_rpy_angles(R_vo)])


def _rigid(R: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    return T


def tracklet_corners(pose: np.ndarray, size: np.ndarray, T_cam_velo: np.ndarray) -> np.ndarray:
    """Camera-frame corners (8, 3) of a tracklet box of size (l, h, w), in `BOX_CORNER_SIGNS` order.

    Built in the velodyne frame (x +-l/2, y +-w/2, z 0..h about the bottom centre) and moved by T_cam_velo,
    as the KITTI raw devkit projects tracklets, so the calibration's tilt is kept.
    """
    l, h, w = size
    local = BOX_CORNER_SIGNS * (np.array([l, h, w]) / 2.0)  # KITTI object axes, centred
    velo = (local + [0.0, -h / 2.0, 0.0]) @ KITTI_TO_TRACKLET_AXES.T  # bottom-centred tracklet axes
    points = velo @ tracklet_rotation(pose).T + pose[:3]
    return points @ T_cam_velo[:3, :3].T + T_cam_velo[:3, 3]


def cuboid_image_box(corners: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float] | None:
    """2D box (left, top, right, bottom) of a projected cuboid clipped to the image, and its truncation.

    The 12 edges are clipped at z = NEAR_PLANE first, so boxes partly behind the camera get their true image
    extent. The image spans pixel centres 0..W-1 and 0..H-1 (KITTI clips labels the same way); truncation is
    the share of the unclipped box area outside it. None when nothing of the cuboid is in view.
    """
    a, b = corners[BOX_EDGES[:, 0]], corners[BOX_EDGES[:, 1]]
    za, zb = a[:, 2], b[:, 2]
    keep = (za >= NEAR_PLANE) | (zb >= NEAR_PLANE)
    if not keep.any():
        return None
    a, b, za, zb = a[keep], b[keep], za[keep], zb[keep]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(za == zb, 0.0, (NEAR_PLANE - za) / (zb - za))
    a_clip = np.where((za < NEAR_PLANE)[:, None], a + t[:, None] * (b - a), a)
    b_clip = np.where((zb < NEAR_PLANE)[:, None], a + t[:, None] * (b - a), b)
    pts = np.concatenate([a_clip, b_clip]) @ K.T
    uv = pts[:, :2] / pts[:, 2:3]
    left, top = uv.min(0)
    right, bottom = uv.max(0)
    w, h = size
    box = np.array([max(left, 0.0), max(top, 0.0), min(right, w - 1.0), min(bottom, h - 1.0)])
    if box[2] <= box[0] or box[3] <= box[1]:
        return None
    full = (right - left) * (bottom - top)
    truncation = 1.0 - (box[2] - box[0]) * (box[3] - box[1]) / full if full > 0 else 1.0
    return box, float(min(max(truncation, 0.0), 1.0))


def tracklet_speeds(tracklets: list[Tracklet], T_odom_velo: np.ndarray, stamps_ns: np.ndarray,
                    window: int = MOTION_WINDOW) -> list[np.ndarray]:
    """Per tracklet, the speed (m/s) of each pose's box centre in the fixed `odom` frame; NaN for a single pose.

    Central differences over +-`window` frames (clipped to the tracklet), which averages out the labelling
    and OXTS noise of real drives. `T_odom_velo` (N, 4, 4) and `stamps_ns` (N,) are indexed by frame.
    """
    speeds = []
    for tr in tracklets:
        frames = np.arange(tr.first_frame, tr.first_frame + len(tr.poses))
        if len(frames) and frames[-1] >= len(T_odom_velo):
            raise ValueError(f"a {tr.object_type} tracklet reaches frame {frames[-1]}, the drive has "
                             f"{len(T_odom_velo)} frames")
        local = np.array([p[:3] + tracklet_rotation(p)[:, 2] * (tr.h / 2.0) for p in tr.poses]).reshape(-1, 3)
        T = T_odom_velo[frames]
        world = np.einsum("nij,nj->ni", T[:, :3, :3], local) + T[:, :3, 3]
        out = np.full(len(frames), np.nan)
        for k in range(len(frames)):
            a, b = max(0, k - window), min(len(frames) - 1, k + window)
            if b > a:
                out[k] = np.linalg.norm(world[b] - world[a]) / ((stamps_ns[frames[b]] - stamps_ns[frames[a]]) * 1e-9)
        speeds.append(out)
    return speeds


def tracklet_boxes(
    tracklets: list[Tracklet], frame: int, T_cam_velo: np.ndarray, K: np.ndarray, size: tuple[int, int],
    speeds: list[np.ndarray] | None = None, moving_speed: float = MOVING_SPEED,
) -> list[ObjectBox]:
    """Boxes of all tracklets visible in `frame`, in the camera frame of (T_cam_velo, K), image size (W, H).

    Track id = tracklet index + 1 (0 is the background of instance masks). Left out: poses the tracklet
    marks out of or behind the image (truncation state 2 or 3) and cuboids that do not reach the image.
    The 2D box and truncation come from the projected cuboid (`cuboid_image_box`), occlusion is the
    tracklet's; `moving` is speed > `moving_speed` when `speeds` (from `tracklet_speeds`) are given.
    """
    boxes = []
    for i, tr in enumerate(tracklets):
        if frame not in tr.frames:
            continue
        k = frame - tr.first_frame
        if int(tr.states[k, 3]) in (TRUNCATION_OUT_OF_IMAGE, TRUNCATION_BEHIND_IMAGE):
            continue
        dims = np.array([tr.l, tr.h, tr.w])
        projected = cuboid_image_box(tracklet_corners(tr.poses[k], dims, T_cam_velo), K, size)
        if projected is None:
            continue
        center, ry, _ = tracklet_to_camera(tr.poses[k], tr.h, T_cam_velo)
        box2d, truncation = projected
        speed = np.nan if speeds is None else speeds[i][k]
        moving = None if np.isnan(speed) else bool(speed > moving_speed)
        boxes.append(ObjectBox(tr.object_type, i + 1, center, dims, ry, box2d, 1.0, truncation, tr.occlusion(k),
                               moving))
    return boxes
