"""`objdepth train` under torchrun: 2 gloo processes on the CPU follow the loss curve of one process with the
same global batch (BatchNorm statistics are per process, hence a tolerance), and only rank 0 writes."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml
from test_train_helpers import one_thread, tiny_config, write_drive

from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.run import RunFolder
from objdepth_ros.train.trainer import Trainer

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)

STEPS = 4


def test_two_gloo_processes_match_one_process_with_the_same_global_batch(tmp_path):
    drive = str(write_drive(tmp_path / "tiny", 6))  # 4 windows = one global batch of 4 per step
    cfg = tiny_config("no-joint", steps=STEPS, objects={"source": "gt"}, optim={"batch_size": 4},
                      augment={"enabled": True})
    cfg_path = tmp_path / "train.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))

    one = tmp_path / "one"
    assert Trainer(TrainConfig.from_dict(cfg), [drive], one, show_progress=False).run() == 0

    two = tmp_path / "two"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "objdepth_ros.cli", "train", "--config", str(cfg_path), "--data", drive, "--out", str(two),
           "--device", "cpu", "--threads", "1", "--no-progress"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]

    a = {m["step"]: m for m in RunFolder(one).read_metrics()}
    b = {m["step"]: m for m in RunFolder(two).read_metrics()}
    assert sorted(a) == sorted(b) == list(range(1, STEPS + 1))
    for s in a:
        # same windows and augmentation; the per-process BatchNorm statistics (2 instead of 4 samples) are
        # the only difference, so the curves agree closely but not bit for bit
        assert b[s]["loss/total"] == pytest.approx(a[s]["loss/total"], rel=0.03), (s, a[s], b[s])
        assert b[s]["objects/with_pixels"] == pytest.approx(a[s]["objects/with_pixels"])
    assert b[STEPS]["loss/total"] < b[1]["loss/total"]
    state = load_checkpoint(two / "checkpoints" / "last.pt")[1]["extra"]["train"]
    assert state["step"] == STEPS and state["world"] == 2
    assert len(list((two / "tb").iterdir())) == 1  # one event file: rank 0 logs alone
