"""Inference backends for the exported networks: ONNX Runtime and OpenVINO, and the `auto` choice.

`backend: torch` runs the PyTorch modules (precision as `model.precision.resolve_precision` says).
`onnxruntime` / `openvino` run the files of `runtime.onnx_export` (fp32) on the CPU (ONNX Runtime also on
`device: cuda`, with onnxruntime-gpu: `ort_providers`); on CPUs without
native bf16 they are markedly faster than PyTorch fp32 (docs/node.md, "Backends"). `auto` times each
available candidate on a few frames at start-up, or reads the choice cached under
~/.cache/objdepth_ros/backends.json keyed by CPU model, weights, input size and thread count, and says why.

The runtimes are optional extras (`pip install -e '.[onnx]'`, `'.[openvino]'`); `BackendError` says which
one is missing and how to install it.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import statistics
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_text

BACKENDS = ("torch", "onnxruntime", "openvino", "auto")
ONNX_BACKENDS = ("onnxruntime", "openvino")
INSTALL = {"onnxruntime": "pip install onnxruntime onnx (or pip install -e '.[onnx]')",
           "openvino": "pip install openvino onnx (or pip install -e '.[openvino]')"}
CHOICE_CACHE = "backends.json"


class BackendError(RuntimeError):
    """A backend that cannot run here (not installed, wrong files); the message names the fix."""


@dataclass(frozen=True)
class BackendChoice:
    """Which backend runs the networks, and why (for the log)."""

    backend: str  # torch | onnxruntime | openvino
    reason: str


def available(name: str) -> bool:
    """Whether the runtime of backend `name` (and onnx, for the export) can be imported here."""
    if name == "torch":
        return True
    module = {"onnxruntime": "onnxruntime", "openvino": "openvino"}[name]
    return importlib.util.find_spec(module) is not None and importlib.util.find_spec("onnx") is not None


def require(name: str) -> None:
    if name not in BACKENDS:
        raise BackendError(f"backend must be one of {BACKENDS}, got {name!r}")
    if not available(name):
        raise BackendError(f"backend {name} is not installed here: {INSTALL[name]}, or use backend torch")


def cpu_model(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name ('unknown CPU' where /proc/cpuinfo has none)."""
    with contextlib.suppress(OSError):  # no /proc (not Linux): ask the platform
        for line in Path(cpuinfo).read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    import platform

    return platform.processor() or "unknown CPU"


