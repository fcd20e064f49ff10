"""Write a drive (e.g. the synthetic world's) in the KITTI raw layout, so KITTI tools read it.

Layout written under ROOT (what `kitti_convert` and pykitti read):

    YYYY_MM_DD/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
    YYYY_MM_DD/YYYY_MM_DD_drive_NNNN_sync/
        image_02/data/%010d.png, image_02/timestamps.txt      rectified RGB images of camera 2
        instances_02/data/%010d.png                           16-bit track ids (not KITTI: a documented extra)
        velodyne_points/data/%010d.bin, timestamps*.txt       simulated 64-beam scans, N x 4 float32
        oxts/data/%010d.txt, oxts/timestamps.txt              30-value OXTS packets (lat/lon/alt, roll/pitch/yaw, ...)
        tracklet_labels.xml                                   boxes in the velodyne frame (boost serialization)

The frames' camera is camera 2: P_rect_02 = K [I | t_2] with KITTI's published metric offset t_2, and the
lidar and IMU are mounted as in KITTI's published 2011_09_26 calibration (R_rect_00, velo->cam, imu->velo).
The simulated lidar fires KITTI-like beams (elevations +2 to -24.8 deg, configurable counts); each return
is the camera-visible surface in the beam's direction, taken exactly at a pixel centre of the frame's depth
(sampled from the camera centre, 0.27 m from the lidar: the lidar's own occlusions are not modelled), so
`kitti2mcap` reproduces the rendered depth at every lidar pixel. OXTS poses put the IMU level at the
origin (lat/lon `origin`) at frame 0. Everything is written into a hidden folder renamed into place at the
end: a drive appears complete or not at all.
"""

from __future__ import annotations

import itertools
import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..atomic import write_bytes
from ..geometry.cuboid import rotation_y
from ..geometry.se3 import matrix_to_axis_angle
from ..records import Frame
from ..synth.world import SynthConfig, SynthWorld
from .calib import format_timestamp, read_raw_calibration
from .labels import camera_offset
from .oxts import oxts_from_poses
from .tracklets import MOTION_WINDOW, TRACKLET_POSE_FIELDS, camera_to_tracklet

# KITTI's published calibration of 2011_09_26 (the day of most Eigen test drives), as printed.
KITTI_R_RECT_00 = ("9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 "
                   "7.402527e-03 4.351614e-03 9.999631e-01")
KITTI_P_RECT = {
    0: "7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 "
       "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00",
    1: "7.215377e+02 0.000000e+00 6.095593e+02 -3.875744e+02 0.000000e+00 7.215377e+02 1.728540e+02 "
       "0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00",
    2: "7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 "
       "2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03",
    3: "7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 "
       "2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03",
}
KITTI_VELO_TO_CAM = ("R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 "
                     "9.998621e-01 7.523790e-03 1.480755e-02\nT: -4.069766e-03 -7.631618e-02 -2.717806e-01\n"
                     "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")
KITTI_IMU_TO_VELO = ("R: 9.999976e-01 7.553071e-04 -2.035826e-03 -7.854027e-04 9.998898e-01 -1.482298e-02 "
                     "2.024406e-03 1.482454e-02 9.998881e-01\nT: -8.086759e-01 3.195559e-01 -7.997231e-01\n")
ORIGIN = (49.011212804408, 8.4228850417969, 112.83492279053)  # lat, lon, alt of a KITTI drive start (Karlsruhe)
GRAVITY = 9.81


