"""Speed and memory of bag I/O at the default synthetic size (run by hand; figures go to docs/bag-schema.md).

    .venv/bin/python bench/bench_bag_io.py [--frames 200] [--size 640x192]

Writes full ground-truth frames (rgb8 image, CameraInfo, mono16 instances, 32FC1 depth, 6 objects,
odometry) with `BagWriter` for each image format (raw, png, jpeg), interleaved in one process so machine
load affects all alike, then reads them back with `read_frames` and scans them with `inspect_bag`.
Peak traced memory of reading a short and a long bag shows whether reading streams (flat) or loads all.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import tracemalloc
from pathlib import Path

import cv2
import numpy as np

from objdepth_ros.bag.inspect import inspect_bag
from objdepth_ros.bag.readers import read_frames
from objdepth_ros.bag.writer import BagWriter
from objdepth_ros.records import Frame, ObjectBox

from timing import Timings, timed


def make_frames(count: int, width: int, height: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    K = np.array([[0.58 * width * 1.2, 0, width / 2], [0, 1.92 * height * 0.6, height / 2], [0, 0, 1.0]])
    coarse = rng.integers(0, 256, (height // 8, width // 8, 3), dtype=np.uint8)
    base = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_LINEAR)  # smooth texture + fine noise
    base = np.clip(base + rng.integers(-8, 9, base.shape), 0, 255).astype(np.uint8)
    frames = []
    for i in range(count):
        image = np.roll(base, i, axis=1)
        depth = np.linspace(2.0, 80.0, height * width, dtype=np.float32).reshape(height, width)
        depth[: height // 3] = np.nan
        instances = np.zeros((height, width), np.uint16)
        instances[height // 2 :, i % width : i % width + 40] = 3
        objects = [ObjectBox("Car", j, np.array([j - 3.0, 1.0, 10.0 + 5 * j]), np.array([4.0, 1.5, 1.7]), 0.1 * j,
                             np.array([10.0, 20.0, 60.0, 50.0]), moving=bool(j % 2)) for j in range(6)]
        T = np.eye(4)
        T[2, 3] = float(i)
        frames.append(Frame(i * 100_000_000, "camera", image, K, depth, instances, objects, T))
    return frames


def size_of(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--size", default="640x192")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    frames = make_frames(args.frames, width, height)
    variants = {"raw": {"image_format": "raw"}, "png": {"image_format": "png"}, "jpeg": {"image_format": "jpeg"},
                "raw-nozstd": {"image_format": "raw", "compress": False}}  # the last without chunk compression
    formats = tuple(variants)
    write, read = Timings(formats), Timings(formats)
    reports = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = {fmt: Path(tmp) / fmt for fmt in formats}
        writers = {fmt: BagWriter(paths[fmt], **variants[fmt]).__enter__() for fmt in formats}
        for frame in frames:  # interleaved: one frame to each format in turn
            for fmt in formats:
                with write.time(fmt):
                    writers[fmt].write_frame(frame)
        for fmt in formats:
            with write.time(fmt):
                writers[fmt].__exit__(None, None, None)
        write_s = {fmt: write.total(fmt) for fmt in formats}
        for fmt in formats:
            with read.time(fmt):
                count = sum(1 for _ in read_frames(paths[fmt]))
            assert count == args.frames
        read_s = {fmt: read.total(fmt) for fmt in formats}
        inspect_s = timed(lambda: reports.append(inspect_bag(paths["raw"])))
        report = reports[0]
        assert report.ok, report.violations
        print(f"{args.frames} frames at {width}x{height}, {os.cpu_count()} CPUs")
        print(f"{'format':<10} {'write fps':>10} {'read fps':>10} {'MB/frame':>9}")
        for fmt in formats:
            mb = size_of(paths[fmt]) / args.frames / 1e6
            print(f"{fmt:<10} {args.frames / write_s[fmt]:>10.1f} {args.frames / read_s[fmt]:>10.1f} {mb:>9.3f}")
        print(f"inspect_bag (raw): {args.frames / inspect_s:.1f} frames/s")

        peaks = {}
        for count in (max(args.frames // 8, 5), args.frames):
            path = Path(tmp) / f"mem{count}"
            with BagWriter(path) as writer:
                for frame in frames[:count]:
                    writer.write_frame(frame)
            tracemalloc.start()
            for _ in read_frames(path):
                pass
            peaks[count] = tracemalloc.get_traced_memory()[1] / 1e6
            tracemalloc.stop()
        print("peak traced memory while reading: " + ", ".join(f"{n} frames {mb:.1f} MB" for n, mb in peaks.items()))


if __name__ == "__main__":
    main()
