"""Post-training static int8 quantization of the exported DepthNet and PoseNet (ONNX Runtime), with its cost.

`quantize_export(folder, calib_bag, heldout_bag)` calibrates activation ranges on frames of `calib_bag`
(at least MIN_CALIB_FRAMES; PoseNet on consecutive pairs), writes depth.int8.onnx and pose.int8.onnx (QDQ,
per-channel int8 weights, uint8 activations), and measures on `heldout_bag` (a drive with ground-truth depth,
e.g. `objdepth synth --seed 102`) the abs rel of fp32 and int8 depth against the ground truth (metric, no
scaling, evaluation mask 1e-3 < gt < 80 m), the pose difference, and both latencies. The int8 files enter the
manifest only when abs rel worsens by at most MAX_ABS_REL_LOSS relative (or with `force`); otherwise they
are removed and Int8Error says by how much. ObjectNet stays fp32 (its scores feed NMS thresholds).
`quantize_files` and `accept_int8` are its two steps without the bags (bench/bench_backends.py calibrates
on synthetic frames in memory).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_text
from .backends import OnnxEngine, require, time_frames
from .onnx_export import MANIFEST, file_sha256, read_manifest

MIN_CALIB_FRAMES = 16
MAX_ABS_REL_LOSS = 0.02  # refuse int8 if abs rel grows by more than 2 % of the fp32 abs rel


class Int8Error(RuntimeError):
    """Calibration data that is too small, or an int8 model that costs too much accuracy; names the fix."""


def bag_tensors(bag: str | Path, size: tuple[int, int], limit: int | None = None) -> list[tuple[np.ndarray, Any]]:
    """(1, 3, h, w) float32 RGB in [0, 1] at `size` = (w, h) of each frame of `bag`, with the frame."""
    import cv2

    from ..bag.readers import read_frames

    out = []
    for frame in read_frames(bag):
        img = frame.image
        if (img.shape[1], img.shape[0]) != tuple(size):
            img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_AREA)
        out.append((np.ascontiguousarray(img.transpose(2, 0, 1)[None], dtype=np.float32) / 255.0, frame))
        if limit is not None and len(out) >= limit:
            break
    return out


class _Reader:
    """onnxruntime.quantization.CalibrationDataReader over a list of feeds."""

    def __init__(self, feeds: list[dict[str, np.ndarray]]) -> None:
        self._it = iter(feeds)

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)


def _quantize(src: Path, dst: Path, feeds: list[dict[str, np.ndarray]]) -> None:
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    reader = type("Reader", (_Reader, CalibrationDataReader), {})(feeds)
    tmp = dst.with_name(f".{dst.name}.partial")
    pre = dst.with_name(f".{dst.name}.pre.onnx")
    try:
        quant_pre_process(str(src), str(pre))  # shape inference and graph fusions, as onnxruntime recommends
        quantize_static(str(pre), str(tmp), reader, quant_format=QuantFormat.QDQ, per_channel=True,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
        tmp.replace(dst)
    finally:
        tmp.unlink(missing_ok=True)
        pre.unlink(missing_ok=True)


def abs_rel(pred: np.ndarray, gt: np.ndarray, max_depth: float = 80.0) -> tuple[float, int]:
    """Sum of |pred - gt| / gt over valid pixels (1e-3 < gt < max_depth, finite), and their count."""
    with np.errstate(invalid="ignore"):
        m = np.isfinite(gt) & (gt > 1e-3) & (gt < max_depth) & np.isfinite(pred)
    return float((np.abs(pred[m] - gt[m]) / gt[m]).sum()), int(m.sum())


def quantize_files(folder: str | Path, calib: list[np.ndarray]) -> dict[str, dict[str, Any]]:
    """Write depth.int8.onnx and pose.int8.onnx of the export in `folder`, calibrated on `calib` ((1, 3, h, w)
    float32 RGB in [0, 1] at the export's input size, at least MIN_CALIB_FRAMES; PoseNet on consecutive pairs);
    returns their manifest entries (not yet in the manifest: `accept_int8`)."""
    if len(calib) < MIN_CALIB_FRAMES:
        raise Int8Error(f"{len(calib)} calibration frames; int8 calibration needs at least {MIN_CALIB_FRAMES}")
    folder = Path(folder)
    manifest = read_manifest(folder)
    _quantize(folder / "depth.onnx", folder / "depth.int8.onnx", [{"image": x} for x in calib])
    _quantize(folder / "pose.onnx", folder / "pose.int8.onnx",
              [{"earlier": a, "later": b} for a, b in zip(calib, calib[1:])])
    return {name: {**manifest["files"][name], "file": f"{name}.int8.onnx",
                   "sha256": file_sha256(folder / f"{name}.int8.onnx")} for name in ("depth", "pose")}


def accept_int8(folder: str | Path, files: dict[str, dict[str, Any]], report: dict[str, Any]) -> None:
    """Put the int8 `files` into the manifest of `folder` (the backends' `int8: true` runs them), with `report`
    saying how they were made and what they cost."""
    manifest = read_manifest(folder)
    manifest["int8"] = {"backend": "onnxruntime", "files": files, "report": report}
    write_text(Path(folder) / MANIFEST, json.dumps(manifest, indent=2) + "\n")


def quantize_export(folder: str | Path, calib_bag: str | Path, heldout_bag: str | Path, threads: int = 1,
                    force: bool = False, max_calib: int = 64) -> dict[str, Any]:
    """Quantize DepthNet and PoseNet of the export in `folder` (module docstring); returns the int8 report."""
    import cv2

    require("onnxruntime")
    folder = Path(folder)
    manifest = read_manifest(folder)
    w, h = manifest["input_size"]
    calib = [x for x, _ in bag_tensors(calib_bag, (w, h), max_calib)]
    if len(calib) < MIN_CALIB_FRAMES:
        raise Int8Error(f"calibration bag {calib_bag} has {len(calib)} frames; int8 calibration needs at least "
                        f"{MIN_CALIB_FRAMES} (record a longer drive, e.g. objdepth synth --frames 32)")
    heldout = bag_tensors(heldout_bag, (w, h))
    if not heldout or heldout[0][1].depth is None:
        raise Int8Error(f"held-out bag {heldout_bag} has no ground-truth depth to measure the int8 cost on; "
                        "give a drive with /gt/depth (objdepth synth)")
    t0 = time.perf_counter()
    files = quantize_files(folder, calib)
    seconds = time.perf_counter() - t0
    fp32 = OnnxEngine("onnxruntime", folder, {**manifest, "files": {k: manifest["files"][k] for k in files}}, threads)
    int8 = OnnxEngine("onnxruntime", folder, {**manifest, "files": files}, threads)
    lo, hi = manifest["min_depth"], manifest["max_depth"]
    a, b = 1.0 / lo - 1.0 / hi, 1.0 / hi
    sums = {"fp32": [0.0, 0], "int8": [0.0, 0]}
    pose_diff = pose_scale = 0.0
    for i, (x, frame) in enumerate(heldout):
        gt = frame.depth
        for name, engine in (("fp32", fp32), ("int8", int8)):
            depth = 1.0 / (a * engine.depth_disp(x)[0, 0] + b)
            depth = cv2.resize(depth, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_LINEAR)
            s, n = abs_rel(depth, gt)
            sums[name][0] += s
            sums[name][1] += n
        if i:
            prev = heldout[i - 1][0]
            ref = fp32.pose(prev, x)
            pose_diff = max(pose_diff, float(np.abs(int8.pose(prev, x) - ref).max()))
            pose_scale = max(pose_scale, float(np.abs(ref).max()))
    rel = {k: s / max(n, 1) for k, (s, n) in sums.items()}
    x = heldout[0][0]
    report = {
        "calibration_bag": str(calib_bag), "calibration_frames": len(calib), "heldout_bag": str(heldout_bag),
        "heldout_frames": len(heldout), "abs_rel_fp32": rel["fp32"], "abs_rel_int8": rel["int8"],
        "abs_rel_change": rel["int8"] / rel["fp32"] - 1 if rel["fp32"] > 0 else 0.0,
        "pose_max_abs_diff": pose_diff, "pose_max_abs": pose_scale, "quantize_s": seconds, "threads": threads,
        "depth_ms": {"fp32": time_frames(lambda: fp32.depth_disp(x)), "int8": time_frames(lambda: int8.depth_disp(x))},
        "pose_ms": {"fp32": time_frames(lambda: fp32.pose(x, x)), "int8": time_frames(lambda: int8.pose(x, x))},
        "accepted": False,
    }
    if report["abs_rel_change"] > MAX_ABS_REL_LOSS and not force:
        for name in files:
            (folder / f"{name}.int8.onnx").unlink(missing_ok=True)
        raise Int8Error(f"int8 worsens abs rel on {heldout_bag} from {rel['fp32']:.4f} to {rel['int8']:.4f} "
                        f"({100 * report['abs_rel_change']:+.1f} %, limit +{100 * MAX_ABS_REL_LOSS:.0f} %); the int8 "
                        "files were not kept (calibrate on more representative frames, or --force)")
    report["accepted"] = True
    accept_int8(folder, files, report)
    return report


def int8_manifest(manifest: dict[str, Any], folder: str | Path) -> dict[str, Any]:
    """`manifest` with DepthNet and PoseNet replaced by their accepted int8 files (ExportError if there are none
    or they changed since)."""
    from .onnx_export import ExportError

    q = manifest.get("int8")
    fix = (f"objdepth export --checkpoint MODEL.pt --out {folder} --int8 --calib BAG --heldout BAG, or set "
           "int8 false")
    if not q:
        raise ExportError(f"{folder} holds no accepted int8 models; {fix}")
    for entry in q["files"].values():
        path = Path(folder) / entry["file"]
        if not path.is_file() or file_sha256(path) != entry["sha256"]:
            raise ExportError(f"{path} is missing or not the file its manifest was written with; {fix}")
    return {**manifest, "files": {**manifest["files"], **q["files"]}}
