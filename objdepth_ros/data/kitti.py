"""Readers for the published KITTI file formats (raw drives and the object benchmark), written from the devkits.

Everything returns plain NumPy arrays or the shared `ObjectBox` records, in this project's conventions: the
camera frame of camera N is its *rectified* frame (x right, y down, z forward, origin at camera N's centre),
boxes have geometric centres and the proper R_y, timestamps are integer nanoseconds. Each reader raises
`KittiFormatError` naming the file and what is wrong in it, so a converter can report a broken drive by
name and move on.

Frames used below (KITTI devkit): velodyne x forward, y left, z up; IMU/GPS (OXTS) x forward, y left, z up;
camera 0 (unrectified) is the reference of `calib_velo_to_cam.txt`; `R_rect_00` rotates it into the rectified
reference frame; `P_rect_0N = K_N [I | t_N]` projects rectified-reference points into camera N's image, so
camera N's frame is the rectified reference shifted by `t_N = K_N^-1 P_rect_0N[:, 3]` (exact; pykitti keeps
only the x part).
"""

from __future__ import annotations

import calendar
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..geometry.angles import wrap_angle
from ..geometry.cuboid import BOX_CORNER_SIGNS, BOX_EDGES
from .frame import ObjectBox

EARTH_RADIUS = 6378137.0  # metres; the value pykitti and the KITTI devkit use for the Mercator projection
OXTS_FIELDS = (
    "lat", "lon", "alt", "roll", "pitch", "yaw", "vn", "ve", "vf", "vl", "vu", "ax", "ay", "az", "af", "al", "au",
    "wx", "wy", "wz", "wf", "wl", "wu", "pos_accuracy", "vel_accuracy", "navstat", "numsats", "posmode", "velmode",
    "orimode",
)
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


class KittiFormatError(ValueError):
    """A KITTI file is missing or malformed; the message names the file and the problem."""

    def __init__(self, path: Path | str, problem: str):
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


# ----------------------------------------------------------------------------------------------- calibration


def read_calib_file(path: Path | str) -> dict[str, np.ndarray | str]:
    """`key: values` lines of a KITTI calibration file; numeric values as float64 arrays, others as text."""
    path = Path(path)
    text = _read_text(path)
    data: dict[str, np.ndarray | str] = {}
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise KittiFormatError(path, f"line {number} is not 'key: values': {line[:60]!r}")
        try:
            data[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            data[key.strip()] = value.strip()  # calib_time and other dates
    return data


def _matrix(data: dict, key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    if key not in data:
        raise KittiFormatError(path, f"missing key {key!r}")
    value = data[key]
    if not isinstance(value, np.ndarray) or value.size != shape[0] * shape[1]:
        got = value.size if isinstance(value, np.ndarray) else repr(value)
        raise KittiFormatError(path, f"{key} needs {shape[0] * shape[1]} numbers ({shape[0]}x{shape[1]}), got {got}")
    if not np.all(np.isfinite(value)):
        raise KittiFormatError(path, f"{key} has non-finite values")
    return value.reshape(shape)


def read_rigid_calib(path: Path | str) -> np.ndarray:
    """4x4 transform [R | T] of `calib_velo_to_cam.txt` / `calib_imu_to_velo.txt` (maps source to target)."""
    path = Path(path)
    data = read_calib_file(path)
    T = np.eye(4)
    T[:3, :3] = _matrix(data, "R", (3, 3), path)
    T[:3, 3] = _matrix(data, "T", (3, 1), path)[:, 0]
    return T


def nearest_rigid(T: np.ndarray) -> np.ndarray:
    """The rigid transform closest to T (rotation projected onto SO(3) by SVD), for pose chains.

    KITTI prints rotations with 7 digits, so they are orthonormal only to ~1e-6; camera poses built through
    them must stay proper SE(3).
    """
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1.0, 1.0, -1.0]) @ Vt
    out = np.eye(4)
    out[:3, :3] = R
    out[:3, 3] = T[:3, 3]
    return out


