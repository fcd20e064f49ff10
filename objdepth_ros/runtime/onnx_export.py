"""ONNX export of the three networks, and the manifest that says what the files are.

`export_onnx(models, out_dir)` writes, each file atomically (`atomic.atomic_path`), the manifest last:
  depth.onnx     image (1, 3, H, W) RGB float32 in [0, 1] -> disp (1, 1, H, W) sigmoid disparity at full
                 resolution; metric depth = disp_to_depth(disp, min_depth, max_depth) from the manifest
  pose.onnx      earlier, later (1, 3, H, W) each -> pose (1, 6): axis-angle (3) and translation (3) of the
                 later camera w.r.t. the earlier one (PoseNet.forward); the 4x4 matrix is built in Python
  objects.onnx   image (1, 3, h, w) at objects_input_size -> cls_logits (1, L, C + 1), box2d (1, L, 4),
                 box3d (1, L, 7; 8 with objects.depth_uncertainty): ObjectNet's backbone + head; decoding, NMS
                 and rotation refinement stay in Python (ObjectNet.decode with the checkpoint's anchors)
  manifest.json  sizes, normalisation (inside the networks), min/max depth, opset, torch version, the
                 checkpoint's sha256 and a fingerprint of the weights themselves, each file's sha256

Shapes are static (batch 1, the manifest's sizes): the runtimes plan their kernels for them once.
`check_manifest` refuses files that do not belong to the weights or input size at hand, with the fix.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..atomic import atomic_path, write_text
from ..model.depth import MONODEPTH_MEAN, MONODEPTH_STD
from ..model.networks import Models
from ..model.objects import IMAGENET_MEAN, IMAGENET_STD

FORMAT = "objdepth_ros.onnx"
FORMAT_VERSION = 1
OPSET = 17
MANIFEST = "manifest.json"
NETWORKS = ("depth", "pose", "objects")


class ExportError(RuntimeError):
    """ONNX files that are missing, unreadable, or not those of the weights / input size at hand."""


def cache_root() -> Path:
    """~/.cache/objdepth_ros (or $XDG_CACHE_HOME/objdepth_ros): exported models and the backend choices."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "objdepth_ros"


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def weights_sha256(models: Models) -> str:
    """A fingerprint of the networks' weights and buffers (names, shapes, fp32 values), so that ONNX files are
    matched to the weights they came from also where no checkpoint file exists (after online fine-tuning)."""
    h = hashlib.sha256()
    for name in NETWORKS:
        for key, value in sorted(getattr(models, name).state_dict().items()):
            t = value.detach().cpu()
            t = t.float() if t.is_floating_point() else t
            h.update(f"{name}.{key}:{tuple(t.shape)}:{t.dtype}".encode())
            h.update(t.contiguous().numpy().tobytes())
    return h.hexdigest()


class _Depth(nn.Module):
    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)[0]


class _Pose(nn.Module):
    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, earlier: torch.Tensor, later: torch.Tensor) -> torch.Tensor:
        x = (torch.cat([earlier, later], 1) - MONODEPTH_MEAN) / MONODEPTH_STD
        return self.net.decoder(self.net.encoder(x)[-1])


class _Objects(nn.Module):
    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        out = self.net(image)
        return out.cls_logits, out.box2d, out.box3d


def _fp32_copy(net: nn.Module) -> nn.Module:
    """An fp32, NCHW, eval-mode copy: the caller's module may be prepared for bf16 / channels-last inference."""
    import copy

    net = copy.deepcopy(net).float().to("cpu", memory_format=torch.contiguous_format)
    return net.eval()


def _export_one(module: nn.Module, args: tuple[torch.Tensor, ...], path: Path, inputs: list[str],
                outputs: list[str]) -> None:
    module = module.eval()  # the exporter restores the wrapper's mode recursively: it must be eval already
    with atomic_path(path) as tmp, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # TorchScript exporter deprecation and tracer notes
        torch.onnx.export(module, args, str(tmp), dynamo=False, opset_version=OPSET, input_names=inputs,
                          output_names=outputs, do_constant_folding=True)


