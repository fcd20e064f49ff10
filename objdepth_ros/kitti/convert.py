"""KITTI raw drives to bags of the project's schema, and the KITTI object benchmark as `Frame`s.

A raw drive `ROOT/YYYY_MM_DD/YYYY_MM_DD_drive_NNNN_sync/` becomes one bag per colour camera, named
`<drive>` for camera 2 (left) and `<drive>_image_03` for camera 3 (right), the names `objdepth eval --split`
looks for, holding per frame: the rectified image, CameraInfo from P_rect_0N,
ground-truth depth from the velodyne scan (Monodepth2's Eigen protocol, `lidar_depth_map`), 3D boxes
from `tracklet_labels.xml` in the camera frame (when the drive has tracklets), the camera pose from OXTS
(`odom` = the camera frame at the drive's frame 0, whatever frames are selected) and, when the drive has
the side folder `instances_0N/data/%010d.png` (16-bit track ids; KITTI has none, the synthetic writer
makes one), instance masks. Every file a drive needs is checked before its bag is opened, and the bag is
written atomically, so a broken drive is reported by name and never leaves a partial bag.

Fragments. The public copies of KITTI that people have are often a drive's images, velodyne scans and the
day's calibration without `oxts/` and/or without `image_0N/timestamps.txt`. Such a drive still converts
(`RawDrive.missing` says what it lacks, `DriveOutcome.warning` what that costs): without `oxts/` the bag
has no `/gt/odom` (no odometry ground truth; training windows are then chosen by image change instead of
`data.min_translation`) and tracklets get no moving flag; without the stamps, frames are stamped at
KITTI's nominal 10 Hz from the day's midnight UTC (frame i at i x 0.1 s, so sub-ranges of one drive
share stamps). The frames then are those the image and velodyne files number (lowest to highest), so a
missing scan or image inside that range is still named. An `oxts/` folder
that exists but holds no packets, or stamps that do not match the frames, are broken drives, not
fragments, and fail as before.
"""

from __future__ import annotations

import calendar
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..bag.writer import BagWriter
from ..records import Frame
from .calib import RawCalibration, read_raw_calibration, read_timestamps
from .files import KittiFormatError
from .labels import camera_offset, read_label_file, read_object_calib
from .lidar import lidar_depth_map, read_velodyne
from .oxts import camera_odometry, oxts_poses, read_oxts
from .splits import read_split
from .tracklets import Tracklet, read_tracklets, tracklet_boxes, tracklet_speeds

COLOUR_CAMERAS = (2, 3)
CAMERA_FRAME_IDS = {2: "camera_color_left", 3: "camera_color_right"}  # kitti2bag / kitti2mcap names
_DATE = re.compile(r"^\d{4}_\d{2}_\d{2}$")
_NUMBERED = re.compile(r"^(\d{10})\.(png|bin)$")
NOMINAL_PERIOD_NS = 100_000_000  # KITTI's camera and lidar run at 10 Hz: the stamps of a drive without them


@dataclass(frozen=True, order=True)
class DriveRef:
    """One raw drive: its recording day and folder name (`2011_09_26`, `2011_09_26_drive_0002_sync`)."""

    date: str
    name: str

    @property
    def key(self) -> str:
        """The drive as split files name it: `2011_09_26/2011_09_26_drive_0002_sync`."""
        return f"{self.date}/{self.name}"

    def bag_name(self, camera: int) -> str:
        """`<drive>` for camera 2, `<drive>_image_03` for camera 3 (kitti_splits.split_key's rule)."""
        return self.name if camera == 2 else f"{self.name}_image_0{camera}"


