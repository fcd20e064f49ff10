"""One checkpoint file for the three networks: weights, the config that built them, anchors, input size.

Layout (a `torch.save`d dict, read back with `weights_only=True`, so loading runs no pickled code):
  format         "objdepth_ros.models"
  version        FORMAT_VERSION
  config         ModelConfig.to_dict()
  input_size     [width, height] of DepthNet/PoseNet input; objects_input_size: the same for ObjectNet
  anchors        shapes, priors, target mean/std (also inside the ObjectNet weights; here for reading)
  state_dict     {"depth": ..., "pose": ..., "objects": ...}
  extra          whatever the caller passed (built-in types and tensors only), e.g. step, optimizer state
Writes go to a temporary file in the same folder, then os.replace, so a crash never leaves half a file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from ..atomic import atomic_path
from .config import ModelConfig
from .networks import Models

FORMAT = "objdepth_ros.models"
FORMAT_VERSION = 1


class CheckpointError(RuntimeError):
    """A checkpoint file is missing, unreadable, or not one of ours; the message names the path."""


def save_checkpoint(path: str | Path, models: Models, extra: dict[str, Any] | None = None) -> Path:
    """Write `models` (and `extra`) to `path` atomically; returns the path."""
    path = Path(path)
    _check_plain(extra or {}, "extra")
    path.parent.mkdir(parents=True, exist_ok=True)
    a = models.objects.anchors
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "config": models.config.to_dict(),
        "input_size": list(models.config.input_size),
        "objects_input_size": list(models.config.objects_input_size),
        "anchors": {
            "shapes": a.shapes.detach().cpu().clone(),
            "priors": a.priors.detach().cpu().clone(),
            "target_mean": a.target_mean.detach().cpu().clone(),
            "target_std": a.target_std.detach().cpu().clone(),
            "fitted": bool(a.fitted),
        },
        "state_dict": {name: _cpu(getattr(models, name).state_dict()) for name in ("depth", "pose", "objects")},
        "extra": extra or {},
    }
    with atomic_path(path, fsync=True) as tmp:
        torch.save(payload, tmp)
    return path


def _check_plain(value: Any, where: str) -> None:
    """Only what `torch.load(weights_only=True)` reads back may go into a checkpoint."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise TypeError(f"checkpoint {where}: key {k!r} must be a str or int")
            _check_plain(v, f"{where}[{k!r}]")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
    elif not (value is None or isinstance(value, (str, int, float, bool, torch.Tensor))):
        raise TypeError(
            f"checkpoint {where} is a {type(value).__name__}; use built-in types or tensors "
            "(e.g. torch.as_tensor for arrays, .tolist() for NumPy values)"
        )


def _cpu(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu() for k, v in state.items()}


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """The checkpoint's dict, checked for format and version; CheckpointError says what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or not a torch file ({type(exc).__name__}: {exc}); "
            "it may be truncated: use another checkpoint or re-save it"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an objdepth_ros model checkpoint (no format '{FORMAT}')")
    version = payload.get("version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version}; this objdepth_ros reads up to {FORMAT_VERSION}: "
            "update objdepth_ros"
        )
    for key in ("config", "state_dict"):
        if key not in payload:
            raise CheckpointError(f"checkpoint {path} lacks '{key}'")
    return payload


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[Models, dict[str, Any]]:
    """Rebuild the networks from the file alone; returns (models in eval mode on `device`, meta).

    `meta` holds everything but the weights: format, version, config, input sizes, anchors, extra.
    """
    payload = read_checkpoint(path)
    try:
        config = ModelConfig.from_dict(payload["config"])
    except (ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint {path} holds an invalid model config: {exc}") from exc
    models = Models(config)
    states = payload["state_dict"]
    for name in ("depth", "pose", "objects"):
        if name not in states:
            raise CheckpointError(f"checkpoint {path} has no weights for '{name}'")
        try:
            getattr(models, name).load_state_dict(states[name], strict=True)
        except RuntimeError as exc:
            raise CheckpointError(f"checkpoint {path}: the '{name}' weights do not fit its config: {exc}") from exc
    meta = {k: v for k, v in payload.items() if k != "state_dict"}
    return models.to(device).eval(), meta
