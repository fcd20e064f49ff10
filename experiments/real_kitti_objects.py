"""Lay out the public labelled real KITTI object-benchmark frames, from a fetched copy of OpenPCDet.

KITTI (Geiger et al., CVPR 2012) is CC BY-NC-SA 3.0; nothing is copied into this repository. The git
history of open-mmlab/OpenPCDet held, at commit 0b243c8c, six real frames of the object benchmark's training
set (000000-000005: image_2, label_2, calib, velodyne). This writes them as `OUT/training/{image_2,label_2,
calib,velodyne}/`, the layout `objdepth kitti2mcap --object OUT` converts, refusing Git LFS pointers.

    python experiments/real_kitti_objects.py --openpcdet /path/OpenPCDet.git --out bags/kitti_object_real
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

COMMIT = "0b243c8c41909cf70af66f6a906427918610bd56"
ROOT = "data/kitti/training"
FOLDERS = {"image_2": ".png", "label_2": ".txt", "calib": ".txt", "velodyne": ".bin"}
LFS_MAGIC = b"version https://git-lfs"


def git_blob(git_dir: Path, commit: str, path: str) -> bytes:
    out = subprocess.run(["git", "--git-dir", str(git_dir), "show", f"{commit}:{path}"], capture_output=True)
    if out.returncode != 0:
        raise SystemExit(f"{git_dir}: no {path} at {commit[:8]} ({out.stderr.decode().strip()})")
    if out.stdout.startswith(LFS_MAGIC):
        raise SystemExit(f"{git_dir}:{path} is a Git LFS pointer, not the file")
    return out.stdout


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--openpcdet", type=Path, required=True, help="git dir of open-mmlab/OpenPCDet")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--commit", default=COMMIT)
    args = parser.parse_args(argv)
    git_dir = args.openpcdet / ".git" if (args.openpcdet / ".git").exists() else args.openpcdet
    for i in range(6):
        for folder, ext in FOLDERS.items():
            target = args.out / "training" / folder / f"{i:06d}{ext}"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(git_blob(git_dir, args.commit, f"{ROOT}/{folder}/{i:06d}{ext}"))
    print(f"wrote 6 labelled object frames under {args.out}/training")


if __name__ == "__main__":
    main()
