"""`objdepth viz`: PNG panels, a contact sheet and an MP4 of a prediction bag (with ground truth) or a drive."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "viz",
        help="draw depth, cuboids, error maps and a top view of a bag as PNGs / MP4",
        description="For a bag of predictions (objdepth infer, or a node recording), optionally paired by stamp "
        "with a ground-truth bag, write one PNG panel per frame: the image with projected cuboids (colour by "
        "class, track id, moving/static), the colorized depth (near = warm), the relative error against the "
        "ground-truth depth (diverging map: blue too near, red too far) and a top view with boxes and the camera "
        "path; plus OUT/contact_sheet.png and, with --video, OUT/video.mp4. A plain ground-truth bag "
        "(objdepth synth, kitti2mcap) shows its own boxes and depth.",
    )
    p.add_argument("bag", type=Path, help="prediction bag (/objdepth/*) or ground-truth bag (/camera/*, /gt/*)")
    p.add_argument("--out", type=Path, required=True, help="output folder (frames/, contact_sheet.png, video.mp4)")
    p.add_argument("--gt", type=Path, help="ground-truth bag to pair with the predictions by stamp")
    p.add_argument("--video", action="store_true", help="also write OUT/video.mp4 (H.264)")
    p.add_argument("--every", type=int, default=1, metavar="N", help="draw every N-th frame (default 1)")
    p.add_argument("--sheet", type=int, default=12, metavar="N", help="panels on the contact sheet (default 12)")
    p.add_argument("--max-depth", type=float, default=80.0, help="depth cap in metres for colours and errors (80)")
    p.add_argument("--fps", type=float, default=10.0, help="video rate before --every thinning (10 = KITTI)")
    p.add_argument("--overwrite", action="store_true", help="replace frames left in OUT by an earlier run")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from ..bag.schema import BagSchemaError
    from ..viz.render import visualize_bag

    for name, value in (("--every", args.every), ("--sheet", args.sheet)):
        if value < 1:
            print(f"objdepth viz: {name} must be at least 1, got {value}", file=sys.stderr)
            return 2
    try:
        result = visualize_bag(args.bag, args.out, gt=args.gt, video=args.video, every=args.every,
                               sheet_size=args.sheet, max_depth=args.max_depth, fps=args.fps,
                               overwrite=args.overwrite)
    except (BagSchemaError, FileNotFoundError, FileExistsError, RuntimeError, ValueError) as err:
        print(f"objdepth viz: {err}", file=sys.stderr)
        return 1
    if not result.frames:
        print(f"objdepth viz: {args.bag} holds no frame", file=sys.stderr)
        return 1
    print(f"wrote {len(result.frames)} panels to {args.out / 'frames'}")
    if result.unpaired:
        print(f"objdepth viz: warning: {result.unpaired} predictions have no ground-truth frame with the same stamp "
              "(drawn without ground truth)", file=sys.stderr)
    if result.sheet:
        print(f"wrote {result.sheet}")
    if result.video:
        print(f"wrote {result.video}")
    return 0
