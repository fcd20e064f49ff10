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


def format_report(report) -> str:
    """The `bag info` text of a `bag.inspect.BagReport`: summary lines, a topic table, the schema verdict."""
    lines = [f"bag        {report.path}", f"duration   {report.duration_s:.2f} s",
             f"frames     {report.frames}" + (f"   predictions {report.predictions}" if report.predictions else "")]
    if report.resolution:
        lines.append(f"resolution {report.resolution[0]} x {report.resolution[1]}")
    if report.K is not None:
        K = report.K
        lines.append(f"intrinsics fx {K[0, 0]:.3f}  fy {K[1, 1]:.3f}  cx {K[0, 2]:.3f}  cy {K[1, 2]:.3f}")
    if report.objects_per_frame:
        lo, mean, hi = report.objects_per_frame
        lines.append(f"objects    per frame min {lo}  mean {mean:.2f}  max {hi}")
    width = max([len(t.topic) for t in report.topics] + [5])
    type_width = max([len(t.msgtype) for t in report.topics] + [4])
    lines += ["", f"{'topic':<{width}}  {'type':<{type_width}}  {'count':>6}  {'rate':>9}"]
    for t in report.topics:
        rate = f"{t.rate_hz:.2f} Hz" if t.rate_hz is not None else "-"
        mark = "" if t.in_schema else "  (not in schema)"
        lines.append(f"{t.topic:<{width}}  {t.msgtype:<{type_width}}  {t.count:>6}  {rate:>9}{mark}")
    lines.append("")
    if report.ok:
        lines.append("schema     OK")
    else:
        total = len(report.violations) + report.more_violations
        lines.append(f"schema     VIOLATED ({total} problem{'s' if total > 1 else ''})")
        lines += [f"  - {v}" for v in report.violations]
        if report.more_violations:
            lines.append(f"  ... and {report.more_violations} more")
    return "\n".join(lines)


def _info(args: argparse.Namespace) -> int:
    from ..bag.inspect import inspect_bag

    try:
        report = inspect_bag(args.bag)
    except FileNotFoundError as err:
        print(f"objdepth bag info: {err}", file=sys.stderr)
        return 1
    print(format_report(report))
    return 0 if report.ok else 1