@dataclass
class RawCalibration:
    """The calibration of one KITTI raw recording day (the three `calib_*.txt` of `YYYY_MM_DD/`)."""

    P_rect: dict[int, np.ndarray]  # camera -> (3, 4) P_rect_0N
    S_rect: dict[int, tuple[int, int]]  # camera -> rectified image (width, height)
    R_rect_00: np.ndarray  # (3, 3)
    T_cam0_velo: np.ndarray  # (4, 4) velodyne -> unrectified camera 0, as printed
    T_velo_imu: np.ndarray  # (4, 4) IMU -> velodyne, as printed

    def K(self, camera: int) -> np.ndarray:
        """Intrinsics (3, 3) of camera N's rectified image."""
        return self._P(camera)[:, :3].copy()

    def rect_to_camera(self, camera: int) -> np.ndarray:
        """4x4 translation from the rectified reference frame to camera N's frame: t_N = K^-1 P_rect[:, 3]."""
        P = self._P(camera)
        T = np.eye(4)
        T[:3, 3] = np.linalg.solve(P[:, :3], P[:, 3])
        return T

    def T_cam_velo(self, camera: int) -> np.ndarray:
        """4x4 velodyne -> camera N, from the printed matrices (used for lidar points and boxes)."""
        R = np.eye(4)
        R[:3, :3] = self.R_rect_00
        return self.rect_to_camera(camera) @ R @ self.T_cam0_velo

    def P_velo_to_image(self, camera: int) -> np.ndarray:
        """3x4 projection of velodyne points into camera N's image, as Monodepth2's generate_depth_map."""
        R = np.eye(4)
        R[:3, :3] = self.R_rect_00
        return self._P(camera) @ R @ self.T_cam0_velo

    def T_cam_imu(self, camera: int) -> np.ndarray:
        """Rigid 4x4 IMU -> camera N (imu -> velo -> cam chain, rotation made exactly orthonormal)."""
        return nearest_rigid(self.T_cam_velo(camera) @ self.T_velo_imu)

    def _P(self, camera: int) -> np.ndarray:
        if camera not in self.P_rect:
            raise KeyError(f"calibration has no P_rect_0{camera}; cameras present: {sorted(self.P_rect)}")
        return self.P_rect[camera]


def read_raw_calibration(date_dir: Path | str) -> RawCalibration:
    """Read `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt` and `calib_imu_to_velo.txt` of a recording day."""
    date_dir = Path(date_dir)
    cam_path = date_dir / "calib_cam_to_cam.txt"
    cam = read_calib_file(cam_path)
    P_rect, S_rect = {}, {}
    for n in range(4):
        if f"P_rect_0{n}" not in cam:
            continue
        P_rect[n] = _matrix(cam, f"P_rect_0{n}", (3, 4), cam_path)
        w, h = _matrix(cam, f"S_rect_0{n}", (1, 2), cam_path)[0]
        if w <= 0 or h <= 0 or w != int(w) or h != int(h):
            raise KittiFormatError(cam_path, f"S_rect_0{n} must be two positive integers, got {w} {h}")
        S_rect[n] = (int(w), int(h))
        if abs(np.linalg.det(P_rect[n][:, :3])) < 1e-9:
            raise KittiFormatError(cam_path, f"P_rect_0{n} has a singular 3x3 part")
    if not P_rect:
        raise KittiFormatError(cam_path, "no P_rect_0N entries")
    return RawCalibration(
        P_rect=P_rect,
        S_rect=S_rect,
        R_rect_00=_matrix(cam, "R_rect_00", (3, 3), cam_path),
        T_cam0_velo=read_rigid_calib(date_dir / "calib_velo_to_cam.txt"),
        T_velo_imu=read_rigid_calib(date_dir / "calib_imu_to_velo.txt"),
    )


# ------------------------------------------------------------------------------------------------ timestamps

_STAMP = re.compile(r"^(\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2})(?:\.(\d{1,9}))?$")


