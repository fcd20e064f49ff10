"""Inference arithmetic: fp32 or bf16 autocast, NCHW or channels-last, as `precision` / `channels_last` say.

bf16 autocast runs convolutions and matrix products in bfloat16 (the weights stay fp32, so training and
checkpoints are unaffected) and keeps reductions, softmax and the disparity-to-depth conversion in fp32.
Channels-last (NHWC) lets oneDNN use its blocked convolution kernels without layout reorders.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torch import nn

from .config import PRECISIONS, ModelConfig


def _check(precision: str) -> None:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got '{precision}'")


def prepare_module(module: nn.Module, channels_last: bool, bf16_weights: bool = False) -> nn.Module:
    """Convert a network in place for inference; returns the module.

    `channels_last`: 4-D weights in channels-last format. `bf16_weights` (for modules that only run
    inference under bf16 autocast: never train or checkpoint such a module): convolution weights and
    biases are stored in bfloat16, so autocast need not cast them again at every call (about 5% of a
    DepthNet forward on the CPU); batch norms and buffers (ObjectNet's anchors) keep their precision.
    """
    if channels_last:
        module = module.to(memory_format=torch.channels_last)
    if bf16_weights:
        for m in module.modules():
            if isinstance(m, nn.Conv2d) or hasattr(m, "bf16_inference_weights"):
                for name, p in m.named_parameters(recurse=False):
                    p.data = p.data.to(torch.bfloat16)
                    p.requires_grad_(False)
                    if name == "weight" and p.dim() == 4 and channels_last:
                        p.data = p.data.contiguous(memory_format=torch.channels_last)
    return module


def prepare_input(x: torch.Tensor, channels_last: bool) -> torch.Tensor:
    """An image batch in the memory format the network was prepared for."""
    return x.contiguous(memory_format=torch.channels_last) if channels_last and x.dim() == 4 else x


@contextmanager
def autocast(precision: str, device: torch.device | str = "cpu") -> Iterator[None]:
    """bf16 autocast when `precision` is 'bf16', else nothing (also usable for training)."""
    _check(precision)
    device_type = torch.device(device).type
    with torch.autocast(device_type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        yield


@contextmanager
def inference(config: ModelConfig | str, device: torch.device | str = "cpu") -> Iterator[None]:
    """No-grad inference in the configured precision: `with inference(cfg): depth = net.depth(x)`."""
    precision = config.precision if isinstance(config, ModelConfig) else config
    with torch.inference_mode(), autocast(precision, device):
        yield
