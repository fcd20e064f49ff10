"""KITTI split lists (Monodepth2's `splits/*/test_files.txt`), one parser for the converter and the evaluation,
and the rule that names the bag holding a split entry.

A line is `FOLDER FRAME SIDE`: FOLDER a raw drive (`2011_09_26/2011_09_26_drive_0002_sync`) or an odometry
sequence (`9`), FRAME the 0-based frame number (leading zeros allowed), SIDE `l` (image_02) or `r`
(image_03). The converter further requires raw drives (`kitti.convert.raw_split_selection`); the
evaluation matches entries to bags by name (`split_key`, `same_drive`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SIDES = {"l": 2, "r": 3}  # split files: l = image_02, r = image_03


@dataclass(frozen=True)
class SplitEntry:
    """One line of a KITTI split list: drive folder name, frame number, camera side ('l' or 'r')."""

    drive: str  # the folder's last component: `2011_09_26_drive_0002_sync`, or `9`
    frame: int
    side: str
    folder: str = ""  # as written: `2011_09_26/2011_09_26_drive_0002_sync`
    line: int = 0  # 1-based line number in the file

    @property
    def camera(self) -> int:
        return SIDES[self.side]


def read_split(path: str | Path) -> list[SplitEntry]:
    """The entries of a split list, in file order; blank lines skipped. Raises FileNotFoundError when the file
    cannot be read and ValueError (naming file and line) for a line that is not `folder frame side`."""
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise FileNotFoundError(f"cannot read split file {path}: {exc}") from None
    entries = []
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 3 or not parts[1].isdigit() or parts[2] not in SIDES:
            raise ValueError(f"{path}:{lineno}: expected 'folder frame side' (side l or r), got {line!r}")
        folder = parts[0].rstrip("/")
        entries.append(SplitEntry(folder.split("/")[-1], int(parts[1]), parts[2], folder, lineno))
    return entries


def bag_drive_name(path: str | Path) -> str:
    """The drive name a bag stands for: its folder or file name without `.mcap` (and without `_image_03`)."""
    name = Path(str(path).rstrip("/")).name
    return name[: -len(".mcap")] if name.endswith(".mcap") else name


def split_key(drive: str, side: str = "l") -> str:
    """Bag name that holds a split entry: the drive name for the left camera, `<drive>_image_03` for 'r'."""
    return drive if side == "l" else f"{drive}_image_03"


def same_drive(a: str, b: str) -> bool:
    """Drive names match exactly, or as integers for odometry sequences ('9' == '09')."""
    return a == b or (a.isdigit() and b.isdigit() and int(a) == int(b))
