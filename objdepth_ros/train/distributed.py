"""Data-parallel training through torch.distributed: the same command runs alone or under `torchrun`.

`torchrun --nproc_per_node N objdepth train ...` sets RANK / WORLD_SIZE / LOCAL_RANK / MASTER_ADDR; then
`setup()` joins the process group (NCCL on CUDA, gloo on CPU), every rank trains on its slice of each
global batch (`train.windows.StepSampler`), DDP averages the gradients, and only rank 0 logs and writes
checkpoints. Without those variables everything runs in one process and these helpers are no-ops.

BatchNorm statistics stay per process (SyncBatchNorm is GPU-only in PyTorch and is used there when
`sync_batchnorm` is set); that is the one difference from one process with the same global batch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def enabled(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup(device: str = "auto") -> DistInfo:
    """Join the process group when launched by torchrun (WORLD_SIZE > 1); pick this rank's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("device 'cuda' requested but no CUDA GPU is visible; use --device cpu")
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
    else:
        dev = torch.device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
    return DistInfo(rank, world, local, dev)


def cleanup() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def wrap(module: nn.Module, info: DistInfo, find_unused: bool = False, sync_batchnorm: bool = False) -> nn.Module:
    """DDP-wrap `module` across ranks (its trainable parameters at this moment); identity in one process."""
    if not info.enabled or not any(p.requires_grad for p in module.parameters()):
        return module
    if sync_batchnorm and info.device.type == "cuda":
        module = nn.SyncBatchNorm.convert_sync_batchnorm(module)
    ids = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(module, device_ids=ids, find_unused_parameters=find_unused)


def unwrap(module: nn.Module) -> nn.Module:
    return module.module if isinstance(module, nn.parallel.DistributedDataParallel) else module


def mean_across(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    """Average scalar logs over ranks (so rank 0 logs the global batch); identity in one process."""
    if not info.enabled or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / info.world for k, v in zip(keys, t.tolist())}


def any_across(flag: bool, info: DistInfo) -> bool:
    """True on every rank when it is True on any (e.g. one rank caught Ctrl-C)."""
    if not info.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0])
    dist.all_reduce(t)
    return bool(t.item() > 0)


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()