@dataclass
class LidarConfig:
    """The simulated velodyne: an HDL-64E-like pattern, coarser by default so scans stay small."""

    beams: int = 64  # the first half spans `upper_deg`, the rest `lower_deg` (the HDL-64E's two laser blocks)
    azimuth_steps: int = 2000  # firings per revolution (HDL-64E at 10 Hz: about 4500, 0.08 deg)
    upper_deg: tuple[float, float] = (2.0, -8.33)
    lower_deg: tuple[float, float] = (-8.83, -24.8)
    max_range_m: float = 120.0

    def directions(self) -> np.ndarray:
        """Unit beam directions (beams * azimuth_steps, 3) in the velodyne frame (x forward, y left, z up)."""
        if self.beams < 1 or self.azimuth_steps < 1:
            raise ValueError(f"lidar needs beams >= 1 and azimuth_steps >= 1, got {self.beams}, {self.azimuth_steps}")
        upper = self.beams // 2
        elevation = np.radians(np.concatenate([np.linspace(*self.upper_deg, upper),
                                               np.linspace(*self.lower_deg, self.beams - upper)]))
        azimuth = np.arange(self.azimuth_steps) * (2 * np.pi / self.azimuth_steps)
        el, az = np.meshgrid(elevation, azimuth, indexing="ij")
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)


def simulate_scan(depth: np.ndarray, image: np.ndarray, K: np.ndarray, T_cam_velo: np.ndarray,
                  lidar: LidarConfig) -> np.ndarray:
    """Velodyne points (N, 4) float32 (x, y, z, reflectance) of one frame from its camera depth.

    Each beam direction, seen from the camera, picks the nearest pixel centre; the return is that pixel's
    surface point depth * K^-1 (u, v, 1), moved into the velodyne frame. Sky (NaN), pixels out of view and
    returns beyond `max_range_m` give nothing; a pixel hit by several beams gives one point.
    """
    h, w = depth.shape
    d = lidar.directions() @ T_cam_velo[:3, :3].T
    d = d[d[:, 2] > 1e-6]
    col = np.round(K[0, 0] * d[:, 0] / d[:, 2] + K[0, 2])
    row = np.round(K[1, 1] * d[:, 1] / d[:, 2] + K[1, 2])
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    pixels = np.unique(row[inside].astype(np.int64) * w + col[inside].astype(np.int64))
    r, c = pixels // w, pixels % w
    z = depth[r, c].astype(np.float64)
    valid = np.isfinite(z) & (z > 0)
    r, c, z = r[valid], c[valid], z[valid]
    cam = np.stack([(c - K[0, 2]) / K[0, 0] * z, (r - K[1, 2]) / K[1, 1] * z, z], -1)
    T_velo_cam = np.linalg.inv(T_cam_velo)
    velo = cam @ T_velo_cam[:3, :3].T + T_velo_cam[:3, 3]
    keep = np.linalg.norm(velo, axis=1) <= lidar.max_range_m
    grey = image[r, c].astype(np.float64).mean(-1) / 255.0
    return np.concatenate([velo[keep], grey[keep, None]], 1).astype(np.float32)


def _numbers(values: Iterable[float]) -> str:
    return " ".join(repr(float(v)) for v in values)  # shortest text that reads back to the same float


def calibration_text(K: np.ndarray, size: tuple[int, int], calib_time: str) -> str:
    """`calib_cam_to_cam.txt` for cameras 0-3 sharing intrinsics K (rectified, undistorted) and KITTI's offsets.

    P_rect_0N = K [I | t_N], t_N = KITTI's metric offset of camera N (from its published P_rect_0N).
    """
    w, h = size
    lines = [f"calib_time: {calib_time}", "corner_dist: 9.950000e-02"]
    for n, printed in KITTI_P_RECT.items():
        P = np.array([float(v) for v in printed.split()]).reshape(3, 4)
        t = camera_offset(P)
        lines += [f"S_0{n}: {w}.0 {h}.0", f"K_0{n}: {_numbers(K.ravel())}", f"D_0{n}: 0.0 0.0 0.0 0.0 0.0",
                  f"R_0{n}: 1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0", f"T_0{n}: {_numbers(t)}",
                  f"S_rect_0{n}: {w}.0 {h}.0",
                  f"R_rect_0{n}: " + (KITTI_R_RECT_00 if n == 0 else "1.0 0.0 0.0 0.0 1.0 0.0 0.0 0.0 1.0"),
                  f"P_rect_0{n}: {_numbers((K @ np.hstack([np.eye(3), t[:, None]])).ravel())}"]
    return "\n".join(lines) + "\n"


