"""runtime.parallel: the networks side by side in lanes give the outputs of the one-after-the-other path.

Lite networks at 160x64 with random weights and anchors fitted on a synthetic drive; real frames of the drive.
Two intra-op threads (one per lane) while a test runs, one again afterwards (conftest's setting).
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from test_runtime_export import lite_models

from objdepth_ros.runtime.parallel import Lanes, plan_lanes, resolve_parallel
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive


@pytest.fixture(autouse=True)
def two_threads(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def drive():
    return list(generate_drive(config_from_dict({"frames": 4, "camera": {"width": 320, "height": 96}}), 3))


@pytest.fixture(scope="module")
def models(drive):
    return lite_models(drive)


def run(models, drive, threads: int = 2, **config) -> tuple[Perception, list]:
    torch.set_num_threads(threads)
    p = Perception(copy.deepcopy(models), PerceptionConfig(precision="fp32", score_threshold=0.0, **config))
    results = [p.process(f.stamp_ns, f.image, f.K, f.frame_id) for f in drive]
    torch.set_num_threads(2)
    return p, results


def assert_same(a: list, b: list, objects_tol: float = 1e-6) -> None:
    """Equal depth and motion (to 1e-6); the same tracks, and scores and boxes (pixels, metres) to `objects_tol`,
    relative or absolute."""
    tol = objects_tol
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x.prediction.depth, y.prediction.depth, rtol=1e-6, atol=0)
        assert (x.T_t_to_s is None) == (y.T_t_to_s is None)
        if x.T_t_to_s is not None:
            np.testing.assert_allclose(x.T_t_to_s, y.T_t_to_s, rtol=0, atol=1e-6)
        np.testing.assert_allclose(x.prediction.T_odom_camera, y.prediction.T_odom_camera, rtol=0, atol=1e-6)
        assert [o.track_id for o in x.prediction.objects] == [o.track_id for o in y.prediction.objects]
        assert len(x.prediction.objects) > 0
        for o, q in zip(x.prediction.objects, y.prediction.objects):
            assert abs(o.score - q.score) <= tol
            np.testing.assert_allclose(np.r_[o.box2d, o.center, o.size], np.r_[q.box2d, q.center, q.size], rtol=tol,
                                       atol=tol)


def test_torch_networks_side_by_side_give_the_sequential_results(models, drive):
    seq, a = run(models, drive, parallel_networks="off")
    par, b = run(models, drive, parallel_networks="on")
    assert not seq.parallel and par.parallel and par.parallel_reason == "as configured"
    assert par.lane_plan.lanes == (("depth", "pose"), ("objects",)) and par.lane_plan.threads == (1, 1)
    # what the same networks give one after the other at the lanes' one thread each ...
    _, one = run(models, drive, threads=1, parallel_networks="off")
    assert_same(one, b)
    # ... and, against two threads one after the other, the same depth and motion; ObjectNet's PyTorch kernels
    # themselves round differently at 1 and 2 threads (raw outputs up to 2e-4 apart, whichever path runs them):
    # boxes to 1e-3 pixels / metres
    assert_same(a, b, objects_tol=1e-3)
    assert set(b[1].timings) == {"prepare", "depth", "pose", "objects", "tracking", "total"}
    assert all(b[1].timings[n] > 0 for n in ("depth", "pose", "objects"))
    # each lane computes on its one thread; this thread and threads started later keep the two
    assert [w.submit(torch.get_num_threads).result() for w in par._lanes._workers] == [1, 1]
    assert torch.get_num_threads() == 2
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as fresh:
        assert fresh.submit(torch.get_num_threads).result() == 2


def test_onnxruntime_networks_side_by_side_give_the_sequential_results(models, drive, tmp_path):
    pytest.importorskip("onnxruntime")
    from objdepth_ros.runtime.onnx_export import export_onnx

    folder = tmp_path / "onnx"
    export_onnx(models, folder)
    seq, a = run(models, drive, backend="onnxruntime", onnx_dir=str(folder), parallel_networks="off")
    par, b = run(models, drive, backend="onnxruntime", onnx_dir=str(folder), parallel_networks="on")
    assert seq.engine.network_threads == {} and seq.engine.threads == 2
    assert par.engine.network_threads == {"depth": 1, "pose": 1, "objects": 1}
    assert "side by side" in par.backend_choice.reason
    assert_same(a, b)


def test_depth_and_pose_alone_run_in_one_lane_each(models, drive):
    _, a = run(models, drive, objects=False, parallel_networks="off")
    par, b = run(models, drive, objects=False, parallel_networks="on")
    assert par.lane_plan.lanes == (("depth",), ("pose",))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.prediction.depth, y.prediction.depth)
        assert (x.T_t_to_s is None) == (y.T_t_to_s is None)
        if x.T_t_to_s is not None:
            np.testing.assert_allclose(x.T_t_to_s, y.T_t_to_s, rtol=0, atol=1e-6)


# OpenVINO beside torch once crashed a later training test (a stale alternate signal stack, fixed: see
# test_runtime_export); a child still runs it, so no third-party runtime fault can end the suite.
OPENVINO_CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np, torch
torch.set_num_threads(2)
import test_runtime_parallel as t
from objdepth_ros.model.checkpoint import load_checkpoint
models = load_checkpoint(sys.argv[2])[0].eval()
drive = list(t.generate_drive(t.config_from_dict({"frames": 4, "camera": {"width": 320, "height": 96}}), 3))
_, a = t.run(models, drive, backend="openvino", onnx_dir=sys.argv[3], parallel_networks="off")
lanes, b = t.run(models, drive, backend="openvino", onnx_dir=sys.argv[3], parallel_networks="on")
t.assert_same(a, b)
import contextlib, os, threading
every, narrowed, stop = os.sched_getaffinity(0), set(), threading.Event()
def watch():  # OpenVINO pins a thread only while it infers: look while the lanes run
    while not stop.is_set():
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError):  # the thread ended
                if os.sched_getaffinity(int(tid)) != every:
                    narrowed.add(tid)
watcher = threading.Thread(target=watch)
watcher.start()
for f in drive:
    lanes.process(f.stamp_ns + 10**9, f.image, f.K, f.frame_id)
stop.set()
watcher.join()
print(json.dumps({"frames": len(b), "narrowed": len(narrowed)}))
"""


