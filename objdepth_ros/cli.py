"""The `objdepth` command: parses arguments and dispatches to one sub-command module per job.

Each module in `objdepth_ros.commands` exposes `register(subparsers)`, which adds its sub-command(s) and
sets `func` on the parsed namespace; `func(args)` returns the process exit status.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Sub-command modules, in the order `objdepth --help` lists them.
COMMAND_MODULES: list[str] = [
    "synth",
    "bag",
    "kitti",
    "train",
    "ros",
    "eval",
    "export",
    "viz",
    "demo",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="objdepth",
        description="3D-object-aided self-supervised monocular depth: data, training, evaluation, ROS 2 node.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"objdepth_ros.commands.{name}").register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