def resident_mb(pid: int | str = "self") -> float | None:
    """Resident memory (VmRSS, MB) of process `pid` now, from /proc; None where it cannot be read."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return None


_OPENVINO_CORE: Any = None
_OPENVINO_CORE_LOCK = threading.Lock()


def openvino_core() -> Any:
    """The process's one `openvino.Core`, created on first use and never released.

    Why one: each Core loads its own CPU plugin, and the plugin's constructor replaces the calling thread's
    alternate signal stack with a fresh mmap'ed one (OpenVINO's SigAltStackSetup, room for AMX state) and
    its destructor puts back the stack it replaced, which another plugin may already have unmapped. Plugins
    released oldest first (a Core per network, engines replaced by `auto` or by weight swaps) so left the
    thread's alternate stack on freed memory, and the next signal handled there (CPython's SIGINT handler:
    Ctrl-C, a trainer's stop) died with SIGSEGV: bench/openvino_sigaltstack.py reproduces it, docs/node.md.
    One plugin for the process installs one stack and never restores a stale one."""
    global _OPENVINO_CORE
    with _OPENVINO_CORE_LOCK:
        if _OPENVINO_CORE is None:
            import openvino as ov

            _OPENVINO_CORE = ov.Core()
        return _OPENVINO_CORE


def ort_providers(device: str, have: Sequence[str], cache: Path) -> list[str | tuple[str, dict[str, Any]]]:
    """ONNX Runtime's execution providers for `device` (cpu | cuda), best first, the CPU last: on cuda TensorRT
    (its engines cached under `cache`: building them takes minutes) and CUDA, where this onnxruntime has them
    (`have`: onnxruntime.get_available_providers(); the GPU ones come with onnxruntime-gpu)."""
    if device == "cpu":
        return ["CPUExecutionProvider"]
    gpu: list[str | tuple[str, dict[str, Any]]] = []
    if "TensorrtExecutionProvider" in have:
        gpu.append(("TensorrtExecutionProvider", {"trt_engine_cache_enable": True,
                                                  "trt_engine_cache_path": str(cache)}))
    if "CUDAExecutionProvider" in have:
        gpu.append("CUDAExecutionProvider")
    if not gpu:
        raise BackendError(f"backend onnxruntime on {device} needs onnxruntime-gpu (pip install onnxruntime-gpu); "
                           f"this onnxruntime has {list(have)}; or use device cpu, or backend torch")
    return [*gpu, "CPUExecutionProvider"]


class OnnxEngine:
    """The exported networks on one runtime: numpy float32 NCHW in, numpy out (manifest's names).

    Each network runs on `threads` intra-op threads, or on its own count in `network_threads` (networks run
    side by side, runtime.parallel); `device` cuda: ONNX Runtime's GPU providers (`ort_providers`)."""

    def __init__(self, backend: str, onnx_dir: str | Path, manifest: dict[str, Any], threads: int,
                 network_threads: Mapping[str, int] | None = None, device: str = "cpu") -> None:
        if device != "cpu" and backend != "onnxruntime":
            raise BackendError(f"backend {backend} runs the exported networks on the CPU, not {device}; use device "
                               "cpu, or backend onnxruntime (with onnxruntime-gpu) or torch")
        require(backend)
        self.backend = backend
        self.device = device
        self.providers: list[str] = []  # what ONNX Runtime runs each network on, best first
        self.manifest = manifest
        self.threads = threads
        self.network_threads = dict(network_threads or {})
        self.onnx_dir = Path(onnx_dir)
        self._run: dict[str, Callable[..., list[np.ndarray]]] = {}
        for name, entry in manifest["files"].items():
            self._run[name] = self._load(self.onnx_dir / entry["file"], list(entry["inputs"]),
                                         self.network_threads.get(name, threads))

    def _load(self, path: Path, inputs: list[str], threads: int) -> Callable[..., list[np.ndarray]]:
        if self.backend == "onnxruntime":
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
            from .onnx_export import cache_root

            providers = ort_providers(self.device, ort.get_available_providers(), cache_root() / "tensorrt")
            session = ort.InferenceSession(str(path), opts, providers=providers)
            self.providers = session.get_providers()

            def run(*arrays: np.ndarray) -> list[np.ndarray]:
                return session.run(None, dict(zip(inputs, arrays)))

            return run
        core = openvino_core()
        config = {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY",
                  "INFERENCE_PRECISION_HINT": "f32"}
        if self.network_threads:  # side by side: OpenVINO would pin every one-thread network to the same core 0
            config["ENABLE_CPU_PINNING"] = False
        compiled = core.compile_model(str(path), "CPU", config)
        request = compiled.create_infer_request()

        def run(*arrays: np.ndarray) -> list[np.ndarray]:
            result = request.infer(list(arrays))
            return [np.asarray(result[out]) for out in compiled.outputs]

        return run

    def __contains__(self, name: str) -> bool:
        return name in self._run

    def depth_disp(self, image: np.ndarray) -> np.ndarray:
        """(1, 1, H, W) sigmoid disparity of (1, 3, H, W) float32 RGB in [0, 1]."""
        return self._run["depth"](image)[0]

    def pose(self, earlier: np.ndarray, later: np.ndarray) -> np.ndarray:
        """(1, 6) axis-angle and translation of the later camera w.r.t. the earlier one (PoseNet.forward)."""
        return self._run["pose"](earlier, later)[0]

    def objects(self, image: np.ndarray) -> list[np.ndarray]:
        """cls_logits, box2d, box3d of (1, 3, h, w) float32 RGB in [0, 1]."""
        return self._run["objects"](image)


def _choice_key(cpu: str, weights: str, size: tuple[int, int], objects: bool, threads: int) -> str:
    return f"{cpu}|{weights}|{size[0]}x{size[1]}|objects={objects}|threads={threads}"


def read_cached_choice(key: str, cache: Path) -> dict[str, Any] | None:
    try:
        return json.loads((cache / CHOICE_CACHE).read_text()).get(key)
    except (OSError, ValueError, AttributeError):
        return None


def write_cached_choice(key: str, value: dict[str, Any], cache: Path) -> None:
    try:
        data = json.loads((cache / CHOICE_CACHE).read_text())
        if not isinstance(data, dict):
            data = {}
    except (OSError, ValueError):
        data = {}
    data[key] = value
    write_text(cache / CHOICE_CACHE, json.dumps(data, indent=2, sort_keys=True) + "\n")


def time_frames(step: Callable[[], Any], frames: int = 3) -> float:
    """Median milliseconds of `step` over `frames` calls after one warm-up call."""
    step()
    times = []
    for _ in range(frames):
        t0 = time.perf_counter()
        step()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)