def test_openvino_networks_side_by_side_give_the_sequential_results(models, tmp_path):
    pytest.importorskip("openvino")
    pytest.importorskip("onnx")
    from objdepth_ros.model.checkpoint import save_checkpoint
    from objdepth_ros.runtime.onnx_export import export_onnx

    ckpt = save_checkpoint(tmp_path / "model.pt", models)
    export_onnx(models, tmp_path / "onnx")
    child = subprocess.run([sys.executable, "-c", OPENVINO_CHILD, str(Path(__file__).parent), str(ckpt),
                            str(tmp_path / "onnx")], capture_output=True, text=True, timeout=300,
                           env={**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")})
    assert child.returncode == 0, child.stderr[-3000:]
    out = json.loads(child.stdout.strip().splitlines()[-1])
    assert out["frames"] == 4
    assert out["narrowed"] == 0  # no thread pinned to one core (OpenVINO pins one-thread networks to core 0)


def test_auto_times_both_at_start_up_and_caches_the_choice(models, tmp_path):
    said: list[str] = []
    p = Perception(copy.deepcopy(models), PerceptionConfig(precision="fp32"), log=said.append)  # torch, auto
    c = p.backend_choice
    assert c.backend == "torch" and c.reason.startswith("as configured; parallel_networks auto: measured on ")
    assert "torch fp32 side by side " in c.reason and "torch fp32 " in c.reason.replace("side by side ", "")
    assert p.parallel in (True, False) and (p._lanes is not None) == p.parallel
    assert p.parallel_reason.startswith(f"auto: {'faster' if p.parallel else 'slower'} side by side at start-up")
    [entry] = json.loads((tmp_path / "cache" / "objdepth_ros" / "backends.json").read_text()).values()
    assert entry["backend"] == "torch" and entry["parallel"] == p.parallel
    again = Perception(copy.deepcopy(models), PerceptionConfig(precision="fp32"))
    assert again.parallel == p.parallel and "cached choice" in again.backend_choice.reason
    torch.set_num_threads(1)
    one = Perception(copy.deepcopy(models), PerceptionConfig(precision="fp32"))
    assert one.parallel is False and one.parallel_reason == "auto: 1 thread (nothing to share)"
    assert one.backend_choice.reason == "as configured" and one._lanes is None


def test_the_choice_and_the_plan():
    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    assert resolve_parallel("auto", cpu, 2) == (None, "auto: 2 threads on the CPU, timed at start-up")
    assert resolve_parallel("auto", cpu, 1)[0] is False and resolve_parallel("auto", gpu, 8)[0] is False
    assert resolve_parallel("on", cpu, 1) == (True, "as configured") and not resolve_parallel("off", cpu, 16)[0]
    with pytest.raises(ValueError, match="parallel_networks must be one of"):
        resolve_parallel("yes", cpu, 2)
    with pytest.raises(ValueError, match="parallel_networks must be one of"):
        PerceptionConfig(parallel_networks="yes").validate()
    assert plan_lanes(1, True).threads == (1, 1) and plan_lanes(5, False).threads == (3, 2)
    assert plan_lanes(4, True).network_threads() == {"depth": 2, "pose": 2, "objects": 2}


def test_a_lane_error_reaches_the_caller_and_the_lanes_go_on():
    lanes = Lanes(plan_lanes(2, True))

    def fail():
        raise RuntimeError("network failed")

    with pytest.raises(RuntimeError, match="network failed"):
        lanes.run({"depth": lambda: 1, "objects": fail}, {})
    timings: dict[str, float] = {}
    assert lanes.run({"depth": lambda: 1, "pose": lambda: 2}, timings) == {"depth": 1, "pose": 2}
    assert set(timings) == {"depth", "pose"}
    with pytest.raises(ValueError, match=r"no lane runs \['other'\]"):
        lanes.run({"other": lambda: 0}, {})
    lanes.close()
