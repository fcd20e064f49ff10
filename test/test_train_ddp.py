"""Data-parallel training: what DDP guarantees, tested exactly, and `objdepth train` under torchrun.

- Two gloo processes, each with half of a batch, get the gradients of one process with the whole batch
  (float64; the batch is two copies of one half, so that each process's BatchNorm statistics equal the
  whole batch's): equal to 1e-10.
- `objdepth train` under torchrun sees the same windows per step as one process, logs every step from
  rank 0 alone and checkpoints world 2. Its loss curve differs from one process's by the per-process
  BatchNorm statistics and the kernels of the machine, so it is not compared with a tolerance here."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
import yaml
from test_train_helpers import one_thread, tiny_config, write_drive

from objdepth_ros.model.checkpoint import load_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.train import distributed as dist_utils
from objdepth_ros.train.config import TrainConfig
from objdepth_ros.train.run import RunFolder
from objdepth_ros.train.trainer import StepNetworks, Trainer

_threads = pytest.fixture(scope="module", autouse=True)(one_thread)

STEPS = 4


def _tiny_models():
    torch.manual_seed(0)
    cfg = ModelConfig.from_dict({"input_size": [64, 64],
                                 "depth": {"width": 0.125, "decoder_channels": [4, 4, 8, 8, 16]},
                                 "pose": {"width": 0.125, "decoder_channels": 16}})
    return build_models(cfg).double().train()


WEIGHTS = torch.tensor([1.0, 2.0, -0.5, 3.0], dtype=torch.float64)  # per sample: the two halves' losses differ


def _loss(nets, images: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The trainer's forward (`StepNetworks`: DepthNet on the target, PoseNet to both sources), then the mean
    over the samples of a weighted per-sample loss, so that the mean of two halves is the whole batch's."""
    disps, T, _ = nets(images, None)
    depth = sum(d.mean((1, 2, 3)) for d in disps)  # every scale: DDP waits for every parameter's gradient
    return (weights * (depth + T[..., :3, 3].abs().sum((-1, -2)))).mean()


def _rank_gradients(rank: int, init: str, images: torch.Tensor, out: str) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=2)
    torch.set_num_threads(1)
    try:
        models = _tiny_models()
        models.objects.requires_grad_(False)  # unused here: DDP would wait for its gradients
        net = dist_utils.wrap(StepNetworks(models, use_objectnet=False, precision="fp32"), dist_utils.DistInfo(rank, 2))
        assert isinstance(net, torch.nn.parallel.DistributedDataParallel)
        part = slice(2 * rank, 2 * rank + 2)
        _loss(net, images[part], WEIGHTS[part]).backward()  # DDP's hooks average over the ranks
        if rank == 0:
            torch.save({k: p.grad for k, p in models.named_parameters() if p.grad is not None}, out)
    finally:
        dist.destroy_process_group()


def test_ddp_gives_the_gradients_of_the_whole_batch(tmp_path):
    half = torch.rand(2, 3, 3, 64, 64, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    images = torch.cat([half, half])  # each rank's half has the whole batch's BatchNorm statistics
    out = tmp_path / "grads.pt"
    mp.spawn(_rank_gradients, args=(f"file://{tmp_path / 'rendezvous'}", images, str(out)), nprocs=2, join=True)
    ddp = torch.load(out)
    models = _tiny_models()
    models.objects.requires_grad_(False)
    _loss(StepNetworks(models, use_objectnet=False, precision="fp32"), images, WEIGHTS).backward()
    one = {k: p.grad for k, p in models.named_parameters() if p.grad is not None}
    assert sorted(ddp) == sorted(one) and len(one) > 50
    for k in one:
        torch.testing.assert_close(ddp[k], one[k], rtol=1e-10, atol=1e-12, msg=k)


def test_torchrun_sees_the_same_windows_and_rank_0_writes_alone(tmp_path):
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
        # the same windows per step (their ground-truth objects are a fingerprint of the windows drawn)
        assert b[s]["objects/with_pixels"] == pytest.approx(a[s]["objects/with_pixels"])
        assert math.isfinite(b[s]["loss/total"])
    state = load_checkpoint(two / "checkpoints" / "last.pt")[1]["extra"]["train"]
    assert state["step"] == STEPS and state["world"] == 2
    assert len(list((two / "tb").iterdir())) == 1  # one event file: rank 0 logs alone
