"""Lay out the public labelled real KITTI object-benchmark frames, from a fetched copy of OpenPCDet.

KITTI (Geiger et al., CVPR 2012) is CC BY-NC-SA 3.0; nothing is copied into this repository. The git
history of open-mmlab/OpenPCDet held, at commit 0b243c8c, six real frames of the object benchmark's training
set (000000-000005: image_2, label_2, calib, velodyne). This writes them as `OUT/training/{image_2,label_2,
calib,velodyne}/`, the layout `objdepth kitti2mcap --object OUT` converts, refusing Git LFS pointers.
With `--mmdet3d`, frame 000007 of open-mmlab/mmdetection3d's `tests/data/kitti/` is added: its image is
real, its labels and calibration are rebuilt as KITTI text files from `kitti_infos_mono3d.pkl`
(mmdetection3d stores dimensions as l, h, w; KITTI labels as h, w, l); it has no velodyne scan there.

    python experiments/real_kitti_objects.py --openpcdet /path/OpenPCDet.git --mmdet3d /path/mmdetection3d.git \
        --out bags/kitti_object_real
"""

from __future__ import annotations

import argparse
import io
import pickle
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_kitti_fragment import git_blob  # noqa: E402  (experiments/real_kitti_fragment.py)

COMMIT = "0b243c8c41909cf70af66f6a906427918610bd56"
ROOT = "data/kitti/training"
FOLDERS = {"image_2": ".png", "label_2": ".txt", "calib": ".txt", "velodyne": ".bin"}


def _matrix_line(name: str, m) -> str:
    return f"{name}: " + " ".join(f"{float(v):.12e}" for v in m)


def write_mmdet3d_frame(git_dir: Path, out: Path) -> None:
    """Frame 000007 of mmdetection3d's test data as KITTI object files (image, label_2, calib)."""
    import numpy as np

    root = "tests/data/kitti"
    info = pickle.load(io.BytesIO(git_blob(git_dir, f"{root}/kitti_infos_mono3d.pkl")))[0]
    if info["image"]["image_idx"] != 7:
        raise SystemExit(f"{git_dir}: kitti_infos_mono3d.pkl no longer describes frame 000007")
    image = git_blob(git_dir, f"{root}/training/image_2/000007.png")
    (out / "training" / "image_2" / "000007.png").write_bytes(image)
    a, calib = info["annos"], info["calib"]
    lines = []
    for k, name in enumerate(a["name"]):
        l, h, w = a["dimensions"][k]
        x, y, z = a["location"][k]
        box = " ".join(f"{v:.2f}" for v in a["bbox"][k])
        lines.append(f"{name} {a['truncated'][k]:.2f} {int(a['occluded'][k])} {a['alpha'][k]:.2f} {box} "
                     f"{h:.2f} {w:.2f} {l:.2f} {x:.2f} {y:.2f} {z:.2f} {a['rotation_y'][k]:.2f}")
    (out / "training" / "label_2" / "000007.txt").write_text("\n".join(lines) + "\n")
    rows = [_matrix_line(f"P{i}", np.asarray(calib[f"P{i}"])[:3].ravel()) for i in range(4)]
    rows.append(_matrix_line("R0_rect", np.asarray(calib["R0_rect"])[:3, :3].ravel()))
    rows.append(_matrix_line("Tr_velo_to_cam", np.asarray(calib["Tr_velo_to_cam"])[:3].ravel()))
    rows.append(_matrix_line("Tr_imu_to_velo", np.asarray(calib["Tr_imu_to_velo"])[:3].ravel()))
    (out / "training" / "calib" / "000007.txt").write_text("\n".join(rows) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--openpcdet", type=Path, required=True, help="git dir of open-mmlab/OpenPCDet")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--commit", default=COMMIT)
    parser.add_argument("--mmdet3d", type=Path, help="git dir of open-mmlab/mmdetection3d: adds frame 000007")
    args = parser.parse_args(argv)
    git_dir = args.openpcdet / ".git" if (args.openpcdet / ".git").exists() else args.openpcdet
    for i in range(6):
        for folder, ext in FOLDERS.items():
            target = args.out / "training" / folder / f"{i:06d}{ext}"
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(git_blob(git_dir, f"{ROOT}/{folder}/{i:06d}{ext}", args.commit))
    if args.mmdet3d is not None:
        write_mmdet3d_frame(args.mmdet3d / ".git" if (args.mmdet3d / ".git").exists() else args.mmdet3d, args.out)
    print(f"wrote {6 + (args.mmdet3d is not None)} labelled object frames under {args.out}/training")


if __name__ == "__main__":
    main()