def _oxts_packets(T_w_imu: np.ndarray, stamps_ns: np.ndarray, origin: tuple[float, float, float]) -> np.ndarray:
    """(N, 30) OXTS packets: geodetic pose, velocities, specific force and rates from finite differences."""
    n = len(T_w_imu)
    out = np.zeros((n, 30))
    out[:, :6] = oxts_from_poses(T_w_imu, *origin)
    t = (stamps_ns - stamps_ns[0]) * 1e-9
    p = T_w_imu[:, :3, 3]
    v = np.gradient(p, t, axis=0) if n > 1 else np.zeros((n, 3))
    a = np.gradient(v, t, axis=0) if n > 1 else np.zeros((n, 3))
    R = T_w_imu[:, :3, :3]
    body_v = np.einsum("nji,nj->ni", R, v)
    force = np.einsum("nji,nj->ni", R, a + [0.0, 0.0, GRAVITY])
    rates = np.zeros((n, 3))
    if n > 1:
        step = np.einsum("nji,njk->nik", R[:-1], R[1:])  # R_k^T R_k+1: body-frame rotation per step
        rates[:-1] = matrix_to_axis_angle(step) / np.diff(t)[:, None]
        rates[-1] = rates[-2]
    out[:, 6], out[:, 7] = v[:, 1], v[:, 0]  # vn, ve (ENU: north = y, east = x)
    out[:, 8:11] = body_v  # vf, vl, vu
    out[:, 11:14] = force  # ax, ay, az
    out[:, 14:17] = force  # af, al, au
    out[:, 17:20] = rates  # wx, wy, wz
    out[:, 20:23] = rates  # wf, wl, wu
    out[:, 23:25] = 0.05, 0.02  # pos_accuracy, vel_accuracy
    out[:, 25:30] = 4, 10, 4, 4, 6  # navstat, numsats, posmode, velmode, orimode
    return out


def _oxts_line(packet: np.ndarray) -> str:
    return _numbers(packet[:25]) + " " + " ".join(str(int(x)) for x in packet[25:]) + "\n"


@dataclass
class _Track:
    object_type: str
    size: np.ndarray  # l, h, w
    poses: dict[int, np.ndarray]  # listed frame -> (6,) tracklet pose
    labels: dict[int, tuple[int, int]]  # listed frame -> (occlusion, truncation state)


def _hidden_pose(track: _Track, k: int, hidden: dict[int, np.ndarray], odom: dict[int, np.ndarray],
                 T_cam_velo: np.ndarray) -> np.ndarray:
    """Tracklet pose of a frame where the track is not listed: from its exact camera pose if known, else
    interpolated in odom between the listed frames around it."""
    if k in hidden:
        return camera_to_tracklet(hidden[k][:3, 3], hidden[k][:3, :3], float(track.size[1]), T_cam_velo)
    before = max(f for f in track.labels if f < k)
    after = min(f for f in track.labels if f > k)
    T_odom_velo = {f: odom[f] @ T_cam_velo for f in (before, after, k)}
    world = [T_odom_velo[f][:3, :3] @ track.poses[f][:3] + T_odom_velo[f][:3, 3] for f in (before, after)]
    s = (k - before) / (after - before)
    T_velo_odom = np.linalg.inv(T_odom_velo[k])
    p = T_velo_odom[:3, :3] @ ((1 - s) * world[0] + s * world[1]) + T_velo_odom[:3, 3]
    return np.concatenate([p, track.poses[before][3:]])


