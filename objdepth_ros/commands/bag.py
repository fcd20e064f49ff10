"""`objdepth bag info BAG`: what a bag holds and whether it follows the project's bag schema."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    bag = subparsers.add_parser("bag", help="inspect bags of the project's schema",
                                description="Inspect rosbag2/MCAP bags against the project's bag schema.")
    actions = bag.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    info = actions.add_parser(
        "info",
        help="topics, counts, rates, resolution, intrinsics, objects per frame and the schema verdict",
        description="Scan a bag and print its topics (type, count, rate), the frame count, image resolution, "
        "intrinsics and objects per frame, then every schema violation. Exit status 0 when the bag follows "
        "the schema, 1 when it does not or cannot be read.",
    )
    info.add_argument("bag", type=Path, help="rosbag2 folder or .mcap file")
    info.set_defaults(func=_info)


def _info(args: argparse.Namespace) -> int:
    from ..data.bag import inspect_bag

    try:
        report = inspect_bag(args.bag)
    except FileNotFoundError as err:
        print(f"objdepth bag info: {err}", file=sys.stderr)
        return 1
    print(report.format())
    return 0 if report.ok else 1
