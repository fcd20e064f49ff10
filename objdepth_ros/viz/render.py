"""`visualize_bag`: a prediction bag (optionally paired by stamp with a ground-truth bag) or a plain
ground-truth bag into one PNG panel per frame, a contact sheet and optionally an H.264 MP4."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..bag.readers import read_frames, read_predictions
from ..bag.schema import BagSchemaError, prediction_topic
from ..evaluation.depth import MAX_DEPTH
from ..records import Frame, Prediction
from .panels import contact_sheet, render_panel, write_png
from .video import VideoWriter


@dataclass
class VizResult:
    """What `visualize_bag` wrote."""

    frames: list[Path] = field(default_factory=list)
    sheet: Path | None = None
    video: Path | None = None
    seen: int = 0  # frames read from the bag
    unpaired: int = 0  # predictions without a ground-truth frame of the same stamp


def _probe(iterator: Iterator, topic: str):
    """(first item, iterator) of a bag reader, or None when the bag lacks `topic` altogether."""
    try:
        first = next(iterator)
    except StopIteration:
        return None, iter(())
    except BagSchemaError as err:
        if err.topic == topic and "missing topic" in str(err):
            return None
        raise
    return first, iterator


def _chain(first, rest: Iterator) -> Iterator:
    if first is not None:
        yield first
    yield from rest


def _paired(preds: Iterator[Prediction], frames: Iterator[Frame] | None) -> Iterator[tuple[Frame | None, Prediction]]:
    """Merge-join predictions and frames on stamp (both in increasing stamp order, as bags are written)."""
    frame = next(frames, None) if frames is not None else None
    for pred in preds:
        while frame is not None and frame.stamp_ns < pred.stamp_ns:
            frame = next(frames, None)
        yield (frame if frame is not None and frame.stamp_ns == pred.stamp_ns else None), pred


def _clear_output(out: Path, overwrite: bool) -> None:
    frames_dir = out / "frames"
    old = sorted(frames_dir.glob("frame_*.png")) if frames_dir.is_dir() else []
    if old and not overwrite:
        raise FileExistsError(f"{frames_dir} already holds {len(old)} frames from an earlier run; "
                              "pass --overwrite to replace them or choose another --out")
    if old:
        shutil.rmtree(frames_dir)


def visualize_bag(bag: str | Path, out: str | Path, *, gt: str | Path | None = None, video: bool = False,
                  every: int = 1, sheet_size: int = 12, max_depth: float = MAX_DEPTH, fps: float = 10.0,
                  overwrite: bool = False, progress: bool = True) -> VizResult:
    """Render every `every`-th frame of `bag` into OUT/frames/frame_NNNNNN.png, OUT/contact_sheet.png and,
    with `video`, OUT/video.mp4.

    `bag` holds predictions (/objdepth/*) or is a plain ground-truth bag; `gt` adds ground truth (image,
    depth, boxes, odometry) paired by stamp. Without `gt`, a prediction bag's own camera images are used when
    it recorded them. Trajectories use every frame, also those not drawn.
    """
    if every < 1:
        raise ValueError(f"--every must be >= 1, got {every}")
    bag, out = Path(bag), Path(out)
    depth_topic = prediction_topic("depth").topic
    probed = _probe(read_predictions(bag), depth_topic)
    frames_src = gt if gt is not None else (bag if probed is not None else None)
    frames = None
    if frames_src is not None:
        frame_probe = _probe(read_frames(frames_src), "/camera/image_raw")
        if frame_probe is None and gt is not None:
            raise BagSchemaError(f"--gt {gt} has no camera image topic; give a ground-truth bag of the schema")
        frames = _chain(*frame_probe) if frame_probe is not None else None
    if probed is None:
        if frames_src is not None:
            raise BagSchemaError(f"{bag} holds no predictions ({depth_topic}), so --gt cannot pair with it; "
                                 "pass the ground-truth bag as BAG alone to view it")
        gt_probe = _probe(read_frames(bag), "/camera/image_raw")
        if gt_probe is None:
            raise BagSchemaError(f"{bag} has neither predictions ({depth_topic}) nor camera images "
                                 "(/camera/image_raw[/compressed]); nothing to draw")
        items: Iterator = ((f, None) for f in _chain(*gt_probe))
    else:
        items = _paired(_chain(*probed), frames)
    _clear_output(out, overwrite)
    result = VizResult()
    drawn: list[int] = []
    pred_path: list[np.ndarray] = []
    gt_path: list[np.ndarray] = []
    writer = VideoWriter(out / "video.mp4", fps / every) if video else None
    try:
        for n, (frame, pred) in enumerate(tqdm(items, desc=f"viz {bag.name}", unit="frame", disable=not progress)):
            result.seen += 1
            if pred is not None and frames is not None and frame is None:
                result.unpaired += 1
            if pred is not None and pred.T_odom_camera is not None:
                pred_path.append(pred.T_odom_camera)
            if frame is not None and frame.T_odom_camera is not None:
                gt_path.append(frame.T_odom_camera)
            if n % every:
                continue
            panel = render_panel(frame, pred, pred_path=pred_path, gt_path=gt_path, max_depth=max_depth,
                                 title=f"#{n}")
            result.frames.append(write_png(out / "frames" / f"frame_{n:06d}.png", panel))
            drawn.append(n)
            if writer is not None:
                writer.write(panel)
    except BaseException:
        if writer is not None:
            writer.close(keep=False)
        raise
    if writer is not None:
        writer.close()
        result.video = writer.path if writer.frames else None
    if drawn:  # the sheet reads its panels back from disk, so memory does not grow with the drive
        pick = np.unique(np.linspace(0, len(drawn) - 1, min(sheet_size, len(drawn))).round().astype(int))
        panels = [cv2.imread(str(result.frames[i]))[..., ::-1] for i in pick]
        sheet = contact_sheet(panels, labels=[f"#{drawn[i]}" for i in pick])
        result.sheet = write_png(out / "contact_sheet.png", sheet)
    return result
