"""`objdepth synth`: render a synthetic drive with exact ground truth into a bag of the project's schema."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must be WIDTHxHEIGHT in pixels, e.g. 640x192, got {text!r}") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"--size {text}: width and height must be at least 8 pixels")
    return w, h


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
    start = time.perf_counter()
    with BagWriter(args.out, overwrite=args.force) as writer:
        frames = generate_drive(config, args.seed)
        for frame in tqdm(frames, total=config.frames, desc="synth", unit="frame", dynamic_ncols=True):
            writer.write_frame(frame)
    elapsed = time.perf_counter() - start
    print(f"wrote {args.out}: {config.frames} frames, {config.camera.width}x{config.camera.height}, "
          f"seed {args.seed}, {config.frames / elapsed:.1f} frames/s")
    return 0
