"""`objdepth export`: the three networks as ONNX files plus a manifest (runtime.onnx_export), for the ONNX
Runtime / OpenVINO backends of the node and `objdepth infer`, or for other runtimes (TensorRT on a Jetson)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--size must be WIDTHxHEIGHT, e.g. 640x192, got {text!r}") from exc
    return w, h


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export",
        help="export DepthNet, PoseNet and ObjectNet as ONNX files with a manifest",
        description="Write DIR/depth.onnx (image -> sigmoid disparity), DIR/pose.onnx (earlier, later -> axis-angle "
        "and translation), DIR/objects.onnx (image -> ObjectNet's per-anchor outputs; decoding and NMS stay in "
        "Python) and DIR/manifest.json (input sizes, normalisation, min/max depth, opset, torch version, the "
        "checkpoint's sha256). Static shapes, batch 1, fp32. Each file is written atomically. Then the exported "
        "networks are run beside PyTorch on a random frame and the largest differences printed. Needs the onnx "
        "package (pip install -e '.[onnx]').",
    )
    p.add_argument("--checkpoint", type=Path, required=True, help="model checkpoint (objdepth train)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--format", choices=("onnx",), default="onnx", help="file format (onnx)")
    p.add_argument("--size", type=_size, metavar="WxH",
                   help="DepthNet/PoseNet input size, multiples of 32 (default the checkpoint's); ObjectNet keeps "
                   "the checkpoint's (its anchors are sized for it)")
    p.add_argument("--no-objects", action="store_true", help="export DepthNet and PoseNet only")
    p.add_argument("--no-check", action="store_true", help="skip the comparison with PyTorch")
    p.add_argument("--int8", action="store_true",
                   help="also int8 DepthNet and PoseNet (ONNX Runtime static quantization), kept only if abs rel on "
                   "--heldout worsens by at most 2 %% relative (use them with int8: true / objdepth infer --int8)")
    p.add_argument("--calib", type=Path, metavar="BAG", help="with --int8: calibration frames (>= 16) from this bag")
    p.add_argument("--heldout", type=Path, metavar="BAG",
                   help="with --int8: a drive with ground-truth depth, other than the calibration one "
                   "(objdepth synth --seed N)")
    p.add_argument("--force-int8", action="store_true", help="keep the int8 files whatever their accuracy cost")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    import importlib.util

    if importlib.util.find_spec("onnx") is None:
        print("objdepth export: the onnx package is not installed: pip install onnx (or pip install -e '.[onnx]')",
              file=sys.stderr)
        return 2
    if args.int8 and (args.calib is None or args.heldout is None):
        print("objdepth export: --int8 needs --calib BAG (calibration frames) and --heldout BAG (a drive with "
              "ground-truth depth to measure the accuracy cost on)", file=sys.stderr)
        return 2
    from ..model.checkpoint import CheckpointError, load_checkpoint
    from ..runtime.onnx_export import ExportError, export_onnx

    try:
        models, _ = load_checkpoint(args.checkpoint, device="cpu")
        manifest = export_onnx(models.eval(), args.out, args.size, checkpoint=args.checkpoint,
                               objects=not args.no_objects)
    except (CheckpointError, ExportError, FileNotFoundError, OSError, ValueError) as exc:
        print(f"objdepth export: {exc}", file=sys.stderr)
        return 1
    w, h = manifest["input_size"]
    print(f"objdepth export: wrote {', '.join(e['file'] for e in manifest['files'].values())} and manifest.json "
          f"to {args.out} ({w}x{h}, opset {manifest['opset']})", file=sys.stderr)
    if not args.no_check:
        _check(args, models, manifest)
    if args.int8:
        return _int8(args)
    return 0


def _int8(args: argparse.Namespace) -> int:
    import torch

    from ..bag.schema import BagSchemaError
    from ..runtime.backends import BackendError
    from ..runtime.int8 import Int8Error, quantize_export

    try:
        r = quantize_export(args.out, args.calib, args.heldout, threads=torch.get_num_threads(),
                            force=args.force_int8)
    except (Int8Error, BackendError, BagSchemaError, FileNotFoundError, ValueError) as exc:
        print(f"objdepth export: {exc}", file=sys.stderr)
        return 1
    print(f"objdepth export: int8 depth/pose kept (calibrated on {r['calibration_frames']} frames in "
          f"{r['quantize_s']:.0f} s): abs rel {r['abs_rel_fp32']:.4f} fp32 -> {r['abs_rel_int8']:.4f} int8 "
          f"({100 * r['abs_rel_change']:+.1f} %) on {r['heldout_frames']} held-out frames, pose max |diff| "
          f"{r['pose_max_abs_diff']:.2g} (of {r['pose_max_abs']:.2g}); DepthNet {r['depth_ms']['fp32']:.0f} -> "
          f"{r['depth_ms']['int8']:.0f} ms, "
          f"PoseNet {r['pose_ms']['fp32']:.0f} -> {r['pose_ms']['int8']:.0f} ms ({r['threads']} thread(s))",
          file=sys.stderr)
    return 0


def _check(args: argparse.Namespace, models, manifest: dict) -> None:
    import torch

    from ..runtime.backends import OnnxEngine, available

    w, h = manifest["input_size"]
    backend = next((b for b in ("onnxruntime", "openvino") if available(b)), None)
    if backend is None:
        print("objdepth export: no runtime to check the files with (pip install onnxruntime); not checked",
              file=sys.stderr)
        return
    from ..runtime.backend_select import compare_with_torch

    engine = OnnxEngine(backend, args.out, manifest, torch.get_num_threads())
    g = torch.Generator().manual_seed(0)
    frames = [torch.rand(1, 3, h, w, generator=g) for _ in range(2)]
    ow, oh = manifest["objects_input_size"]
    obj = [torch.rand(1, 3, oh, ow, generator=g)] if "objects" in manifest["files"] else None
    d = compare_with_torch(models, engine, frames, obj)
    objects = f", object scores {d['scores']:.2g}, boxes {d['boxes']:.2g} (of {d['boxes_scale']:.2g})" if obj else ""
    print(f"objdepth export: {backend} vs PyTorch on random frames: disparity max |diff| {d['disp']:.2g}, pose "
          f"{d['pose']:.2g} (of {d['pose_scale']:.2g}){objects}", file=sys.stderr)
