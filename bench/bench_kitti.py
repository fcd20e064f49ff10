"""Throughput of `objdepth kitti2mcap` on KITTI-sized input (run by hand; figures go to docs/md).

    .venv/bin/python bench/bench_kitti.py [--frames 20] [--size 1242x375] [--points 120000] [--repeats 2]

A synthetic drive is written in the KITTI raw layout at KITTI's image size; each velodyne scan is then
padded with points behind the car (velodyne x < 0, dropped by the Eigen protocol, as about three quarters
of a real 360-degree scan are) up to `--points`, the size of a real HDL-64E scan. The drive is converted
with raw and with PNG images, alternating, `--repeats` times each, and the per-frame stages (image decode,
lidar read + projection, tracklets, bag write) are timed in the same process. On a shared machine compare
the variants, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.kitti.convert import ConvertOptions, convert_drive, drive_frames, find_drives, open_drive
from objdepth_ros.kitti.lidar import lidar_depth_map, read_velodyne
from objdepth_ros.kitti.raw_writer import LidarConfig, write_synth_kitti_raw
from objdepth_ros.kitti.tracklets import tracklet_boxes
from objdepth_ros.synth.config import CameraConfig
from objdepth_ros.synth.world import SynthConfig


def pad_scans(drive: Path, points: int, rng: np.random.Generator) -> float:
    """Fill every scan up to `points` with returns behind the car; returns the mean points in front."""
    front = []
    for path in sorted((drive / "velodyne_points" / "data").glob("*.bin")):
        scan = read_velodyne(path)
        front.append(len(scan))
        n = max(points - len(scan), 0)
        azimuth = rng.uniform(np.pi / 2, 3 * np.pi / 2, n)
        r = rng.uniform(3.0, 60.0, n)
        behind = np.stack([r * np.cos(azimuth), r * np.sin(azimuth), rng.uniform(-1.7, 1.0, n),
                           rng.uniform(0, 1, n)], 1).astype(np.float32)
        np.concatenate([scan, behind]).tofile(path)
    return float(np.mean(front))


def stage_times(root: Path) -> dict[str, float]:
    """Seconds per frame of each conversion stage, measured on one pass over the drive."""
    ref = find_drives(root)[0]
    drive = open_drive(root, ref, (2,))
    calib = drive.calib
    size, P = calib.S_rect[2], calib.P_velo_to_image(2)
    n = drive.num_frames
    times = {}
    start = time.perf_counter()
    for i in range(n):
        lidar_depth_map(read_velodyne(drive.velodyne_path(i)), P, size)
    times["lidar read + Eigen projection"] = (time.perf_counter() - start) / n
    start = time.perf_counter()
    for i in range(n):
        tracklet_boxes(drive.tracklets, i, calib.T_cam_velo(2), calib.K(2), size)
    times["tracklet boxes"] = (time.perf_counter() - start) / n
    start = time.perf_counter()
    for i in range(n):
        cv2.cvtColor(cv2.imread(str(drive.image_path(2, i)), cv2.IMREAD_UNCHANGED), cv2.COLOR_BGR2RGB)
    times["image decode (png)"] = (time.perf_counter() - start) / n
    frames = list(drive_frames(drive, 2))
    for fmt in ("raw", "png"):
        out = root.parent / f"stage_{fmt}"
        start = time.perf_counter()
        with BagWriter(out, image_format=fmt) as writer:
            for frame in frames:
                writer.write_frame(frame)
        times[f"bag write ({fmt} images)"] = (time.perf_counter() - start) / n
        shutil.rmtree(out)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--size", default="1242x375")
    parser.add_argument("--points", type=int, default=120_000, help="velodyne points per scan after padding")
    parser.add_argument("--azimuth-steps", type=int, default=4500, help="simulated lidar firings per turn")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    tmp = Path(tempfile.mkdtemp(prefix="bench_kitti_"))
    try:
        config = SynthConfig(frames=args.frames, camera=CameraConfig(width=width, height=height))
        start = time.perf_counter()
        drive = write_synth_kitti_raw(config, 0, tmp / "raw", lidar=LidarConfig(azimuth_steps=args.azimuth_steps),
                                      progress=False)
        write_s = time.perf_counter() - start
        front = pad_scans(drive, args.points, np.random.default_rng(0))
        ref = find_drives(tmp / "raw")[0]
        rates = {"raw": [], "png": []}
        sizes = {}
        for _ in range(args.repeats):
            for fmt in rates:
                out = tmp / f"out_{fmt}"
                start = time.perf_counter()
                outcome = convert_drive(tmp / "raw", ref, 2, out,
                                        options=ConvertOptions(image_format=fmt, progress=False))
                rates[fmt].append(outcome.frames / (time.perf_counter() - start))
                assert outcome.status == "written", outcome.message
                sizes[fmt] = sum(p.stat().st_size for p in outcome.path.rglob("*") if p.is_file()) / outcome.frames
                shutil.rmtree(out)
        stages = stage_times(tmp / "raw")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"drive: {args.frames} frames at {width}x{height}, scans of {args.points} points "
          f"({front:.0f} in the camera's view), synthetic -> KITTI raw writer {args.frames / write_s:.2f} frames/s")
    for fmt, r in rates.items():
        print(f"kitti2mcap ({fmt} images): {np.median(r):.2f} frames/s (runs: "
              f"{', '.join(f'{x:.2f}' for x in r)}), {sizes[fmt] / 1e6:.2f} MB per frame in the bag")
    for name, seconds in stages.items():
        print(f"  {name:32s} {1000 * seconds:7.1f} ms/frame")


if __name__ == "__main__":
    main()
