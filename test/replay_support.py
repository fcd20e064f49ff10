"""A bag played into a live `objdepth_node` with recording on, as README "Replaying and evaluating a bag"
tells a user to do (shared by test_ros_replay and test_kitti_real_path)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def replay_through_node(bag: Path, checkpoint: Path, params: Path, recording: Path, env: dict, frames: int,
                        wait_s: float) -> list[str]:
    """Start the node (large queue, reliable input, status every 0.5 s, recording to `recording`), play `bag`
    into it at its own rate, wait up to `wait_s` for the log line that counts `frames` processed, stop it with
    Ctrl-C (which finalises the recording) and return its log lines; the test fails if any step does."""
    node = subprocess.Popen(
        [sys.executable, "-m", "objdepth_ros.ros.main", "--ros-args", "--params-file", str(params),
         "-p", f"checkpoint:={checkpoint}", "-p", f"record.path:={recording}", "-p", "queue_size:=100",
         "-p", "input_reliability:=reliable", "-p", "status_period_s:=0.5",
         "-r", "image:=/camera/image_raw", "-r", "camera_info:=/camera/camera_info"],
        env=env, stderr=subprocess.PIPE, text=True)
    try:
        play = subprocess.run([sys.executable, "-m", "objdepth_ros.cli", "play", str(bag), "--wait-subscribers",
                               "60", "--wait-for", "/camera/image_raw", "/camera/camera_info"],
                              env=env, capture_output=True, text=True, timeout=120)
        assert play.returncode == 0, play.stderr
        # the node reports its counters in the log; stop it once every frame went through
        end, log = time.monotonic() + wait_s, []
        while time.monotonic() < end:
            line = node.stderr.readline()
            log.append(line)
            if f"processed {frames}," in line:
                break
        else:
            pytest.fail("".join(log[-20:]))
        node.send_signal(signal.SIGINT)
        _, err = node.communicate(timeout=60)
    finally:
        if node.poll() is None:
            node.kill()
    assert node.returncode == 0, err
    return log
