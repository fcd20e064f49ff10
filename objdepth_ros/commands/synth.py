"""`objdepth synth`: render a synthetic drive with exact ground truth into a bag of the project's schema."""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import closing
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 640x192, got {text!r}") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"--size {text}: width and height must be at least 8 pixels")
    return w, h


def _workers(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers must be an integer >= 0, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"--workers {n}: must be >= 0 (0 = automatic)")
    return n


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic KITTI-like drive (depth, instances, 3D boxes, poses) into a bag",
        description="Ray-cast a procedural drive (road, sidewalks, buildings, poles, parked and moving cars, "
        "some at the ego speed) and write it as a bag: images, CameraInfo, instances, depth, 3D boxes and "
        "odometry per frame. The same seed and config give the same bytes. Scene parameters: "
        "config/synth_default.yaml.",
    )
    p.add_argument("--out", type=Path, default=Path("bags/synth_default"),
                   help="bag to write: a rosbag2 folder, or a bare file when it ends in .mcap "
                   "(default: bags/synth_default)")
    p.add_argument("--frames", type=int, help="number of frames (default: the config's, 200)")
    p.add_argument("--seed", type=int, default=0, help="drive seed (default: 0)")
    p.add_argument("--size", type=_size, metavar="WxH", help="image size (default: the config's, 640x192)")
    p.add_argument("--config", type=Path, help="YAML of scene parameters; missing keys keep their defaults")
    p.add_argument("--force", action="store_true", help="replace --out if it already exists")
    p.add_argument("--workers", type=_workers, default=0, metavar="N",
                   help="render processes: 1 renders in this process, N > 1 in N worker processes with this "
                   "one writing the bag; the bytes do not depend on it (default: 0 = automatic, 2 where two "
                   "cores are available, else 1)")
    p.add_argument("--format", choices=("bag", "kitti-raw"), default="bag",
                   help="bag (default), or kitti-raw: --out is a KITTI raw root that gets "
                   "<date>/<date>_drive_<NNNN>_sync with images, a simulated 64-beam lidar, OXTS, tracklets "
                   "and calibration (docs/kitti.md); convert back with objdepth kitti2mcap --raw")
    p.add_argument("--drive", type=int, default=1, help="kitti-raw: drive number NNNN (default: 1)")
    p.add_argument("--date", help="kitti-raw: day folder YYYY_MM_DD (default: the UTC day of the first stamp)")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from ..bag.writer import BagWriter
    from ..synth.parallel import auto_workers
    from ..synth.world import generate_drive, load_config

    try:
        config = load_config(args.config)
        if args.frames is not None:
            config.frames = args.frames
        if args.size is not None:
            config.camera.width, config.camera.height = args.size
        config.validate()
    except (FileNotFoundError, ValueError) as err:
        print(f"objdepth synth: {err}", file=sys.stderr)
        return 2
    if args.format == "kitti-raw":
        from ..kitti.raw_writer import write_synth_kitti_raw

        try:
            drive = write_synth_kitti_raw(config, args.seed, args.out, args.date, args.drive, overwrite=args.force)
        except (FileExistsError, ValueError) as err:
            print(f"objdepth synth: {err}", file=sys.stderr)
            return 1
        print(f"wrote {drive}: {config.frames} frames in the KITTI raw layout, seed {args.seed}")
        return 0
    if args.out.exists() and not args.force:
        print(f"objdepth synth: {args.out} exists; pass --force to replace it or choose another --out",
              file=sys.stderr)
        return 1
    workers = args.workers or auto_workers()
    start = time.perf_counter()
    with closing(generate_drive(config, args.seed, workers)) as frames:
        # The first frame before the writer and the progress bar: the workers are forked before tqdm starts its
        # monitor thread, and they render ahead while the writer loads its message types (about a second).
        frame = next(frames)
        with BagWriter(args.out, overwrite=args.force) as writer:
            writer.write_frame(frame)
            first = time.perf_counter()  # the steady rate leaves out the world, the workers and the writer's start
            for frame in tqdm(frames, initial=1, total=config.frames, desc="synth", unit="frame",
                              dynamic_ncols=True):
                writer.write_frame(frame)
    end = time.perf_counter()
    steady = f" ({(config.frames - 1) / (end - first):.1f} after the first)" if config.frames > 1 else ""
    print(f"wrote {args.out}: {config.frames} frames, {config.camera.width}x{config.camera.height}, "
          f"seed {args.seed}, {workers} worker{'s' if workers > 1 else ''}, "
          f"{config.frames / (end - start):.1f} frames/s{steady}")
    return 0