def _span(track: _Track, hidden: dict[int, np.ndarray]) -> range:
    """Frames of a tracklet: its listed span, widened by up to MOTION_WINDOW hidden frames with exact poses
    on each side so that readers can estimate its speed even when it is listed only once."""
    lo, hi = min(track.labels), max(track.labels)
    for _ in range(MOTION_WINDOW):
        lo -= (lo - 1) in hidden
        hi += (hi + 1) in hidden
    return range(lo, hi + 1)


def tracklets_xml(tracks: dict[int, _Track], hidden: dict[int, dict[int, np.ndarray]], odom: dict[int, np.ndarray],
                  T_cam_velo: np.ndarray) -> str:
    """`tracklet_labels.xml` with tracklet i holding track id i + 1 (ids without a track get no poses).

    Frames where a track is not listed (hidden, or the margins of `_span`) get truncation state 2 (out of
    image), which readers skip.
    """
    out = ['<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>', "<!DOCTYPE boost_serialization>",
           '<boost_serialization signature="serialization::archive" version="9">',
           '<tracklets class_id="0" tracking_level="0" version="0">']
    count = max(tracks, default=0)
    out += [f"\t<count>{count}</count>", "\t<item_version>1</item_version>"]
    first_pose = True
    for index in range(count):
        track = tracks.get(index + 1)
        known = hidden.get(index + 1, {})
        attrs = ' class_id="1" tracking_level="0" version="1"' if index == 0 else ""
        frames = _span(track, known) if track else range(0)
        l, h, w = (float(x) for x in track.size) if track else (1.0, 1.0, 1.0)
        out += [f"\t<item{attrs}>", f"\t\t<objectType>{track.object_type if track else 'Misc'}</objectType>",
                f"\t\t<h>{h!r}</h>", f"\t\t<w>{w!r}</w>", f"\t\t<l>{l!r}</l>",
                f"\t\t<first_frame>{frames.start}</first_frame>",
                "\t\t<poses" + (' class_id="2" tracking_level="0" version="0"' if index == 0 else "") + ">",
                f"\t\t\t<count>{len(frames)}</count>", "\t\t\t<item_version>2</item_version>"]
        for k in frames:
            if k in track.labels:
                pose, (occlusion, truncation), state = track.poses[k], track.labels[k], 2
            else:
                pose, occlusion, truncation, state = _hidden_pose(track, k, known, odom, T_cam_velo), -1, 2, 1
            values = [*(repr(float(x)) for x in pose), str(state), str(occlusion), "0", str(truncation), "-1",
                      "-1", "0", "0", "-1"]
            attrs = ' class_id="3" tracking_level="0" version="2"' if first_pose else ""
            first_pose = False
            out.append(f"\t\t\t<item{attrs}>")
            out += [f"\t\t\t\t<{name}>{value}</{name}>" for name, value in zip(TRACKLET_POSE_FIELDS, values)]
            out.append("\t\t\t</item>")
        out += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    out += ["</tracklets>", "</boost_serialization>"]
    return "\n".join(out) + "\n"


