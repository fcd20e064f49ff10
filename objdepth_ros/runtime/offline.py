"""Offline inference over a bag: the node's pipeline without ROS, writing the node's output topics.

`objdepth infer` and the replay evaluation use this, so a recording of the live node and an offline run
over the same bag hold the same predictions (same `Perception` code, same topic names and encodings).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..bag.readers import read_frames
from ..bag.writer import BagWriter
from ..viz.colormaps import colorize_depth
from .perception import Perception


def infer_bag(
    perception: Perception,
    bag: str | Path,
    out: str | Path,
    *,
    colormap: bool = True,
    overwrite: bool = False,
    progress: bool = True,
    odom_frame: str = "odom",
    base_frame: str = "base_link",
    T_base_camera: np.ndarray | None = None,
) -> int:
    """Run `perception` over every frame of `bag` and write the predictions to `out` (atomically).

    The odometry is written as the node writes it: of `base_frame` in `odom_frame`, with the camera mount
    `T_base_camera` (None: the default, KITTI's camera on its car) on /tf_static. Returns the frames written.
    """
    count = 0
    perception.warm_up()
    max_depth = float(perception.models.config.max_depth)
    with BagWriter(out, overwrite=overwrite, odom_frame=odom_frame, base_frame=base_frame,
                   T_base_camera=T_base_camera) as writer:
        for frame in tqdm(read_frames(bag), desc=f"infer {Path(bag).name}", unit="frame", disable=not progress):
            result = perception.process(frame.stamp_ns, frame.image, frame.K, frame.frame_id)
            pred = result.prediction
            writer.write_prediction(
                pred, colorize_depth(pred.depth, max_depth) if colormap else None, speeds=result.speeds
            )
            count += 1
    return count
