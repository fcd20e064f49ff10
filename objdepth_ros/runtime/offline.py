"""Offline inference over a bag: the node's pipeline without ROS, writing the node's output topics.

`objdepth infer` and the replay evaluation use this, so a recording of the live node and an offline run
over the same bag hold the same predictions (same `Perception` code, same topic names and encodings).
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from ..data.bag import BagWriter, read_frames
from .perception import Perception, colorize_depth


def infer_bag(
    perception: Perception,
    bag: str | Path,
    out: str | Path,
    *,
    colormap: bool = True,
    overwrite: bool = False,
    progress: bool = True,
) -> int:
    """Run `perception` over every frame of `bag` and write the predictions to `out` (atomically).

    Returns the number of frames written.
    """
    count = 0
    perception.warm_up()
    max_depth = float(perception.models.config.max_depth)
    with BagWriter(out, overwrite=overwrite) as writer:
        for frame in tqdm(read_frames(bag), desc=f"infer {Path(bag).name}", unit="frame", disable=not progress):
            result = perception.process(frame.stamp_ns, frame.image, frame.K, frame.frame_id)
            pred = result.prediction
            writer.write_prediction(
                pred, colorize_depth(pred.depth, max_depth) if colormap else None, speeds=result.speeds
            )
            count += 1
    return count
