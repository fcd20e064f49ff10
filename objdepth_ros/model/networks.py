"""The three networks together: `Models` (one nn.Module container) and `build_models(config)`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from torch import nn

from .backbones import LoadReport, PretrainedLoadError, load_pretrained, read_state_dict
from .config import ModelConfig
from .depth import DepthNet
from .objects import ObjectNet
from .pose import PoseNet


class Models(nn.Module):
    """DepthNet `.depth`, PoseNet `.pose`, ObjectNet `.objects`, and the `.config` that built them."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.depth = DepthNet(config)
        self.pose = PoseNet(config)
        self.objects = ObjectNet(config)

    def load_imagenet(
        self, resnet: str | Path | None = None, densenet: str | Path | None = None
    ) -> dict[str, LoadReport]:
        """Initialise the encoders from torchvision ImageNet files: `resnet` (resnet18/34 matching the
        configured encoders) into DepthNet and PoseNet (conv1 tiled over 2 frames), `densenet` into ObjectNet.
        Raises PretrainedLoadError naming the keys when a file does not fit."""
        reports = {}
        if resnet is not None:
            reports["depth"] = load_pretrained(self.depth.encoder, resnet)
            reports["pose"] = load_pretrained(self.pose.encoder, resnet)
        if densenet is not None:
            reports["objects"] = load_pretrained(self.objects.backbone, densenet)
        return reports


    def load_imagenet_files(self, paths: Sequence[str | Path]) -> dict[str, LoadReport]:
        """`load_imagenet` with files routed by their keys: a torchvision ResNet state dict goes into DepthNet
        and PoseNet, a DenseNet one into ObjectNet (the `imagenet_weights` config key, `--imagenet-weights`)."""
        found: dict[str, Path] = {}
        for path in map(Path, paths):
            keys = list(read_state_dict(path))
            kind = "densenet" if any(k.startswith("features.") for k in keys) else (
                "resnet" if any(k.startswith("layer1.") for k in keys) else None)
            if kind is None:
                raise PretrainedLoadError(
                    f"{path} is neither a torchvision ResNet nor a DenseNet state dict (its first keys: "
                    f"{', '.join(keys[:3])}); give resnet18/34 and densenet121 ImageNet files")
            if kind in found:
                raise PretrainedLoadError(f"two {kind} weight files given: {found[kind]} and {path}")
            found[kind] = path
        return self.load_imagenet(found.get("resnet"), found.get("densenet"))


def build_models(config: ModelConfig | None = None) -> Models:
    """Fresh, randomly initialised networks for `config` (default: the paper's architectures)."""
    return Models((config or ModelConfig()).validate())