def parse_timestamp(text: str) -> int:
    """Nanoseconds since the Unix epoch of a KITTI stamp `2011-09-26 13:02:25.961661696` (treated as UTC).

    Exact integer arithmetic: the 9 fractional digits are kept (float seconds would lose the last ones).
    """
    m = _STAMP.match(text.strip())
    if not m:
        raise ValueError(f"not a KITTI timestamp 'YYYY-MM-DD HH:MM:SS.fffffffff': {text.strip()[:40]!r}")
    seconds = calendar.timegm(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S").timetuple())
    fraction = int((m.group(2) or "0").ljust(9, "0"))
    return seconds * 1_000_000_000 + fraction


def format_timestamp(stamp_ns: int) -> str:
    """KITTI stamp text (UTC, 9 fractional digits) of integer nanoseconds; inverse of `parse_timestamp`."""
    seconds, fraction = divmod(int(stamp_ns), 1_000_000_000)
    return datetime.fromtimestamp(seconds, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S") + f".{fraction:09d}"


def read_timestamps(path: Path | str) -> np.ndarray:
    """Integer nanosecond stamps (int64) of a `timestamps.txt`, one per non-empty line."""
    path = Path(path)
    stamps = []
    for number, line in enumerate(_read_text(path).splitlines(), 1):
        if not line.strip():
            continue
        try:
            stamps.append(parse_timestamp(line))
        except ValueError as exc:
            raise KittiFormatError(path, f"line {number}: {exc}") from None
    return np.array(stamps, dtype=np.int64)


# ------------------------------------------------------------------------------------------------------ OXTS


def read_oxts(path: Path | str) -> np.ndarray:
    """The 30 values of one `oxts/data/*.txt` packet (float64; see `OXTS_FIELDS` for their order)."""
    path = Path(path)
    fields = _read_text(path).split()
    if len(fields) != len(OXTS_FIELDS):
        raise KittiFormatError(path, f"an OXTS packet has {len(OXTS_FIELDS)} values, found {len(fields)}")
    try:
        values = np.array([float(v) for v in fields], dtype=np.float64)
    except ValueError as exc:
        raise KittiFormatError(path, f"non-numeric OXTS value ({exc})") from None
    if not np.all(np.isfinite(values[:6])):
        raise KittiFormatError(path, "lat/lon/alt/roll/pitch/yaw must be finite")
    return values


def _rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def _mercator(lat: float, lon: float, scale: float) -> tuple[float, float]:
    x = scale * lon * math.pi * EARTH_RADIUS / 180.0
    y = scale * EARTH_RADIUS * math.log(math.tan((90.0 + lat) * math.pi / 360.0))
    return x, y


def oxts_poses(packets: np.ndarray) -> np.ndarray:
    """IMU poses T_w_imu (N, 4, 4) from OXTS packets (N, >=6), pykitti's method.

    Mercator projection with scale cos(lat of the first packet); w is East-North-Up with its origin at the
    first packet's position; R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    packets = np.atleast_2d(np.asarray(packets, dtype=np.float64))
    scale = math.cos(packets[0, 0] * math.pi / 180.0)
    origin = None
    poses = np.tile(np.eye(4), (len(packets), 1, 1))
    for i, (lat, lon, alt, roll, pitch, yaw) in enumerate(packets[:, :6]):
        t = np.array([*_mercator(lat, lon, scale), alt])
        if origin is None:
            origin = t
        poses[i, :3, :3] = _rotation_rpy(roll, pitch, yaw)
        poses[i, :3, 3] = t - origin
    return poses


def oxts_from_poses(T_w_imu: np.ndarray, lat0: float, lon0: float, alt0: float) -> np.ndarray:
    """Inverse of `oxts_poses`: (N, 6) lat, lon, alt, roll, pitch, yaw of poses in an ENU frame whose origin
    is at (lat0, lon0, alt0). The first pose should sit at that origin for an exact round trip, because
    `oxts_poses` measures from the first packet."""
    scale = math.cos(lat0 * math.pi / 180.0)
    ox, oy = _mercator(lat0, lon0, scale)
    out = np.zeros((len(T_w_imu), 6))
    for i, T in enumerate(np.asarray(T_w_imu, dtype=np.float64)):
        x, y, z = T[:3, 3] + np.array([ox, oy, alt0])
        lon = x * 180.0 / (scale * math.pi * EARTH_RADIUS)
        lat = 360.0 / math.pi * math.atan(math.exp(y / (scale * EARTH_RADIUS))) - 90.0
        R = T[:3, :3]
        pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
        out[i] = lat, lon, z, roll, pitch, yaw
    return out


def camera_odometry(T_w_imu: np.ndarray, T_cam_imu: np.ndarray) -> np.ndarray:
    """Camera poses T_odom_camera (N, 4, 4) with `odom` = the camera frame at the first pose given.

    T_w_cam = T_w_imu T_cam_imu^-1, then T_odom_cam(i) = T_w_cam(0)^-1 T_w_cam(i).
    """
    T_imu_cam = np.linalg.inv(T_cam_imu)
    T_w_cam = np.asarray(T_w_imu) @ T_imu_cam
    return np.linalg.inv(T_w_cam[0]) @ T_w_cam


# ------------------------------------------------------------------------------------------------- velodyne


def read_velodyne(path: Path | str) -> np.ndarray:
    """Velodyne scan (N, 4) float32: x, y, z (metres, velodyne frame), reflectance."""
    path = Path(path)
    if not path.is_file():
        raise KittiFormatError(path, "file is missing")
    raw = np.fromfile(path, dtype=np.float32)
    if raw.size % 4:
        raise KittiFormatError(path, f"size {raw.size * 4} bytes is not a whole number of 16-byte points")
    return raw.reshape(-1, 4)


def lidar_depth_map(
    points: np.ndarray,
    P_velo_to_image: np.ndarray,
    size: tuple[int, int],
    velodyne_depth: bool = False,
    eigen_pixel_shift: bool = True,
) -> np.ndarray:
    """Sparse depth (H, W) float32, NaN where no point lands: Monodepth2's `generate_depth_map` protocol.

    Points with velodyne x < 0 are dropped, the rest projected with `P_velo_to_image`; pixel indices are
    `round(u) - 1, round(v) - 1` when `eigen_pixel_shift` (the KITTI MATLAB convention that the Eigen ground
    truth follows), `round(u), round(v)` otherwise; the nearest point wins a pixel. The value is the camera z
    (this project's convention) or, with `velodyne_depth`, the velodyne x that Monodepth2's exported
    `gt_depths.npz` holds (`vel_depth=True`). Deviations from Monodepth2: points behind the camera plane
    (z <= 0) are dropped instead of being projected through the centre, and duplicates are resolved per
    pixel exactly (Monodepth2's `sub2ind` also merges the last column of a row with the first of the next,
    nianticlabs/monodepth2#506).
    """
    w, h = size
    pts = np.asarray(points, dtype=np.float64)[:, :3]
    pts = pts[pts[:, 0] >= 0]
    proj = pts @ P_velo_to_image[:, :3].T + P_velo_to_image[:, 3]
    z = proj[:, 2]
    front = z > 0
    proj, z, pts = proj[front], z[front], pts[front]
    value = pts[:, 0] if velodyne_depth else z
    shift = 1 if eigen_pixel_shift else 0
    col = np.round(proj[:, 0] / z) - shift
    row = np.round(proj[:, 1] / z) - shift
    inside = (col >= 0) & (row >= 0) & (col < w) & (row < h)
    index = row[inside].astype(np.int64) * w + col[inside].astype(np.int64)
    value = value[inside]
    order = np.lexsort((value, index))  # by pixel, nearest first
    index, value = index[order], value[order]
    first = np.ones(len(index), dtype=bool)
    first[1:] = index[1:] != index[:-1]
    depth = np.full(h * w, np.nan, dtype=np.float32)
    depth[index[first]] = value[first]
    return depth.reshape(h, w)


# ------------------------------------------------------------------------------------------------- tracklets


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
        root = ET.fromstring(_read_text(path))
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
    return _rotation_rpy(float(pose[3]), float(pose[4]), float(pose[5]))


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


# ------------------------------------------------------------------------------------- KITTI object benchmark


def read_object_calib(path: Path | str) -> dict[str, np.ndarray]:
    """An object-benchmark `calib/NNNNNN.txt`: P0..P3 (3, 4), R0_rect (3, 3), Tr_velo_to_cam, Tr_imu_to_velo."""
    path = Path(path)
    data = read_calib_file(path)
    out = {f"P{n}": _matrix(data, f"P{n}", (3, 4), path) for n in range(4) if f"P{n}" in data}
    if "P2" not in out:
        raise KittiFormatError(path, "missing key 'P2'")
    if "R0_rect" in data:
        out["R0_rect"] = _matrix(data, "R0_rect", (3, 3), path)
    for key in ("Tr_velo_to_cam", "Tr_imu_to_velo"):
        if key in data:
            out[key] = _matrix(data, key, (3, 4), path)
    return out


def camera_offset(P: np.ndarray) -> np.ndarray:
    """t = K^-1 P[:, 3]: where camera N sits in the rectified reference frame (labels live in the latter)."""
    return np.linalg.solve(P[:, :3], P[:, 3])


def parse_label_line(line: str, offset: np.ndarray | None = None, track_id: int = 0) -> ObjectBox:
    """One `label_2` line (15 fields, a 16th score for results) as an ObjectBox.

    KITTI dimensions are h, w, l and the location is the bottom-face centre in the rectified reference
    frame; the box gets size (l, h, w) and its geometric centre `location - [0, h/2, 0] - offset`, i.e. in
    the frame of the camera whose offset (`camera_offset(P2)` for image_2) is given. DontCare lines keep
    their sentinel numbers (dims -1, location -1000); only their class and 2D box mean anything.
    """
    fields = line.split()
    if len(fields) not in (15, 16):
        raise ValueError(f"a KITTI label line has 15 or 16 fields, got {len(fields)}: {line.strip()[:60]!r}")
    try:
        v = [float(x) for x in fields[1:]]
    except ValueError:
        raise ValueError(f"non-numeric field in label line {line.strip()[:60]!r}") from None
    h, w, l = v[7:10]
    location = np.array(v[10:13])
    offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
    center = location - np.array([0.0, h / 2.0, 0.0]) - offset
    score = v[14] if len(v) == 15 else 1.0
    return ObjectBox(fields[0], track_id, center, np.array([l, h, w]), v[13], np.array(v[3:7]), score,
                     truncation=v[0], occlusion=int(v[1]))


def format_label_line(box: ObjectBox, offset: np.ndarray | None = None, with_score: bool = False) -> str:
    """The `label_2` line of an ObjectBox (inverse of `parse_label_line`); alpha recomputed in that frame."""
    offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=np.float64)
    l, h, w = (float(x) for x in box.size)
    location = np.asarray(box.center, dtype=np.float64) + np.array([0.0, h / 2.0, 0.0]) + offset
    alpha = float(wrap_angle(box.rotation_y - math.atan2(location[0], location[2])))
    fields = [box.class_name, f"{box.truncation:.2f}", str(int(box.occlusion)), f"{alpha:.2f}",
              *(f"{x:.2f}" for x in box.box2d), f"{h:.2f}", f"{w:.2f}", f"{l:.2f}",
              *(f"{x:.2f}" for x in location), f"{box.rotation_y:.2f}"]
    if with_score:
        fields.append(f"{box.score:.4f}")
    return " ".join(fields)


def read_label_file(path: Path | str, offset: np.ndarray | None = None) -> list[ObjectBox]:
    """All boxes of a `label_2/NNNNNN.txt`; track ids are the 1-based line numbers (no tracks in this data)."""
    path = Path(path)
    boxes = []
    for number, line in enumerate(_read_text(path).splitlines(), 1):
        if line.strip():
            try:
                boxes.append(parse_label_line(line, offset, track_id=number))
            except ValueError as exc:
                raise KittiFormatError(path, f"line {number}: {exc}") from None
    return boxes


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise KittiFormatError(path, "file is missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KittiFormatError(path, f"cannot be read as text ({exc})") from None
