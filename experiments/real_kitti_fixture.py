"""Write the small real-KITTI test fixture (test/data/kitti_real) from the fragment that
`experiments/real_kitti_fragment.py` lays out.

KITTI is CC BY-NC-SA 3.0, so the repository holds only a few frames, and small: the images are the
original PNGs re-encoded losslessly at the highest zlib level (the same pixels, checked), and each velodyne
scan keeps only the points the Eigen projection into image_02 can use (velodyne x > 0, projected inside
the image with a 2-pixel margin), so the lidar depth maps that `objdepth kitti2mcap` makes from the
fixture are those of the full scans (checked here, frame by frame). The calibration files are copied
unchanged; the frames keep the drive's numbers (a sub-range fragment).

    python experiments/real_kitti_fixture.py --raw /work/scratch/kitti_real_raw --frames 10-12 \\
        --out test/data/kitti_real
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np

from objdepth_ros.kitti.calib import read_raw_calibration
from objdepth_ros.kitti.lidar import lidar_depth_map, read_velodyne

DATE = "2011_09_26"
DRIVE = "2011_09_26_drive_sfnd_sync"
CALIB_FILES = ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt")
MARGIN_PX = 2.0
HELD_OUT = range(40, 78)  # issue 26: the real test frames; never in a fixture that something may train on


def crop_scan(scan: np.ndarray, P: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The points of `scan` (N, 4) that can land in the image: velodyne x > 0 and projected within the margin."""
    xyz1 = np.c_[scan[:, :3].astype(np.float64), np.ones(len(scan))]
    uvw = xyz1 @ P.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
    keep = (scan[:, 0] > 0) & (uvw[:, 2] > 0)
    keep &= (u > -MARGIN_PX) & (u < size[0] + MARGIN_PX) & (v > -MARGIN_PX) & (v < size[1] + MARGIN_PX)
    return scan[keep]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--raw", type=Path, required=True, help="KITTI raw root of the fragment")
    parser.add_argument("--frames", default="10-12", help="frames A-B of the drive (default 10-12)")
    parser.add_argument("--out", type=Path, required=True, help="fixture root to write (replaced)")
    args = parser.parse_args(argv)
    first, _, last = args.frames.partition("-")
    frames = range(int(first), int(last or first) + 1)
    if set(frames) & set(HELD_OUT):
        raise SystemExit(f"frames {HELD_OUT.start}-{HELD_OUT.stop - 1} are the held-out real test: not in a fixture")
    src_day, out_day = args.raw / DATE, args.out / DATE
    calib = read_raw_calibration(src_day)
    P, size = calib.P_velo_to_image(2), calib.S_rect[2]
    if (out_day / DRIVE).exists():
        shutil.rmtree(out_day / DRIVE)
    for sub in ("image_02", "velodyne_points"):
        (out_day / DRIVE / sub / "data").mkdir(parents=True)
    for name in CALIB_FILES:
        shutil.copyfile(src_day / name, out_day / name)
    for i in frames:
        name = f"{i:010d}"
        src_png = src_day / DRIVE / "image_02" / "data" / f"{name}.png"
        out_png = out_day / DRIVE / "image_02" / "data" / f"{name}.png"
        image = cv2.imread(str(src_png), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(out_png), image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not np.array_equal(cv2.imread(str(out_png), cv2.IMREAD_UNCHANGED), image):
            raise SystemExit(f"{out_png}: re-encoding changed pixels")
        if out_png.stat().st_size > src_png.stat().st_size:
            shutil.copyfile(src_png, out_png)
        scan = read_velodyne(src_day / DRIVE / "velodyne_points" / "data" / f"{name}.bin")
        kept = crop_scan(scan, P, size)
        kept.astype(np.float32).tofile(out_day / DRIVE / "velodyne_points" / "data" / f"{name}.bin")
        full, cropped = lidar_depth_map(scan, P, size), lidar_depth_map(kept, P, size)
        if not np.array_equal(np.nan_to_num(full, nan=-1), np.nan_to_num(cropped, nan=-1)):
            raise SystemExit(f"frame {i}: the cropped scan gives another depth map than the full one")
        print(f"frame {i}: image {out_png.stat().st_size / 1e3:.0f} kB, velodyne {len(scan)} -> {len(kept)} points, "
              f"{np.isfinite(full).sum()} depth pixels (identical)")


if __name__ == "__main__":
    main()
