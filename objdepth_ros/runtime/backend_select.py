"""Choosing and loading the inference backend of a `runtime.Perception` (perception.backend).

Kept apart from `perception.py` so that the torch-only path imports nothing of ONNX. The exported files come
from `perception.onnx_dir` (checked against the weights and input size) or, where that is empty, are
exported once into ~/.cache/objdepth_ros/onnx/<weights>-<WxH>/ and reused by later starts.
"""

from __future__ import annotations

import contextlib
import copy
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .backends import (
    ONNX_BACKENDS,
    BackendChoice,
    BackendError,
    OnnxEngine,
    _choice_key,
    available,
    cpu_model,
    read_cached_choice,
    require,
    time_frames,
    write_cached_choice,
)
from .onnx_export import ExportError, cache_root, check_manifest, export_onnx, weights_sha256

if TYPE_CHECKING:
    from .perception import Perception

AUTO_FRAMES = 3  # timed frames per candidate (after one warm-up frame)


def _say(log: Callable[[str], Any] | None, text: str) -> None:
    if log is not None:
        log(text)


def onnx_files(p: Perception, weights: str, log: Callable[[str], Any] | None = None) -> tuple[Path, dict]:
    """The folder of exported files for `p`'s weights and input size, and its manifest (exported if needed)."""
    objects = p.config.objects
    if p.config.onnx_dir:
        folder = Path(p.config.onnx_dir)
        return folder, check_manifest(folder, weights, p.input_size, objects)
    folder = cache_root() / "onnx" / f"{weights[:16]}-{p.input_size[0]}x{p.input_size[1]}"
    with contextlib.suppress(ExportError):  # no usable export of these weights in the cache yet: make one
        return folder, check_manifest(folder, weights, p.input_size, objects)
    t0 = time.perf_counter()
    export_onnx(p.export_models, folder, p.input_size, checkpoint=p.checkpoint, objects=objects)
    _say(log, f"exported the networks to ONNX in {time.perf_counter() - t0:.1f} s ({folder})")
    return folder, check_manifest(folder, weights, p.input_size, objects)


def _frame(p: Perception, engine: OnnxEngine | None, parallel: bool) -> Callable[[], None]:
    """One frame's network work (depth, pose, objects when on) on `engine` (None: torch), side by side in
    `p`'s lanes or not."""
    w, h = p.input_size
    x = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    ow, oh = p.objects_input_size
    image = (np.random.default_rng(0).random((oh, ow, 3)) * 255).astype(np.uint8)
    K = np.array([[float(ow), 0.0, ow / 2], [0.0, float(ow), oh / 2], [0.0, 0.0, 1.0]])

    def step() -> None:
        saved = p.engine, p.parallel
        p.engine, p.parallel = engine, parallel
        try:
            p.networks(x, x, image, K, {})
        finally:
            p.engine, p.parallel = saved

    return step


def _label(p: Perception, name: str, parallel: bool) -> str:
    return name + (f" {p.precision}" if name == "torch" else "") + (" side by side" if parallel else "")


def select_backend(p: Perception, log: Callable[[str], Any] | None = None
                   ) -> tuple[BackendChoice, OnnxEngine | None, bool]:
    """The backend for `p` (config.backend), its engine (None for torch) and whether the networks run side by
    side (`p.parallel`; None: whichever is faster). Where more than one candidate is left (backend auto,
    parallel_networks auto), each is timed on a few frames and the choice cached; BackendError when the
    configured backend cannot run."""
    backend = p.config.backend
    device = p.device.type
    modes = (False, True) if p.parallel is None else (bool(p.parallel),)
    if device != "cpu":
        if backend == "auto":
            why = f"auto: the networks run on {p.device} as PyTorch modules (the ONNX backends are timed on CPUs)"
            return BackendChoice("torch", why), None, modes[-1]
        if backend not in ("torch", "onnxruntime"):
            raise BackendError(f"backend {backend} runs the exported networks on the CPU, not {p.device}; "
                               "use device cpu, or backend onnxruntime (with onnxruntime-gpu) or torch")
    if backend not in ("torch", "auto"):
        require(backend)
    onnx = [b for b in ONNX_BACKENDS if available(b)] if backend == "auto" else [b for b in (backend,) if b != "torch"]
    names = ["torch"] * (backend in ("torch", "auto")) + onnx
    candidates = [(name, parallel) for name in names for parallel in modes]
    weights = weights_sha256(p.export_models)
    folder: Path | None = None
    manifest: dict = {}
    if onnx:
        try:
            folder, manifest = onnx_files(p, weights, log)
            if p.config.int8:
                from .int8 import int8_manifest

                manifest = int8_manifest(manifest, folder)
        except ExportError as exc:
            raise BackendError(str(exc)) from exc
    threads = p.threads
    lanes = p.lane_plan.network_threads() if p.lane_plan is not None else None

    def load(name: str, parallel: bool) -> OnnxEngine | None:
        return None if name == "torch" else OnnxEngine(name, folder, manifest, threads, lanes if parallel else None,
                                                       device)

    if len(candidates) == 1:
        (name, parallel), = candidates
        if backend == "auto":  # torch alone: no runtime installed
            return BackendChoice("torch", "auto: neither onnxruntime nor openvino is installed "
                                          "(pip install -e '.[onnx]' or '.[openvino]')"), None, parallel
        engine = load(name, parallel)
        arithmetic = "int8 depth/pose" if p.config.int8 else "fp32"
        how = f"{threads} thread(s)" + (f", networks side by side {lanes}" if parallel else "")
        where = f"providers {engine.providers}" if device != "cpu" and engine is not None else how
        return BackendChoice(name, f"as configured ({arithmetic}, {where}, files {folder})"), engine, parallel
    cpu = cpu_model()
    key = _choice_key(cpu, weights, p.input_size, p.config.objects, threads) + ("|int8" if p.config.int8 else "")
    key += f"|backend={backend}|parallel_networks={p.config.parallel_networks}"
    cache = cache_root()
    cached = read_cached_choice(key, cache)
    if cached and (cached.get("backend"), cached.get("parallel", False)) in candidates:
        name, parallel = cached["backend"], cached.get("parallel", False)
        why = f"auto: cached choice for {cpu} and these weights ({cached.get('timings', '')})"
        return BackendChoice(name, why), load(name, parallel), parallel
    timings: dict[tuple[str, bool], float] = {}
    engines: dict[tuple[str, bool], OnnxEngine | None] = {}
    for candidate in candidates:
        engines[candidate] = load(*candidate)
        timings[candidate] = time_frames(_frame(p, engines[candidate], candidate[1]), AUTO_FRAMES)
    name, parallel = min(timings, key=timings.get)
    what = "depth + pose" + (" + objects" if p.config.objects else "")
    text = ", ".join(f"{_label(p, *c)} {ms:.0f} ms" for c, ms in timings.items())
    summary = f"{what} per frame, median of {AUTO_FRAMES}: {text}"
    write_cached_choice(key, {"backend": name, "parallel": parallel, "timings": summary,
                              "when": time.strftime("%Y-%m-%d %H:%M")}, cache)
    how = "auto" if backend == "auto" else "as configured; parallel_networks auto"
    why = f"{how}: measured on {cpu}, {threads} thread(s): {summary}"
    return BackendChoice(name, why), engines[(name, parallel)], parallel