def export_onnx(models: Models, out_dir: str | Path, input_size: tuple[int, int] | None = None,
                checkpoint: str | Path | None = None, objects: bool = True) -> dict[str, Any]:
    """Write depth.onnx, pose.onnx (and objects.onnx) and manifest.json into `out_dir`; returns the manifest.

    `input_size` (w, h) of DepthNet/PoseNet (default the checkpoint's); ObjectNet always gets the
    checkpoint's objects_input_size (its anchors are sized for it). `checkpoint`: the file the weights came
    from, whose sha256 goes into the manifest (None after fine-tuning).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mc = models.config
    w, h = (int(v) for v in (input_size or mc.input_size))
    if w <= 0 or h <= 0 or w % 32 or h % 32 or min(w, h) < 64:
        raise ExportError(f"export size {w}x{h}: width and height must be multiples of 32 and at least 64")
    ow, oh = (int(v) for v in mc.objects_input_size)
    (out / MANIFEST).unlink(missing_ok=True)  # the files below are not those of an old manifest any more
    files: dict[str, Any] = {}
    x = torch.rand(1, 3, h, w)
    _export_one(_Depth(_fp32_copy(models.depth)), (x,), out / "depth.onnx", ["image"], ["disp"])
    files["depth"] = {"file": "depth.onnx", "inputs": {"image": [1, 3, h, w]}, "outputs": ["disp"]}
    _export_one(_Pose(_fp32_copy(models.pose)), (x, torch.rand(1, 3, h, w)), out / "pose.onnx",
                ["earlier", "later"], ["pose"])
    files["pose"] = {"file": "pose.onnx", "inputs": {"earlier": [1, 3, h, w], "later": [1, 3, h, w]},
                     "outputs": ["pose"]}
    if objects:
        _export_one(_Objects(_fp32_copy(models.objects)), (torch.rand(1, 3, oh, ow),), out / "objects.onnx",
                    ["image"], ["cls_logits", "box2d", "box3d"])
        files["objects"] = {"file": "objects.onnx", "inputs": {"image": [1, 3, oh, ow]},
                            "outputs": ["cls_logits", "box2d", "box3d"]}
    for entry in files.values():
        entry["sha256"] = file_sha256(out / entry["file"])
    import onnx

    manifest = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "input_size": [w, h],
        "objects_input_size": [ow, oh],
        "input": "RGB float32 in [0, 1], NCHW, batch 1; the normalisation below is inside the networks",
        "normalisation": {"depth": {"mean": MONODEPTH_MEAN, "std": MONODEPTH_STD},
                          "pose": {"mean": MONODEPTH_MEAN, "std": MONODEPTH_STD},
                          "objects": {"mean": list(IMAGENET_MEAN), "std": list(IMAGENET_STD)}},
        "min_depth": float(mc.min_depth),
        "max_depth": float(mc.max_depth),
        "pose_scale": "the 6 outputs are already scaled (rotation_scale, translation_scale applied)",
        "opset": OPSET,
        "torch_version": torch.__version__,
        "onnx_version": onnx.__version__,
        "checkpoint": str(checkpoint) if checkpoint else None,
        "checkpoint_sha256": file_sha256(checkpoint) if checkpoint else None,
        "weights_sha256": weights_sha256(models),
        "files": files,
    }
    write_text(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    return manifest


def read_manifest(out_dir: str | Path) -> dict[str, Any]:
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        raise ExportError(f"no {MANIFEST} in {out_dir}: export the models first (objdepth export --checkpoint "
                          f"MODEL.pt --out {out_dir})")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ExportError(f"{path} is unreadable ({exc}); export again with objdepth export") from exc
    if manifest.get("format") != FORMAT or manifest.get("version") != FORMAT_VERSION:
        raise ExportError(f"{path} is not an objdepth_ros ONNX manifest of version {FORMAT_VERSION}; export again")
    return manifest


def check_manifest(out_dir: str | Path, weights: str, input_size: tuple[int, int], objects: bool,
                   verify_files: bool = True) -> dict[str, Any]:
    """The manifest of `out_dir` if its files are those of `weights` (weights_sha256) at `input_size`, else
    ExportError naming the mismatch and the fix."""
    out = Path(out_dir)
    m = read_manifest(out)
    fix = f"re-export: objdepth export --checkpoint MODEL.pt --out {out} --size {input_size[0]}x{input_size[1]}"
    if m["weights_sha256"] != weights:
        raise ExportError(f"the ONNX files in {out} come from other weights (checkpoint {m.get('checkpoint')}, "
                          f"weights {m['weights_sha256'][:12]} vs {weights[:12]}); {fix}")
    if tuple(m["input_size"]) != tuple(input_size):
        raise ExportError(f"the ONNX files in {out} are for input {m['input_size'][0]}x{m['input_size'][1]}, "
                          f"not {input_size[0]}x{input_size[1]}; {fix}")
    needed = ("depth", "pose", "objects") if objects else ("depth", "pose")
    for name in needed:
        entry = m["files"].get(name)
        if entry is None:
            raise ExportError(f"{out} has no {name}.onnx (exported without ObjectNet); {fix}")
        path = out / entry["file"]
        if not path.is_file():
            raise ExportError(f"{path} is missing; {fix}")
        if verify_files and file_sha256(path) != entry["sha256"]:
            raise ExportError(f"{path} is not the file its manifest was written with (sha256 differs); {fix}")
    return m
