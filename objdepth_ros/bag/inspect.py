"""`inspect_bag` (`objdepth bag info`): scan a whole bag against the schema and list every violation,
instead of stopping at the first as the readers do.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..msgs.convert import (
    camera_info_to_K,
    compressed_to_array,
    objects_from_detection3d_array,
)
from .readers import OpenBag, decode_part, frame_groups, read_mounts, select_topics
from .schema import (
    COMPRESSED_IMAGE,
    GT_TOPICS,
    LEGACY_PREDICTION_TOPICS,
    MOUNT_TOPIC,
    PREDICTION_TOPICS,
    BagSchemaError,
    TopicSpec,
    check_frame_group,
)

MAX_VIOLATIONS = 20
SCHEMA_TOPICS = frozenset(s.topic for s in GT_TOPICS + PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS
                           + (MOUNT_TOPIC,))


@dataclass
class TopicReport:
    """One topic of a bag: type, message count, mean rate over its span (None for < 2 messages)."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float | None
    in_schema: bool


@dataclass
class BagReport:
    """What `objdepth bag info` shows: contents of a bag and every way it violates the schema."""

    path: Path
    topics: list[TopicReport] = field(default_factory=list)
    duration_s: float = 0.0
    frames: int = 0  # paired image + CameraInfo (ground truth)
    predictions: int = 0  # paired depth + CameraInfo (outputs)
    resolution: tuple[int, int] | None = None  # (width, height) of the images
    K: np.ndarray | None = None  # intrinsics of the first frame
    objects_per_frame: tuple[int, float, int] | None = None  # min, mean, max over frames with /gt/objects
    violations: list[str] = field(default_factory=list)
    more_violations: int = 0  # violations beyond the first MAX_VIOLATIONS

    @property
    def ok(self) -> bool:
        return not self.violations


def _scan(bag: OpenBag, report: BagReport, specs: Sequence[TopicSpec], anchors: tuple[str, str],
          violation: Callable[[BagSchemaError], None], stats: Callable[[str, int], None] | None,
          mounts: dict[str, tuple[str, np.ndarray]] | None = None) -> list[int]:
    """Check every frame group of one schema (ground truth or predictions); returns objects per frame."""
    mounts = mounts or {}
    chosen = select_topics(bag, specs, anchors, violation)
    object_counts: list[int] = []
    for stamp, group in frame_groups(bag.messages(list(chosen), stats), chosen, anchors, violation):
        if not all(a in group for a in anchors) or any(m is None for _, m in group.values()):
            continue  # already reported
        spec, anchor = group[anchors[0]]
        try:
            size = (compressed_to_array(anchor).shape[1::-1] if spec.msgtype == COMPRESSED_IMAGE
                    else (int(anchor.width), int(anchor.height)))
            K = decode_part(group, "camera_info", stamp, camera_info_to_K)
            objects = decode_part(group, "objects", stamp, objects_from_detection3d_array)
        except BagSchemaError as err:
            violation(err)
            continue
        except ValueError as err:
            violation(BagSchemaError(f"stamp {stamp} ns: {err}", spec.topic))
            continue
        frame_id = str(anchor.header.frame_id)
        bases = frozenset(m[0] for c, m in mounts.items() if c == frame_id)
        check_frame_group(stamp, group, frame_id, size, violation, bases)
        if anchors[0] == "depth":
            report.predictions += 1
            continue
        report.frames += 1
        if report.resolution is None:
            report.resolution, report.K = size, K
        if objects is not None:
            object_counts.append(len(objects))
    return object_counts


def inspect_bag(path: str | os.PathLike) -> BagReport:
    """Scan a whole bag (streaming) and report its contents and schema violations; never raises on them.

    A bag is checked as ground truth when it has an image topic or no prediction depth topic, and as a
    recording of predictions when it has /objdepth/depth/image (or the older /objdepth/depth; both when it
    has both).
    """
    report = BagReport(path=Path(path))

    def violation(err: BagSchemaError) -> None:
        if len(report.violations) < MAX_VIOLATIONS:
            report.violations.append(str(err))
        else:
            report.more_violations += 1

    try:
        bag = OpenBag(path)
    except BagSchemaError as err:
        violation(err)
        return report
    times: dict[str, list[int]] = {}

    def stats(topic: str, log_ns: int) -> None:
        span = times.setdefault(topic, [log_ns, log_ns, 0])
        span[0], span[1], span[2] = min(span[0], log_ns), max(span[1], log_ns), span[2] + 1

    has_pred = any(s.topic in bag.topics for s in PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS if s.part == "depth")
    has_gt = any(s.topic in bag.topics for s in GT_TOPICS if s.part == "image") or not has_pred
    try:
        if has_gt:
            counts = _scan(bag, report, GT_TOPICS, ("image", "camera_info"), violation, stats)
            if counts:
                report.objects_per_frame = (min(counts), float(np.mean(counts)), max(counts))
        if has_pred:
            _scan(bag, report, PREDICTION_TOPICS + LEGACY_PREDICTION_TOPICS, ("depth", "camera_info"), violation,
                  None if has_gt else stats, read_mounts(bag))
    except BagSchemaError as err:  # truncated or corrupt part way: report what was read
        violation(err)
    finally:
        bag.close()
    for topic, msgtype in sorted(bag.topics.items()):
        first, last, count = times.get(topic, (0, 0, 0))
        rate = (count - 1) / ((last - first) / 1e9) if count > 1 and last > first else None
        report.topics.append(TopicReport(topic, msgtype, count, rate, topic in SCHEMA_TOPICS))
    if times:
        report.duration_s = (max(t[1] for t in times.values()) - min(t[0] for t in times.values())) / 1e9
    return report