def start_reexport(p: Perception) -> Future:
    """Export `p`'s current weights and load them on its backend in a background thread (online fine-tuning
    swaps), so that no frame waits: the future gives (engine, seconds). The weights are copied now, in the
    caller's thread; the files go to a temporary folder, removed once the runtime holds the model in memory.

    Re-exports not yet started are dropped from `p._swaps`: only the newest weights matter, and online
    fine-tuning hands weights over faster than a re-export finishes (lite networks: a step per frame, an
    export in about a second), so without this the queue, and a copy of the networks per entry, grew
    without bound (240 frames queued 240 exports: minutes, GBs)."""
    assert p.engine is not None
    p._swaps[:] = [f for f in p._swaps if not f.cancel()]  # cancel() succeeds only for those not yet running
    models = copy.deepcopy(p.export_models)
    e = p.engine
    backend, threads, lanes, device = e.backend, e.threads, e.network_threads, e.device
    size, objects = p.input_size, p.config.objects
    if p._swapper is None:
        p._swapper = ThreadPoolExecutor(max_workers=1, thread_name_prefix="objdepth_onnx_swap")

    def job() -> tuple[OnnxEngine, float]:
        t0 = time.perf_counter()
        folder = Path(tempfile.mkdtemp(prefix="objdepth_onnx_"))
        try:
            export_onnx(models, folder, size, objects=objects)
            manifest = check_manifest(folder, weights_sha256(models), size, objects)
            engine = OnnxEngine(backend, folder, manifest, threads, lanes, device)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        return engine, time.perf_counter() - t0

    return p._swapper.submit(job)


def compare_with_torch(models: Any, engine: OnnxEngine, depth_frames: list[torch.Tensor],
                       objects_frames: list[torch.Tensor] | None = None) -> dict[str, float]:
    """Largest absolute differences between `engine` and the fp32 PyTorch networks on the frames given (RGB
    (1, 3, H, W) in [0, 1]): sigmoid disparity, the 6 pose parameters (consecutive frames), ObjectNet class
    scores (softmax) and raw box outputs; with the largest magnitudes of the PyTorch values, for a relative view."""
    from .onnx_export import _fp32_copy

    depth, pose, objects = (_fp32_copy(getattr(models, n)) for n in ("depth", "pose", "objects"))
    diff = {"disp": 0.0, "pose": 0.0, "pose_scale": 0.0, "scores": 0.0, "boxes": 0.0, "boxes_scale": 0.0}
    with torch.no_grad():
        for i, x in enumerate(depth_frames):
            ref = depth(x)[0].numpy()
            diff["disp"] = max(diff["disp"], float(np.abs(engine.depth_disp(x.numpy()) - ref).max()))
            if i:
                prev = depth_frames[i - 1]
                out = pose(prev, x)
                ref = torch.cat([out.axis_angle, out.translation], 1).numpy()
                diff["pose"] = max(diff["pose"], float(np.abs(engine.pose(prev.numpy(), x.numpy()) - ref).max()))
                diff["pose_scale"] = max(diff["pose_scale"], float(np.abs(ref).max()))
        for x in objects_frames or []:
            out = objects(x)
            cls, box2d, box3d = engine.objects(x.numpy())
            scores = torch.softmax(torch.from_numpy(cls), -1) - torch.softmax(out.cls_logits, -1)
            diff["scores"] = max(diff["scores"], float(scores.abs().max()))
            for mine, ref in ((box2d, out.box2d), (box3d, out.box3d)):
                diff["boxes"] = max(diff["boxes"], float(np.abs(mine - ref.numpy()).max()))
                diff["boxes_scale"] = max(diff["boxes_scale"], float(ref.abs().max()))
    return diff
