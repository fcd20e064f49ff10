"""The demo's live step: one test drive played into the ROS 2 node in this process (recording on), and the
recording compared with offline inference of the same frames. The only part of the demo that starts
rclpy (through `ros/`)."""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any


def replay_through_node(checkpoint: Path, bag: Path, record: Path, *, rate: float, queue: int, domain_id: int,
                        device: str = "cpu", timeout_s: float = 600.0) -> dict[str, Any]:
    """Play `bag`'s camera topics live into the objdepth node (recording to `record`); returns counters.

    Everything runs in this process on ROS domain `domain_id`: the node as `objdepth_node` runs it, the
    player as `objdepth play` does. Waits until the node has handled every played image. The node's input is
    reliable (`input_reliability`): with the camera's best-effort default, Fast DDS lost 3 and 11 of 50 frames
    on a 2-core VM, and since the node's scale estimate carries over frames, the recording then differed from
    offline inference (0.11 m) on frames that did arrive.
    """
    from rclpy.parameter import Parameter

    from ..ros.node import PerceptionNode
    from ..ros.player import BagPlayer
    from ..ros.session import RosSession

    if record.exists():
        shutil.rmtree(record) if record.is_dir() else record.unlink()
    topics = ["/camera/image_raw", "/camera/camera_info"]
    params = {"checkpoint": str(checkpoint), "record.path": str(record), "queue_size": queue, "status_period_s": 0.0,
              "device": device, "input_reliability": "reliable"}
    with RosSession(domain_id=domain_id, threads=3) as ros:
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        node = PerceptionNode(context=ros.context, parameter_overrides=overrides, cli_args=[
            "--ros-args", "-r", f"image:={topics[0]}", "-r", f"camera_info:={topics[1]}"])
        ros.add(node)
        player = BagPlayer(ros.node("objdepth_player"), bag, rate=rate, topics=topics)
        try:
            matched = player.wait_for_subscribers(20.0, topics)
            stats = player.play()
        finally:
            player.close()
        images = stats.published["/camera/image_raw"]
        deadline = time.monotonic() + timeout_s
        c = node.counters
        seen, since = -1, time.monotonic()
        while time.monotonic() < deadline:
            handled = c["processed"] + c["bad_input"] + c["errors"] + c["dropped_queue"]
            if handled >= images:
                break
            if c["images"] != seen:
                seen, since = c["images"], time.monotonic()
            elif handled >= seen and time.monotonic() - since > 5.0:
                break  # nothing waits in the node and nothing arrives: the rest was lost on the way
            time.sleep(0.1)
        status = node.status()
        node.close()
    return {"played_images": images, "subscribers_matched": matched, "received_images": status["images"],
            "processed": status["processed"], "recorded": status["recorded"], "dropped_queue": status["dropped_queue"],
            "bad_input": status["bad_input"], "errors": status["errors"],
            "latency_ms_mean": status["latency_ms_mean"], "scale": status["scale"]}


def compare_recordings(live: Path, offline: Path) -> dict[str, Any]:
    """How far the live node's recorded depth is from offline inference of the same frames (per stamp)."""
    import numpy as np

    from ..bag.readers import read_predictions

    ref = {p.stamp_ns: p.depth for p in read_predictions(offline)}
    diffs, common, count = [], 0, 0
    for p in read_predictions(live):
        count += 1
        if p.stamp_ns in ref:
            common += 1
            a, b = ref[p.stamp_ns], p.depth
            ok = np.isfinite(a) & np.isfinite(b) & (a > 0)
            diffs.append(float(np.abs(a[ok] - b[ok]).max()) if ok.any() else 0.0)
    return {"live_frames": count, "offline_frames": len(ref), "common_frames": common,
            "max_abs_depth_difference_m": max(diffs) if diffs else None}
