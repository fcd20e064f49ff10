"""`objdepth kitti2mcap`: KITTI raw drives (and the KITTI object benchmark) to bags of the project's schema."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cameras(text: str) -> tuple[int, ...]:
    try:
        cameras = tuple(sorted({int(c) for c in text.split(",") if c.strip()}))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--cameras takes a comma list of 2 and 3, got {text!r}") from None
    if not cameras or not set(cameras) <= {2, 3}:
        raise argparse.ArgumentTypeError(f"--cameras takes 2 (left colour) and/or 3 (right colour), got {text!r}")
    return cameras


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "kitti2mcap",
        help="convert KITTI raw drives (and the object benchmark) into bags",
        description="Convert each KITTI raw drive under --raw (ROOT/YYYY_MM_DD/<drive>_sync with the day's "
        "calib_*.txt) into one bag per colour camera, OUT/<drive> (camera 2) and OUT/<drive>_image_03 "
        "(camera 3): rectified images, CameraInfo, lidar ground-truth depth (Monodepth2's Eigen protocol), "
        "tracklet boxes in the camera frame, OXTS "
        "camera odometry, and instance masks when the drive has instances_0N/. A fragment without oxts/ and/or "
        "image_0N/timestamps.txt converts with a warning: a depth-only bag (no /gt/odom), stamped at the "
        "nominal 10 Hz where it has no stamps. Finished bags are skipped, so "
        "an interrupted run resumes; a drive with missing or malformed files is reported and skipped. "
        "Exit status 1 when any drive failed.",
    )
    p.add_argument("--raw", type=Path, metavar="ROOT", help="KITTI raw root (holds the YYYY_MM_DD folders)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="folder for the bags")
    p.add_argument("--drives", nargs="+", metavar="DRIVE",
                   help="only these drives, e.g. 2011_09_26_drive_0002_sync (default: all under ROOT)")
    p.add_argument("--split", type=Path, metavar="FILE",
                   help="convert only the frames of a split file ('YYYY_MM_DD/<drive>_sync FRAME l|r' lines, "
                   "e.g. ../shared/data/kitti_splits/eigen/test_files.txt); l = camera 2, r = camera 3")
    p.add_argument("--cameras", type=_cameras, metavar="2,3",
                   help="colour cameras to convert (default: 2; with --split: the sides the split names)")
    p.add_argument("--neighbors", type=int, default=0, metavar="N",
                   help="with --split, also convert the N frames before and after each split frame (the "
                   "temporal context self-supervised training needs); default 0")
    p.add_argument("--velodyne-depth", action="store_true",
                   help="store velodyne x as depth like Monodepth2's exported gt_depths.npz (default: camera z)")
    p.add_argument("--exact-pixels", action="store_true",
                   help="put lidar points at round(u), round(v) (default: round - 1, the KITTI/Eigen convention)")
    p.add_argument("--image-format", choices=("raw", "png", "jpeg"), default="raw",
                   help="raw rgb8 images (default) or compressed png/jpeg (smaller bags)")
    p.add_argument("--frame-id", metavar="ID",
                   help="header frame_id (default camera_color_left / camera_color_right)")
    p.add_argument("--object", type=Path, metavar="ROOT",
                   help="also convert the KITTI object benchmark ROOT/training/{image_2,label_2,calib} into "
                   "OUT/kitti_object_training (or OUT/kitti_object_<split name> with --object-split)")
    p.add_argument("--object-split", type=Path, metavar="FILE",
                   help="ids file for --object, one frame id per line (e.g. the val1 split's train.txt / val.txt)")
    p.add_argument("--overwrite", action="store_true", help="convert again even where a bag exists")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..kitti.convert import ConvertOptions, convert_object, convert_raw

    if args.raw is None and args.object is None:
        print("objdepth kitti2mcap: give --raw ROOT (KITTI raw drives) and/or --object ROOT (object benchmark)",
              file=sys.stderr)
        return 2
    if args.neighbors < 0:
        print("objdepth kitti2mcap: --neighbors must be >= 0", file=sys.stderr)
        return 2
    cameras = args.cameras or ((2, 3) if args.split else (2,))
    options = ConvertOptions(cameras=cameras, neighbors=args.neighbors, velodyne_depth=args.velodyne_depth,
                             eigen_pixel_shift=not args.exact_pixels, image_format=args.image_format,
                             overwrite=args.overwrite, frame_id=args.frame_id, progress=not args.no_progress)
    outcomes = []
    try:
        if args.raw is not None:
            outcomes += convert_raw(args.raw, args.out, args.drives, args.split, options)
        if args.object is not None:
            name = f"kitti_object_{args.object_split.stem}" if args.object_split else "kitti_object_training"
            outcomes.append(convert_object(args.object, args.out / name, args.object_split, options))
    except (FileNotFoundError, ValueError) as exc:
        print(f"objdepth kitti2mcap: {exc}", file=sys.stderr)
        return 2
    if not outcomes:
        print("objdepth kitti2mcap: nothing to convert (no drives found, or the split names none of them)",
              file=sys.stderr)
        return 1
    for o in outcomes:
        what = f"{o.drive} camera {o.camera}"
        if o.status == "written":
            print(f"written  {what}: {o.frames} frames -> {o.path}")
            if o.warning:
                print(f"warning  {what}: {o.warning}", file=sys.stderr)
        elif o.status == "skipped":
            print(f"skipped  {what}: {o.path} exists (converted before; --overwrite converts again)")
        else:
            print(f"FAILED   {what}: {o.message}", file=sys.stderr)
    failed = sum(o.status == "failed" for o in outcomes)
    if failed:
        print(f"objdepth kitti2mcap: {failed} of {len(outcomes)} conversions failed (see above); fix or remove "
              "those drives and run again: finished bags are kept", file=sys.stderr)
    return 1 if failed else 0
