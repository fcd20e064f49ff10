"""Which frames an evaluation scores, and which prediction goes with each: split selection and stamp pairing.

Predictions (`/objdepth/*`, from `objdepth infer` or a node recording) and ground truth (`/gt/*`) pair by
header stamp; every ground-truth frame needs a prediction of the same stamp, and without a split every
prediction needs a ground-truth frame. With a KITTI split list, only its frames count: a line
"date/drive_sync N side" selects the N-th frame (0-based, stamp order) of the ground-truth bag named after
the drive (`<drive>` or `<drive>.mcap`; `<drive>_image_03` for side r). Errors name the bag and its role
(`--gt` / `--pred`) as the command line gives them.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from tqdm import tqdm

from ..bag.readers import read_frames, read_predictions
from ..bag.schema import BagSchemaError
from ..kitti.splits import bag_drive_name, read_split, same_drive, split_key


def stamps_list(stamps: list[int], limit: int = 8) -> str:
    shown = ", ".join(str(s) for s in stamps[:limit])
    return f"{shown}{f' and {len(stamps) - limit} more' if len(stamps) > limit else ''}"


def _reading(path: Path, role: str, frames: Iterator) -> Iterator:
    """Iterate a bag reader, naming the bag and its role in any schema error."""
    try:
        yield from frames
    except BagSchemaError as err:
        raise ValueError(f"{role} {path}: {err}") from err


def split_selection(gt_paths: list[Path], split: Path | None) -> list[set[int] | None]:
    """Per ground-truth bag, the frame indices the split selects (None = all frames)."""
    if split is None:
        return [None] * len(gt_paths)
    entries = read_split(split)
    if not entries:
        raise ValueError(f"{split}: the split list is empty")
    names = [bag_drive_name(p) for p in gt_paths]
    chosen: list[set[int]] = [set() for _ in gt_paths]
    unmatched = []
    for e in entries:
        key = split_key(e.drive, e.side)
        hits = [i for i, n in enumerate(names) if same_drive(n, key)]
        if not hits:
            unmatched.append(f"{key} {e.frame}")
        for i in hits:
            chosen[i].add(e.frame)
    if unmatched:
        raise ValueError(f"{len(unmatched)} split entries name no ground-truth bag given with --gt "
                         f"(bags are matched by name: {', '.join(sorted(set(names)))}): {', '.join(unmatched[:8])}"
                         f"{' ...' if len(unmatched) > 8 else ''}")
    return chosen


def gt_frames(paths: list[Path], split: Path | None, part: str) -> Iterator[tuple[str, object]]:
    """(bag name, Frame) of every selected ground-truth frame, bags in the given order."""
    for path, chosen in zip(paths, split_selection(paths, split), strict=True):
        if chosen is not None and not chosen:
            continue  # the split names no frame of this bag
        name = bag_drive_name(path)
        n = -1
        frames = read_frames(path, require=("image", "camera_info", part))
        for n, frame in enumerate(_reading(path, "--gt", frames)):
            if chosen is None or n in chosen:
                yield name, frame
        if chosen is not None and chosen and max(chosen) > n:
            missing = sorted(i for i in chosen if i > n)
            raise ValueError(f"the split selects frames {missing[:8]} of {path}, which has only {n + 1} frames")


def pred_stamps(paths: list[Path]) -> dict[int, int]:
    """Stamp -> index of the prediction bag that holds it (one streaming pass, depth images dropped)."""
    where: dict[int, int] = {}
    dup = []
    for i, path in enumerate(paths):
        for pred in _reading(path, "--pred", read_predictions(path)):
            if pred.stamp_ns in where:
                dup.append(pred.stamp_ns)
            where[pred.stamp_ns] = i
    if dup:
        raise ValueError(f"the prediction bags hold stamps {stamps_list(dup)} more than once")
    if not where:
        raise ValueError(f"the prediction bag(s) {', '.join(map(str, paths))} hold no prediction")
    return where


class PredCursor:
    """Forward-reading cursors over sorted prediction bags; reopens a bag if asked for an earlier stamp."""

    def __init__(self, paths: list[Path]) -> None:
        self.paths = paths
        self.iters: dict[int, Iterator] = {}
        self.last: dict[int, object] = {}

    def get(self, bag: int, stamp: int):
        last = self.last.get(bag)
        if last is None or last.stamp_ns > stamp:
            self.iters[bag] = _reading(self.paths[bag], "--pred", read_predictions(self.paths[bag]))
            last = None
        while last is None or last.stamp_ns < stamp:
            last = next(self.iters[bag])
        self.last[bag] = last
        return last


def check_pairs(gt_stamps: list[int], pred_stamps: dict[int, int], split: Path | None) -> None:
    """Every ground-truth frame has a prediction; without a split, every prediction has a frame."""
    missing = [s for s in gt_stamps if s not in pred_stamps]
    if missing:
        raise ValueError(f"{len(missing)} ground-truth frames have no prediction with the same stamp: "
                         f"stamps {stamps_list(missing)} ns")
    if split is None:
        extra = sorted(set(pred_stamps) - set(gt_stamps))
        if extra:
            raise ValueError(f"{len(extra)} predictions have no ground-truth frame with the same stamp: "
                             f"stamps {stamps_list(extra)} ns (pass --split to evaluate a subset)")


def paired_small(pred_paths: list[Path], gt_paths: list[Path], split: Path | None, part: str,
                 desc: str) -> list[tuple[str, object, object]]:
    """(bag name, Frame without images, Prediction without depth) pairs for odometry and objects."""
    preds = {}
    for path in pred_paths:
        for p in _reading(path, "--pred", read_predictions(path)):
            if p.stamp_ns in preds:
                raise ValueError(f"the prediction bags hold stamp {p.stamp_ns} more than once")
            p.depth = None  # keep memory small: only objects and odometry are needed
            preds[p.stamp_ns] = p
    gts = []
    for name, frame in tqdm(gt_frames(gt_paths, split, part), desc=desc, unit="frame"):
        frame.image = frame.depth = frame.instances = None
        gts.append((name, frame))
    if not gts:
        raise ValueError("no ground-truth frame was selected")
    check_pairs([f.stamp_ns for _, f in gts], dict.fromkeys(preds, 0), split)
    return [(name, f, preds[f.stamp_ns]) for name, f in gts]
