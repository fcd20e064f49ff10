"""Lay out the public real-KITTI fragment as a KITTI raw drive, from fetched copies of two repositories.

KITTI (Geiger et al., "Vision meets Robotics: The KITTI Dataset", IJRR 2013) is CC BY-NC-SA 3.0; this
script copies nothing into this repository. It reads two public git snapshots (fetched outside the repo):

- udacity/SFND_3D_Object_Tracking, `images/KITTI/2011_09_26/`: 78 consecutive `image_02` frames
  (0000000000-0000000077) of a 2011_09_26 raw drive and their velodyne scans; no OXTS, no timestamps,
  the drive number is not recorded (stop-and-go traffic under a bridge);
- JarnoRalli/python_camera_library, `test_data/kitti/2011_09_26_calib/`: the real 2011_09_26 calibration.

and writes `OUT/2011_09_26/calib_*.txt` and `OUT/2011_09_26/2011_09_26_drive_sfnd_sync/{image_02,
velodyne_points}/data/`, which `objdepth kitti2mcap --raw OUT` converts (a fragment: depth only).
Files that are Git LFS pointers are refused by name. Frames 40-77 are this project's held-out real test
(issue 26): never train or adapt on them; `--frames A-B` writes a sub-range.

    python experiments/real_kitti_fragment.py --sfnd /path/SFND_3D_Object_Tracking.git \\
        --calib /path/python_camera_library.git --out bags/kitti_real_raw
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

DRIVE = "2011_09_26_drive_sfnd_sync"
SFND_ROOT = "images/KITTI/2011_09_26"
CALIB_ROOT = "test_data/kitti/2011_09_26_calib/2011_09_26"
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")
LFS_MAGIC = b"version https://git-lfs"


def git_blob(git_dir: Path, path: str, commit: str = "HEAD") -> bytes:
    """The bytes of `path` at `commit` of a bare or non-bare git directory, refusing LFS pointers."""
    out = subprocess.run(["git", "--git-dir", str(git_dir), "show", f"{commit}:{path}"], capture_output=True)
    if out.returncode != 0:
        raise SystemExit(f"{git_dir}: no {path} at {commit[:8]} ({out.stderr.decode().strip()})")
    if out.stdout.startswith(LFS_MAGIC):
        raise SystemExit(f"{git_dir}:{path} is a Git LFS pointer, not the file: fetch a copy with the LFS objects")
    return out.stdout


def resolve_git_dir(path: Path) -> Path:
    """Accept a repository's work tree, its .git folder or a bare mirror."""
    return path / ".git" if (path / ".git").exists() else path


def frame_range(text: str) -> range:
    first, _, last = text.partition("-")
    return range(int(first), int(last or first) + 1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sfnd", type=Path, required=True, help="git dir of udacity/SFND_3D_Object_Tracking")
    parser.add_argument("--calib", type=Path, required=True, help="git dir of JarnoRalli/python_camera_library")
    parser.add_argument("--out", type=Path, required=True, help="KITTI raw root to write")
    parser.add_argument("--frames", type=frame_range, default=range(0, 78), help="frames A-B (default 0-77)")
    parser.add_argument("--renumber", action="store_true",
                        help="number the written frames from 0 (a fixture of a sub-range)")
    args = parser.parse_args(argv)
    sfnd, calib = resolve_git_dir(args.sfnd), resolve_git_dir(args.calib)
    date_dir = args.out / "2011_09_26"
    drive = date_dir / DRIVE
    for name in CALIB_FILES:
        date_dir.mkdir(parents=True, exist_ok=True)
        (date_dir / name).write_bytes(git_blob(calib, f"{CALIB_ROOT}/{name}"))
    for sub in ("image_02", "velodyne_points"):
        (drive / sub / "data").mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(args.frames):
        index = i if args.renumber else frame
        (drive / "image_02" / "data" / f"{index:010d}.png").write_bytes(
            git_blob(sfnd, f"{SFND_ROOT}/image_02/data/{frame:010d}.png"))
        (drive / "velodyne_points" / "data" / f"{index:010d}.bin").write_bytes(
            git_blob(sfnd, f"{SFND_ROOT}/velodyne_points/data/{frame:010d}.bin"))
    print(f"wrote {len(args.frames)} frames of {DRIVE} under {args.out}")


if __name__ == "__main__":
    main()