def write_kitti_raw(frames: Iterable[Frame], root: Path | str, date: str | None = None, drive: int = 1, *,
                    object_poses: Iterable[dict[int, np.ndarray]] | None = None, lidar: LidarConfig | None = None,
                    origin: tuple[float, float, float] = ORIGIN, overwrite: bool = False,
                    progress: bool = True, total: int | None = None) -> Path:
    """Write `frames` (camera 2 of one drive; each with depth and T_odom_camera) as a KITTI raw drive.

    `date` defaults to the UTC day of the first stamp; the drive folder is `<date>_drive_<NNNN>_sync`.
    `object_poses` optionally gives, per frame, track id -> exact 4x4 object-to-camera pose (KITTI object
    axes, geometric centre) of every object near the camera, listed or not: tracklets then keep the boxes'
    true tilt (so 2D boxes convert back exactly) and the exact poses of frames where an object is hidden.
    `total` (the number of frames, when known) is for the progress bar. Returns the drive folder.
    Refuses to replace an existing drive unless `overwrite`, and a date folder whose calibration differs
    (other intrinsics: use another date).
    """
    lidar = lidar or LidarConfig()
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise ValueError("write_kitti_raw needs at least one frame")
    date = date or format_timestamp(first.stamp_ns)[:10].replace("-", "_")
    if len(date) != 10 or not date.replace("_", "").isdigit():
        raise ValueError(f"date must look like 2011_09_26, got {date!r}")
    date_dir = Path(root) / date
    final = date_dir / f"{date}_drive_{drive:04d}_sync"
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final} exists; write with overwrite=True (objdepth synth: --force) to replace it")
    date_dir.mkdir(parents=True, exist_ok=True)
    K = np.asarray(first.K, dtype=np.float64)
    size = first.size
    calib_files = {"calib_cam_to_cam.txt": calibration_text(K, size, "09-Jan-2012 13:57:47"),
                   "calib_velo_to_cam.txt": "calib_time: 15-Mar-2012 11:37:16\n" + KITTI_VELO_TO_CAM,
                   "calib_imu_to_velo.txt": "calib_time: 25-May-2012 16:47:16\n" + KITTI_IMU_TO_VELO}
    for name, text in calib_files.items():
        if (date_dir / name).exists() and (date_dir / name).read_text() != text:
            raise ValueError(f"{date_dir / name} holds another calibration (other intrinsics or image size); "
                             "KITTI keeps one calibration per day: write this drive under another date "
                             "(objdepth synth: --date)")
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.partial-", dir=date_dir))
    try:
        for name, text in calib_files.items():
            (tmp / name).write_text(text)
        calib = read_raw_calibration(tmp)  # the matrices exactly as readers will parse them
        T_cam_velo = calib.T_cam_velo(2)
        for sub in ("image_02/data", "velodyne_points/data", "oxts/data"):
            (tmp / sub).mkdir(parents=True)
        poses_iter: Iterator[dict[int, np.ndarray]] = iter(object_poses) if object_poses is not None else None
        stamps, odom, tracks, hidden = [], {}, {}, {}
        with_instances = first.instances is not None
        with_objects = False  # KITTI drives without labels have no tracklet_labels.xml
        for k, frame in enumerate(tqdm(itertools.chain([first], frames), desc=f"kitti-raw {final.name}",
                                       unit="frame", total=total, disable=not progress)):
            exact = next(poses_iter) if poses_iter is not None else {}
            _check_frame(frame, k, K, size, with_instances)
            stem = f"{k:010d}"
            cv2.imwrite(str(tmp / "image_02" / "data" / f"{stem}.png"), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
            if with_instances:
                (tmp / "instances_02" / "data").mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(tmp / "instances_02" / "data" / f"{stem}.png"), frame.instances.astype(np.uint16))
            simulate_scan(frame.depth, frame.image, K, T_cam_velo, lidar).tofile(
                tmp / "velodyne_points" / "data" / f"{stem}.bin")
            stamps.append(int(frame.stamp_ns))
            odom[k] = np.asarray(frame.T_odom_camera, dtype=np.float64)
            _add_objects(tracks, hidden, k, frame, exact, T_cam_velo)
            with_objects |= frame.objects is not None
        stamps = np.array(stamps, dtype=np.int64)
        if np.any(np.diff(stamps) <= 0):
            raise ValueError("frame stamps must increase strictly")
        T_odom = np.stack([odom[k] for k in range(len(stamps))])
        T_cam_imu = calib.T_cam_imu(2)
        T_w_odom = np.linalg.inv(T_odom[0] @ T_cam_imu)  # the IMU at frame 0: at the origin, level, heading east
        packets = _oxts_packets(T_w_odom @ T_odom @ T_cam_imu, stamps, origin)
        for k, packet in enumerate(packets):
            (tmp / "oxts" / "data" / f"{k:010d}.txt").write_text(_oxts_line(packet))
        stamp_text = "".join(format_timestamp(s) + "\n" for s in stamps)
        (tmp / "image_02" / "timestamps.txt").write_text(stamp_text)
        (tmp / "oxts" / "timestamps.txt").write_text(stamp_text)
        (tmp / "velodyne_points" / "timestamps.txt").write_text(stamp_text)
        half_turn = 50_000_000  # a 10 Hz scan starts and ends half a revolution around the forward firing
        for name, offset in (("timestamps_start.txt", -half_turn), ("timestamps_end.txt", half_turn)):
            (tmp / "velodyne_points" / name).write_text("".join(format_timestamp(s + offset) + "\n"
                                                                for s in stamps))
        if with_objects:
            (tmp / "tracklet_labels.xml").write_text(tracklets_xml(tracks, hidden, odom, T_cam_velo))
        for name, text in calib_files.items():
            if not (date_dir / name).exists():
                write_bytes(date_dir / name, text.encode())
            (tmp / name).unlink()
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final


