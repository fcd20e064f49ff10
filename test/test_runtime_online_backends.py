"""Online fine-tuning beside every installed inference backend: hundreds of frames, weight swaps, then a signal.

OpenVINO loaded beside torch training once killed a later test with SIGSEGV: its CPU plugins left the thread's
alternate signal stack on unmapped memory, and the next SIGINT died there (bench/openvino_sigaltstack.py,
docs/node.md). Each backend runs the node's loop here (`Perception.process`, the `OnlineAdapter` training in
its own thread on the offered windows, its verified weights swapped in between frames, so the ONNX backends
re-export and reload in the background) in a child process, so that a crash fails one test and not the
suite; then the child raises SIGINT with a Python handler installed, as Ctrl-C or the trainer's stop would.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

FRAMES = 200
BACKENDS = [b for b, module in (("torch", None), ("onnxruntime", "onnxruntime"), ("openvino", "openvino"),
                                ("auto", None))
            if module is None or __import__("importlib.util").util.find_spec(module) is not None]


def child(backend: str, frames: int) -> dict:
    """The node's frame loop with online fine-tuning on `backend` (runs in the child process)."""
    import math

    import numpy as np
    import torch
    from test_train_helpers import TINY_MODEL

    from objdepth_ros.model.config import ModelConfig
    from objdepth_ros.model.networks import build_models
    from objdepth_ros.runtime.adapter import AdapterConfig, OnlineAdapter
    from objdepth_ros.runtime.perception import Perception, PerceptionConfig
    from objdepth_ros.synth.config import config_from_dict
    from objdepth_ros.synth.world import generate_drive

    torch.set_num_threads(1)
    drive = list(generate_drive(config_from_dict({"frames": 12, "camera": {"width": 320, "height": 96}}), 3))
    said: list[str] = []
    torch.manual_seed(0)
    models = build_models(ModelConfig.from_dict(TINY_MODEL))  # the training tests' tiny networks at 128x64
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in drive])
    p = Perception(models.eval(), PerceptionConfig(backend=backend, precision="fp32"), log=said.append)
    # weights every 8th verified step: enough swaps to cover the re-export path, few enough that the exports
    # (seconds of CPU each) do not dominate the test on 2 shared cores
    adapter = OnlineAdapter(p.models, AdapterConfig(lr=1e-4, swap_every=8))
    adapter.start()
    finite, loaded = True, 0
    for i in range(frames):
        f = drive[i % len(drive)]
        weights = adapter.take_weights()
        if weights is not None:
            p.load_weights(weights)
            loaded += 1
        r = p.process(f.stamp_ns + i * 10**8, f.image, f.K, f.frame_id)
        finite &= bool(np.isfinite(r.prediction.depth).all()) and all(math.isfinite(v) for v in r.timings.values())
        adapter.offer(list(p.window))
    adapter.stop()
    p.finish_swaps()
    ran: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: ran.append(signum))
    signal.raise_signal(signal.SIGINT)
    return {"backend": p.backend_choice.backend, "frames": p.counters["frames"], "finite": finite,
            "steps": adapter.steps, "loaded": loaded, "swaps": p.swaps, "error": adapter.last_error,
            "handler_ran": bool(ran)}


@pytest.mark.parametrize("backend", BACKENDS)
def test_online_finetuning_beside_each_backend_survives_frames_swaps_and_a_signal(backend, tmp_path):
    code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import test_runtime_online_backends as t; print(json.dumps(t.child({backend!r}, {FRAMES})))")
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "OMP_WAIT_POLICY": "PASSIVE"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
    died = f" (killed by {signal.Signals(-proc.returncode).name})" if proc.returncode < 0 else ""
    assert proc.returncode == 0, f"exit {proc.returncode}{died}: {proc.stderr[-2000:]}"
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["frames"] == FRAMES and out["finite"] and out["handler_ran"]
    assert out["error"] is None and out["steps"] > 0 and out["loaded"] > 0  # it trained, and inference took it
    if out["backend"] != "torch":  # the exported networks followed the new weights (re-exported, reloaded)
        assert out["swaps"] > 0
    if backend != "auto":
        assert out["backend"] == backend
