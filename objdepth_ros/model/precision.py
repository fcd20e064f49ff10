"""Network arithmetic: fp32 or bf16 autocast, NCHW or channels-last, as `precision` / `channels_last` say.

`precision: auto` (`resolve_precision`) picks bf16 only where the hardware computes it natively and a
short probe confirms it is faster: on CPUs without AVX512_BF16 or AMX, bf16 is emulated and 10-100x
slower than fp32 (a 2-core AVX2 EPYC: a 1024x1024 matmul at 0.9 GFLOP/s in bf16 against 82 in fp32).

bf16 autocast runs convolutions and matrix products in bfloat16 (the weights stay fp32, so training and
checkpoints are unaffected) and keeps reductions, softmax and the disparity-to-depth conversion in fp32.
fp16 autocast (inference only, never chosen by `auto`) does the same in float16, for GPUs: float16 has the
finer mantissa and Tensor Cores run both at the same rate; on a CPU it is emulated and slow.
Channels-last (NHWC) lets oneDNN use its blocked convolution kernels without layout reorders.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from .config import INFERENCE_PRECISION_CHOICES, INFERENCE_PRECISIONS, ModelConfig

AUTOCAST_DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16}

NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")  # /proc/cpuinfo flags of CPUs that compute bf16 in hardware


@dataclass(frozen=True)
class PrecisionChoice:
    """What `auto` resolved to, and why (for the log)."""

    precision: str  # fp32 | bf16
    reason: str


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str]:
    """The CPU's feature flags (empty where /proc/cpuinfo cannot be read, e.g. not Linux)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _probe_ms(precision: str, device: torch.device, repeats: int = 3) -> float:
    """Best time of a DepthNet-like 3x3 convolution (forward) in `precision`."""
    conv = nn.Conv2d(64, 64, 3, padding=1).to(device)
    x = torch.rand(1, 64, 48, 160, device=device)
    best = float("inf")
    with torch.inference_mode(), autocast(precision, device):
        for i in range(repeats + 1):
            t0 = time.perf_counter()
            conv(x)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            if i:  # the first call warms up
                best = min(best, time.perf_counter() - t0)
    return best * 1e3


@functools.lru_cache(maxsize=8)
def _resolve_auto(device: str, flags: frozenset[str]) -> PrecisionChoice:
    dev = torch.device(device)
    if dev.type == "cuda":
        if torch.cuda.is_bf16_supported():
            return PrecisionChoice("bf16", f"{torch.cuda.get_device_name(dev)} computes bf16 natively")
        return PrecisionChoice("fp32", "this GPU has no native bf16")
    native = sorted(flags & set(NATIVE_BF16_FLAGS))
    cap = torch.backends.cpu.get_cpu_capability()
    if not native:
        return PrecisionChoice("fp32", f"the CPU ({cap}) has no native bf16 (no {' / '.join(NATIVE_BF16_FLAGS)})")
    fp32_ms, bf16_ms = _probe_ms("fp32", dev), _probe_ms("bf16", dev)
    probe = f"probe {bf16_ms:.1f} ms vs fp32 {fp32_ms:.1f} ms"
    if bf16_ms < 0.9 * fp32_ms:
        return PrecisionChoice("bf16", f"native bf16 ({', '.join(native)}): {probe}")
    return PrecisionChoice("fp32", f"native bf16 ({', '.join(native)}) but not faster: {probe}")


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> PrecisionChoice:
    """fp32 / bf16 / fp16 as given; `auto`: bf16 only with native hardware support and a faster probe (cached)."""
    if precision not in INFERENCE_PRECISION_CHOICES:
        raise ValueError(f"precision must be one of {INFERENCE_PRECISION_CHOICES}, got '{precision}'")
    if precision != "auto":
        return PrecisionChoice(precision, "as configured")
    return _resolve_auto(str(torch.device(device)), frozenset(cpu_flags()))


def _check(precision: str) -> None:
    if precision not in INFERENCE_PRECISIONS:
        raise ValueError(f"precision must be one of {INFERENCE_PRECISIONS}, got '{precision}'")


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
        keep = {id(d) for m in module.modules() if getattr(m, FLOAT32_HEAD, False) for d in m.modules()}
        for m in module.modules():
            if id(m) in keep:
                continue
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
    """bf16 (fp16) autocast when `precision` is 'bf16' ('fp16'), else nothing (also usable for training)."""
    _check(precision)
    device_type = torch.device(device).type
    dtype = AUTOCAST_DTYPES.get(precision)
    with torch.autocast(device_type, dtype=dtype or torch.bfloat16, enabled=dtype is not None):
        yield


@contextmanager
def inference(config: ModelConfig | str, device: torch.device | str = "cpu") -> Iterator[None]:
    """No-grad inference in the configured precision: `with inference(cfg): depth = net.depth(x)`."""
    precision = config.precision if isinstance(config, ModelConfig) else config
    with torch.inference_mode(), autocast(precision, device):
        yield


def upcast(x: torch.Tensor) -> torch.Tensor:
    """`x` in float32 when it is a half-precision tensor (bf16, fp16); float32/float64 unchanged."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x


FLOAT32_HEAD = "float32_head"  # attribute of the layers that always compute in float32 (see `float32`)


def keep_float32(module: nn.Module) -> nn.Module:
    """Mark a layer that runs inside `float32`, so `prepare_module` leaves its weights in float32."""
    setattr(module, FLOAT32_HEAD, True)
    return module


@contextmanager
def float32(like: torch.Tensor) -> Iterator[None]:
    """Autocast off on `like`'s device: what runs inside computes in the float32 its inputs are cast to.

    For the parts of a network that feed a sigmoid, an exponential or a geometric construction (disparity
    heads, pose vector to matrix, inversions), where bf16 rounding changes the result, not just its noise.
    """
    with torch.autocast(like.device.type, enabled=False):
        yield