def _check_frame(frame: Frame, k: int, K: np.ndarray, size: tuple[int, int], with_instances: bool) -> None:
    if frame.image.ndim != 3 or frame.image.shape[2] != 3 or frame.image.dtype != np.uint8:
        raise ValueError(f"frame {k}: image must be (H, W, 3) uint8 RGB, got {frame.image.shape} {frame.image.dtype}")
    if frame.size != size or not np.array_equal(np.asarray(frame.K, dtype=np.float64), K):
        raise ValueError(f"frame {k}: image size or K differs from frame 0; a KITTI drive has one camera calibration")
    if frame.depth is None or frame.T_odom_camera is None:
        raise ValueError(f"frame {k}: depth (for the simulated lidar) and T_odom_camera (for OXTS) are required")
    if (frame.instances is not None) != with_instances:
        raise ValueError(f"frame {k}: instances must be given for every frame or for none")


def _add_objects(tracks: dict[int, _Track], hidden: dict[int, dict[int, np.ndarray]], k: int, frame: Frame,
                 exact: dict[int, np.ndarray], T_cam_velo: np.ndarray) -> None:
    """Record frame k's listed boxes per track id, and the exact poses of the known objects not listed."""
    listed = set()
    for box in frame.objects or []:
        tid = int(box.track_id)
        if tid < 1:
            raise ValueError(f"frame {k}: track id {tid}; KITTI tracklets need ids >= 1")
        R = exact[tid][:3, :3] if tid in exact else rotation_y(box.rotation_y)
        track = tracks.setdefault(tid, _Track(box.class_name, np.asarray(box.size, dtype=np.float64), {}, {}))
        track.poses[k] = camera_to_tracklet(box.center, R, float(track.size[1]), T_cam_velo)
        occlusion = int(box.occlusion) if int(box.occlusion) in (0, 1, 2) else -1
        track.labels[k] = (occlusion, 1 if box.truncation > 0 else 0)
        listed.add(tid)
    for tid, T in exact.items():
        if tid not in listed:
            hidden.setdefault(tid, {})[k] = np.asarray(T, dtype=np.float64)


def write_synth_kitti_raw(config: SynthConfig, seed: int, root: Path | str, date: str | None = None, drive: int = 1, *,
                          lidar: LidarConfig | None = None, overwrite: bool = False, progress: bool = True) -> Path:
    """Render a synthetic drive (`synth.world`) straight into the KITTI raw layout, with exact object poses."""
    world = SynthWorld(config, seed)

    def poses() -> Iterator[dict[int, np.ndarray]]:
        for k in range(len(world)):
            truth = world.truth(k)
            yield {int(t): T for t, T in zip(truth.track_ids, truth.T_camera_objects)}

    frames = (world.render(k) for k in range(len(world)))
    return write_kitti_raw(frames, root, date, drive, object_poses=poses(), lidar=lidar, overwrite=overwrite,
                           progress=progress, total=len(world))