def find_drives(root: Path | str) -> list[DriveRef]:
    """All `YYYY_MM_DD/*_sync` drive folders under a KITTI raw root, sorted."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"KITTI raw root {root} is not a folder (expected ROOT/YYYY_MM_DD/<drive>_sync/)")
    return sorted(DriveRef(d.parent.name, d.name) for d in root.glob("*/*_sync")
                  if d.is_dir() and _DATE.match(d.parent.name))


def parse_drive_name(text: str) -> DriveRef:
    """A drive given as `2011_09_26/2011_09_26_drive_0002_sync`, `2011_09_26_drive_0002_sync` or
    `2011_09_26_drive_0002`."""
    name = text.strip().strip("/").split("/")[-1]
    if not name.endswith("_sync"):
        name += "_sync"
    date = name[:10]
    if not _DATE.match(date):
        raise ValueError(f"not a KITTI raw drive name: {text!r} (expected e.g. 2011_09_26_drive_0002_sync)")
    return DriveRef(date, name)


def raw_split_selection(path: Path | str) -> dict[DriveRef, dict[int, set[int]]]:
    """Frames a split file selects (`kitti_splits.read_split`): drive -> camera -> frame indices.

    Every entry must name a raw drive, `YYYY_MM_DD/<drive>_sync` (Monodepth2's format:
    `../shared/data/kitti_splits/`); FRAME with or without leading zeros, SIDE `l` (image_02) or `r` (image_03).
    """
    selection: dict[DriveRef, dict[int, set[int]]] = {}
    for e in read_split(path):
        try:
            if "/" not in e.folder:
                raise ValueError
            ref = parse_drive_name(e.folder)
        except ValueError:
            raise ValueError(f"{path}: line {e.line} is not 'YYYY_MM_DD/<drive>_sync FRAME l|r': "
                             f"'{e.folder} {e.frame} {e.side}' (odometry splits such as '9 0 l' name odometry "
                             "sequences, not raw drives)") from None
        selection.setdefault(ref, {}).setdefault(e.camera, set()).add(e.frame)
    return selection


@dataclass
class RawDrive:
    """A raw drive whose calibration, stamps, poses and tracklets have been read and checked."""

    ref: DriveRef
    path: Path
    calib: RawCalibration
    stamps: dict[int, np.ndarray]  # camera -> (N,) int64 ns (nominal 10 Hz where the drive has none)
    T_w_imu: np.ndarray | None  # (N, 4, 4), ENU with the origin at frame 0; None: the drive has no oxts/
    tracklets: list[Tracklet] | None  # None: the drive has no tracklet_labels.xml
    num_frames: int = 0  # frames are numbered first_frame..num_frames - 1
    first_frame: int = 0  # 0, or a fragment's lowest file number (a sub-range keeps the drive's numbers)
    missing: tuple[str, ...] = ()  # drive-relative paths a fragment lacks: "oxts/", "image_02/timestamps.txt"

    @property
    def has_odometry(self) -> bool:
        return self.T_w_imu is not None

    def image_path(self, camera: int, frame: int) -> Path:
        return self.path / f"image_0{camera}" / "data" / f"{frame:010d}.png"

    def velodyne_path(self, frame: int) -> Path:
        return self.path / "velodyne_points" / "data" / f"{frame:010d}.bin"

    def instances_path(self, camera: int, frame: int) -> Path:
        return self.path / f"instances_0{camera}" / "data" / f"{frame:010d}.png"

    def has_instances(self, camera: int) -> bool:
        return (self.path / f"instances_0{camera}" / "data").is_dir()


def _frame_numbers(folder: Path) -> list[int]:
    """The `%010d.png|bin` numbers in `folder`; other names are not frames and are ignored."""
    return [int(m.group(1)) for f in folder.iterdir() if (m := _NUMBERED.match(f.name))] if folder.is_dir() else []


def _nominal_stamps(date: str, n: int) -> np.ndarray:
    """Stamps of a drive without timestamps.txt: 10 Hz from the recording day's midnight UTC (int64 ns).

    The day keeps bags of different days apart in time, and a stamp of 0 reads as "unset" to ROS tools."""
    year, month, day = (int(x) for x in date.split("_"))
    start = calendar.timegm((year, month, day, 0, 0, 0)) * 1_000_000_000
    return start + np.arange(n, dtype=np.int64) * NOMINAL_PERIOD_NS


def fragment_warning(drive: RawDrive) -> str:
    """One line: what a fragment lacks and what that costs ("" for a complete drive)."""
    if not drive.missing:
        return ""
    costs = []
    if not drive.has_odometry:
        costs.append("no odometry ground truth (no /gt/odom: eval odom cannot score it) and no min_translation "
                     "filter for training windows (chosen by image change, data.min_image_change)")
        if drive.tracklets is not None:
            costs.append("tracklets without moving flags")
    if any(m.endswith("timestamps.txt") for m in drive.missing):
        costs.append("frames stamped at the nominal 10 Hz (dropped frames cannot be seen)")
    return f"no {' and no '.join(drive.missing)}: a depth-only fragment; " + "; ".join(costs)


def open_drive(root: Path | str, ref: DriveRef, cameras: Sequence[int]) -> RawDrive:
    """Read and check a drive's calibration, stamps, OXTS poses and tracklets for `cameras`.

    A drive without `oxts/` or without `image_0N/timestamps.txt` opens as a fragment (module docstring).
    Raises `KittiFormatError` naming the first missing or malformed file; `check_frames` checks the
    per-frame files.
    """
    for camera in cameras:
        if camera not in COLOUR_CAMERAS:
            raise ValueError(f"camera {camera} is not a colour camera; KITTI's colour cameras are 2 (left), 3 (right)")
    date_dir = Path(root) / ref.date
    path = date_dir / ref.name
    if not path.is_dir():
        raise KittiFormatError(path, "drive folder is missing")
    calib = read_raw_calibration(date_dir)
    for camera in cameras:
        if camera not in calib.P_rect:
            raise KittiFormatError(date_dir / "calib_cam_to_cam.txt", f"missing key 'P_rect_0{camera}'")
    missing: list[str] = []
    T_w_imu, first = None, 0
    if (path / "oxts").exists():
        oxts_dir = path / "oxts" / "data"
        oxts_files = sorted(oxts_dir.glob("*.txt"))
        if not oxts_files:
            raise KittiFormatError(oxts_dir, "no OXTS packets (*.txt) (a fragment without odometry has no oxts/)")
        n = len(oxts_files)
        for i, f in enumerate(oxts_files):
            if f.name != f"{i:010d}.txt":
                raise KittiFormatError(f, f"expected {i:010d}.txt here: OXTS packets must be numbered 0..{n - 1}")
        T_w_imu = oxts_poses(np.stack([read_oxts(f) for f in oxts_files]))
        count_of = f"oxts/data has {n} packets"
    else:
        missing.append("oxts/")
        folders = [path / f"image_0{c}" / "data" for c in cameras] + [path / "velodyne_points" / "data"]
        numbers = [i for f in folders for i in _frame_numbers(f)]
        if not numbers:
            raise KittiFormatError(folders[0], "no frames (0000000000.png ...) and no oxts/ to count them by")
        first, n = min(numbers), max(numbers) + 1
        count_of = f"the drive's images and scans are numbered 0..{n - 1}"
    stamps = {}
    for camera in cameras:
        stamp_path = path / f"image_0{camera}" / "timestamps.txt"
        if not stamp_path.exists():
            missing.append(f"image_0{camera}/timestamps.txt")
            stamps[camera] = _nominal_stamps(ref.date, n)
            continue
        stamps[camera] = read_timestamps(stamp_path)
        if len(stamps[camera]) != n:
            raise KittiFormatError(stamp_path, f"has {len(stamps[camera])} stamps, {count_of}")
    tracklet_path = path / "tracklet_labels.xml"
    tracklets = read_tracklets(tracklet_path) if tracklet_path.exists() else None
    for i, tr in enumerate(tracklets or []):
        if tr.poses.size and tr.frames[-1] >= n:
            raise KittiFormatError(tracklet_path, f"tracklet {i} ({tr.object_type}) reaches frame "
                                         f"{tr.frames[-1]}, the drive has frames 0..{n - 1}")
    return RawDrive(ref, path, calib, stamps, T_w_imu, tracklets, n, first, tuple(missing))


def check_frames(drive: RawDrive, cameras: Sequence[int], frames: Sequence[int]) -> None:
    """Raise `KittiFormatError` for the first frame index out of range or per-frame file missing."""
    for frame in frames:
        if not drive.first_frame <= frame < drive.num_frames:
            raise KittiFormatError(drive.path, f"frame {frame} is selected, the drive has frames "
                                         f"{drive.first_frame}..{drive.num_frames - 1}")
        files = [drive.velodyne_path(frame)] + [drive.image_path(c, frame) for c in cameras]
        files += [drive.instances_path(c, frame) for c in cameras if drive.has_instances(c)]
        for f in files:
            if not f.is_file():
                raise KittiFormatError(f, "file is missing")


def expand_frames(frames: Iterable[int], neighbors: int, num_frames: int, first_frame: int = 0) -> list[int]:
    """The frames plus those within +-neighbors of each (neighbours outside the drive are dropped)."""
    frames = set(frames)
    around = {f + d for f in frames for d in range(-neighbors, neighbors + 1)}
    return sorted(frames | {f for f in around if first_frame <= f < num_frames})


def _read_png(path: Path, colour: bool, size: tuple[int, int]) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise KittiFormatError(path, "cannot be decoded as an image")
    if colour and (image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8):
        raise KittiFormatError(path, f"expected an 8-bit colour image, got shape {image.shape} {image.dtype}")
    if not colour and (image.ndim != 2 or image.dtype != np.uint16):
        raise KittiFormatError(path, f"expected a 16-bit single-channel PNG, got shape {image.shape} "
                                     f"{image.dtype}")
    if (image.shape[1], image.shape[0]) != size:
        raise KittiFormatError(path, f"is {image.shape[1]}x{image.shape[0]}, S_rect says {size[0]}x{size[1]}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if colour else image


def drive_frames(drive: RawDrive, camera: int, frames: Iterable[int] | None = None, *,
                 velodyne_depth: bool = False, eigen_pixel_shift: bool = True, frame_id: str | None = None
                 ) -> Iterator[Frame]:
    """Stream the `Frame`s of one camera of an opened drive (all frames, or the given indices in order).

    Depth options are those of `lidar_depth_map` (defaults: camera z, Eigen pixel shift).
    """
    calib = drive.calib
    K = calib.K(camera)
    size = calib.S_rect[camera]
    P = calib.P_velo_to_image(camera)
    T_cam_velo = calib.T_cam_velo(camera)
    odom = camera_odometry(drive.T_w_imu, calib.T_cam_imu(camera)) if drive.has_odometry else None
    instances = drive.has_instances(camera)
    frame_id = frame_id or CAMERA_FRAME_IDS[camera]
    tracklets = drive.tracklets
    speeds = None  # moving flags need the tracklets' motion in odom
    if tracklets is not None and odom is not None:
        speeds = tracklet_speeds(tracklets, odom @ T_cam_velo, drive.stamps[camera])
    for i in range(drive.first_frame, drive.num_frames) if frames is None else sorted(set(frames)):
        scan = read_velodyne(drive.velodyne_path(i))
        yield Frame(
            stamp_ns=int(drive.stamps[camera][i]),
            frame_id=frame_id,
            image=_read_png(drive.image_path(camera, i), True, size),
            K=K.copy(),
            depth=lidar_depth_map(scan, P, size, velodyne_depth, eigen_pixel_shift),
            instances=_read_png(drive.instances_path(camera, i), False, size) if instances else None,
            objects=None if tracklets is None else tracklet_boxes(tracklets, i, T_cam_velo, K, size, speeds),
            T_odom_camera=None if odom is None else odom[i].copy(),
        )


@dataclass
class DriveOutcome:
    """What happened to one (drive, camera): `written`, `skipped` (bag exists) or `failed` (with why)."""

    drive: str
    camera: int
    status: str
    path: Path
    frames: int = 0
    message: str = ""
    warning: str = ""  # written, but a fragment: what it lacks and what that costs (`fragment_warning`)


@dataclass
class ConvertOptions:
    """Options of a raw conversion (the `objdepth kitti2mcap` flags)."""

    cameras: tuple[int, ...] = (2,)
    neighbors: int = 0  # with a split: also convert frames within +-neighbors of each selected frame
    velodyne_depth: bool = False
    eigen_pixel_shift: bool = True
    image_format: str = "raw"  # BagWriter: raw rgb8, or png / jpeg compressed
    overwrite: bool = False
    frame_id: str | None = None  # default: camera_color_left / camera_color_right
    progress: bool = True


def convert_drive(root: Path | str, ref: DriveRef, camera: int, out_dir: Path | str,
                  frames: Iterable[int] | None = None, options: ConvertOptions | None = None) -> DriveOutcome:
    """Convert one camera of one drive into `out_dir/<bag_name>`; never raises for bad KITTI files."""
    options = options or ConvertOptions()
    out = Path(out_dir) / ref.bag_name(camera)
    if out.exists() and not options.overwrite:
        return DriveOutcome(ref.key, camera, "skipped", out, message="bag exists (converted before)")
    try:
        drive = open_drive(root, ref, (camera,))
        if frames is None:
            selected = list(range(drive.first_frame, drive.num_frames))
        else:
            selected = expand_frames(frames, options.neighbors, drive.num_frames, drive.first_frame)
        check_frames(drive, (camera,), selected)
        warning = fragment_warning(drive)
        stream = drive_frames(drive, camera, selected, velodyne_depth=options.velodyne_depth,
                              eigen_pixel_shift=options.eigen_pixel_shift, frame_id=options.frame_id)
        count = 0
        with BagWriter(out, overwrite=options.overwrite, image_format=options.image_format) as writer:
            for frame in tqdm(stream, total=len(selected), desc=f"{ref.name} cam{camera}", unit="frame",
                              disable=not options.progress, leave=False):
                writer.write_frame(frame)
                count += 1
    except (KittiFormatError, ValueError, OSError) as exc:
        return DriveOutcome(ref.key, camera, "failed", out, message=str(exc))
    return DriveOutcome(ref.key, camera, "written", out, count, warning=warning)


def convert_raw(root: Path | str, out_dir: Path | str, drives: Sequence[str] | None = None,
                split: Path | str | None = None, options: ConvertOptions | None = None) -> list[DriveOutcome]:
    """Convert KITTI raw drives (all under `root`, or those named) into bags; one outcome per drive and camera.

    With a split file only its frames are converted, for those cameras its sides name that are also in
    `options.cameras`, plus `options.neighbors` frames around each.
    """
    options = options or ConvertOptions()
    root = Path(root)
    refs = [parse_drive_name(d) for d in drives] if drives else find_drives(root)
    selection = raw_split_selection(split) if split is not None else None
    if selection is not None and drives:
        selection = {ref: cams for ref, cams in selection.items() if ref in set(refs)}
    jobs: list[tuple[DriveRef, int, set[int] | None]] = []
    if selection is None:
        jobs = [(ref, camera, None) for ref in refs for camera in options.cameras]
    else:
        jobs = [(ref, camera, picked) for ref in sorted(selection)
                for camera, picked in sorted(selection[ref].items()) if camera in options.cameras]
    return [convert_drive(root, ref, camera, out_dir, frames, options)
            for ref, camera, frames in tqdm(jobs, desc="drives", unit="bag",
                                            disable=not options.progress or len(jobs) < 2)]


# ------------------------------------------------------------------------------------- KITTI object benchmark


def read_ids(split: Path | str | Iterable[int | str]) -> list[int]:
    """Frame ids from a split file (one id per line, e.g. val1's `val.txt`) or an iterable of ids."""
    if isinstance(split, (str, Path)):
        path = Path(split)
        try:
            lines = path.read_text(encoding="utf-8").split()
        except OSError as exc:
            raise FileNotFoundError(f"cannot read split file {path}: {exc}") from None
        try:
            return [int(x) for x in lines]
        except ValueError:
            raise ValueError(f"{path}: a split file lists one integer frame id per line (e.g. 000123)") from None
    return [int(x) for x in split]


def read_kitti_object(root: Path | str, split: Path | str | Iterable[int | str] | None = None,
                      subset: str = "training") -> Iterator[Frame]:
    """Frames of the KITTI object benchmark (`ROOT/training/{image_2,label_2,calib}`), all or a split's ids.

    Boxes (DontCare kept, class "DontCare") are moved from the rectified reference frame of the labels into
    camera 2's frame (`camera_offset(P2)`, about 6 cm), so that K = P2[:, :3] projects them; write
    results back with `format_label_line(box, offset)`. Track ids are the label line numbers.
    `stamp_ns` is id x 0.1 s so that ids survive a bag round trip. `subset="testing"` has no labels
    (objects None).
    """
    base = Path(root) / subset
    image_dir = base / "image_2"
    if not image_dir.is_dir():
        raise FileNotFoundError(f"{image_dir} is missing; expected the KITTI object layout ROOT/{subset}/image_2")
    ids = sorted(int(p.stem) for p in image_dir.glob("*.png")) if split is None else read_ids(split)
    for i in ids:
        calib = read_object_calib(base / "calib" / f"{i:06d}.txt")
        P2 = calib["P2"]
        image_path = image_dir / f"{i:06d}.png"
        image = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        if image is None:
            raise KittiFormatError(image_path, "is missing or cannot be decoded as an image")
        label = base / "label_2" / f"{i:06d}.txt"
        objects = read_label_file(label, camera_offset(P2)) if subset == "training" else None
        yield Frame(stamp_ns=i * 100_000_000, frame_id=CAMERA_FRAME_IDS[2],
                    image=cv2.cvtColor(image, cv2.COLOR_BGR2RGB), K=P2[:, :3].copy(), objects=objects)


def convert_object(root: Path | str, out: Path | str, split: Path | str | Iterable[int | str] | None = None,
                   options: ConvertOptions | None = None) -> DriveOutcome:
    """Write the object benchmark (or a split of it) into one bag; images keep their own sizes and K."""
    options = options or ConvertOptions()
    out = Path(out)
    if out.exists() and not options.overwrite:
        return DriveOutcome("object", 2, "skipped", out, message="bag exists (converted before)")
    count = 0
    try:
        total = len(read_ids(split)) if split is not None else None
        with BagWriter(out, overwrite=options.overwrite, image_format=options.image_format) as writer:
            for frame in tqdm(read_kitti_object(root, split), total=total, desc="object", unit="frame",
                              disable=not options.progress):
                writer.write_frame(frame)
                count += 1
    except (KittiFormatError, ValueError, OSError) as exc:
        return DriveOutcome("object", 2, "failed", out, message=str(exc))
    return DriveOutcome("object", 2, "written", out, count)
