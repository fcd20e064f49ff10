"""bench/bench_gpu.py: it runs end to end (here on the CPU, lite networks, tiny size) and says what is missing.

The device machine that runs it may lack CUDA or a module; the script must say so and exit non-zero rather
than fail somewhere inside.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "bench" / "bench_gpu.py"


def bench(*args: str, prelude: str = "pass") -> subprocess.CompletedProcess:
    # As `python bench/bench_gpu.py` would: the script's folder first on sys.path (for bench/scratch.py).
    code = f"import runpy, sys\n{prelude}\nsys.argv = {[str(SCRIPT), *args]!r}\n" \
           f"sys.path.insert(0, {str(SCRIPT.parent)!r})\nrunpy.run_path(sys.argv[0], run_name='__main__')"
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_rows_on_the_cpu(tmp_path):
    out = tmp_path / "rows.json"
    r = bench("--device", "cpu", "--model", "lite", "--size", "128x64", "--frames", "4", "--repeats", "2",
              "--warmup", "0", "--precisions", "fp32", "fp16", "--batch", "1", "--json", str(out))
    assert r.returncode == 0, r.stderr[-3000:]
    result = json.loads(out.read_text())
    rows = result["rows"]
    assert [(x["precision"], x["memory_format"]) for x in rows] == [
        ("fp32", "nchw"), ("fp32", "channels_last"), ("fp16", "nchw"), ("fp16", "channels_last")]
    assert all(x["depth+pose_ms"] > 0 and x["pipeline_ms"] > 0 for x in rows)
    # the pipeline's own stages, over the timed calls (the second call has a previous frame: PoseNet ran)
    assert all(set(x["pipeline_stages_ms"]) == {"prepare", "depth", "pose", "objects", "tracking", "total"}
               and x["pipeline_stages_ms"]["pose"] > 0 for x in rows)
    assert "| torch | fp16 | channels_last |" in r.stdout
    # one step of each training stage, in the precisions that train (fp16 is inference only)
    assert [(t["stage"], t["precision"]) for t in result["training"]] == [
        ("objects (train-objects)", "fp32"), ("depth + pose (baseline)", "fp32"), ("joint (full)", "fp32")]
    assert all(t["step_ms"] > 0 and t["batch"] == 1 for t in result["training"])


def test_missing_cuda_or_module_is_said_with_a_non_zero_exit():
    if not torch.cuda.is_available():
        r = bench("--repeats", "1")
        assert r.returncode == 3 and "sees no CUDA device" in r.stderr and "--device cpu" in r.stderr
    r = bench("--device", "cpu", prelude="sys.modules['cv2'] = None")  # as if opencv were not installed
    assert r.returncode == 2 and "missing Python modules: cv2 (pip install opencv-python-headless" in r.stderr
