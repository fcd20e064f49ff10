"""The KITTI object benchmark: its calibration files and `label_2` lines, read and written.

Conventions as `kitti.files` says: rectified camera frames, geometric box centres, proper R_y, integer
nanoseconds; errors are `KittiFormatError` naming the file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..geometry.angles import wrap_angle
from ..records import ObjectBox
from .calib import calib_matrix, read_calib_file
from .files import KittiFormatError, read_text


def read_object_calib(path: Path | str) -> dict[str, np.ndarray]:
    """An object-benchmark `calib/NNNNNN.txt`: P0..P3 (3, 4), R0_rect (3, 3), Tr_velo_to_cam, Tr_imu_to_velo."""
    path = Path(path)
    data = read_calib_file(path)
    out = {f"P{n}": calib_matrix(data, f"P{n}", (3, 4), path) for n in range(4) if f"P{n}" in data}
    if "P2" not in out:
        raise KittiFormatError(path, "missing key 'P2'")
    if "R0_rect" in data:
        out["R0_rect"] = calib_matrix(data, "R0_rect", (3, 3), path)
    for key in ("Tr_velo_to_cam", "Tr_imu_to_velo"):
        if key in data:
            out[key] = calib_matrix(data, key, (3, 4), path)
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
    for number, line in enumerate(read_text(path).splitlines(), 1):
        if line.strip():
            try:
                boxes.append(parse_label_line(line, offset, track_id=number))
            except ValueError as exc:
                raise KittiFormatError(path, f"line {number}: {exc}") from None
    return boxes
