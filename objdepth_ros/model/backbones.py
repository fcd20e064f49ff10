"""ResNet and DenseNet feature extractors whose state-dict keys and shapes match torchvision's.

Written here so the package needs no torchvision, yet `load_pretrained` takes the ImageNet files users
already have (`resnet18-*.pth`, `resnet34-*.pth`, `densenet121-*.pth`: `torch.save` of a state dict).
The classification heads (`fc`, `classifier`) are left out: the encoders never use them, so they would
only be dead weight in every checkpoint; `load_pretrained` reports them as ignored, not as unexpected.

`width` scales every channel count (1.0 = torchvision's architecture), for the CPU "lite" models.
A ResNet built for `num_input_images` > 1 takes the images stacked along channels (PoseNet: 2 frames =
6 channels); pretrained `conv1` weights are then tiled over the images and divided by their number
(Monodepth2), so the sum over the stack starts out as the ImageNet filter response.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional

RESNET_LAYERS = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}
HEAD_PREFIXES = ("fc.", "classifier.")  # ImageNet classifier heads, unused by the encoders


def _scaled(channels: int, width: float) -> int:
    return max(1, int(round(channels * width)))


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock (names conv1, bn1, conv2, bn2, downsample.0/1)."""

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, padding=dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = functional.relu(self.bn1(self.conv1(x)), inplace=True)
        out = self.bn2(self.conv2(out))
        return functional.relu(out + identity, inplace=True)


class ResNet(nn.Module):
    """ResNet18/34 encoder returning the 5 Monodepth2 features (strides 2, 4, 8, 16, 32).

    `channels` lists their channel counts ([64, 64, 128, 256, 512] at width 1).
    """

    def __init__(self, arch: str = "resnet18", width: float = 1.0, num_input_images: int = 1):
        super().__init__()
        if arch not in RESNET_LAYERS:
            raise ValueError(f"unknown ResNet '{arch}': choose one of {sorted(RESNET_LAYERS)}")
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be >= 1, got {num_input_images}")
        self.arch = arch
        self.num_input_images = num_input_images
        c = [_scaled(n, width) for n in (64, 64, 128, 256, 512)]
        self.channels = c
        self.conv1 = nn.Conv2d(3 * num_input_images, c[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(c[0])
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        blocks = RESNET_LAYERS[arch]
        in_ch = c[0]
        for i, (n, out_ch) in enumerate(zip(blocks, c[1:])):
            stride = 1 if i == 0 else 2
            layer = [BasicBlock(in_ch, out_ch, stride)] + [BasicBlock(out_ch, out_ch) for _ in range(n - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*layer))
            in_ch = out_ch
        _init_weights(self)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f0 = functional.relu(self.bn1(self.conv1(x)), inplace=True)
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


class _DenseLayer(nn.Module):
    def __init__(self, in_ch: int, growth_rate: int, bn_size: int, dilation: int = 1):
        super().__init__()
        self.norm1 = nn.BatchNorm2d(in_ch)
        self.conv1 = nn.Conv2d(in_ch, bn_size * growth_rate, 1, bias=False)
        self.norm2 = nn.BatchNorm2d(bn_size * growth_rate)
        self.conv2 = nn.Conv2d(bn_size * growth_rate, growth_rate, 3, padding=dilation, dilation=dilation, bias=False)

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        x = torch.cat(features, 1)
        x = self.conv1(functional.relu(self.norm1(x), inplace=True))
        return self.conv2(functional.relu(self.norm2(x), inplace=True))


class _DenseBlock(nn.ModuleDict):
    def __init__(self, num_layers: int, in_ch: int, growth_rate: int, bn_size: int, dilation: int = 1):
        super().__init__()
        for i in range(num_layers):
            self[f"denselayer{i + 1}"] = _DenseLayer(in_ch + i * growth_rate, growth_rate, bn_size, dilation)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = [x]
        for layer in self.values():
            features.append(layer(features))
        return torch.cat(features, 1)


class _Transition(nn.Module):
    def __init__(self, in_ch: int, out_ch: int, pool: bool):
        super().__init__()
        self.norm = nn.BatchNorm2d(in_ch)
        self.conv = nn.Conv2d(in_ch, out_ch, 1, bias=False)
        self.pool = nn.AvgPool2d(2, 2) if pool else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.conv(functional.relu(self.norm(x), inplace=True)))


class DenseNet(nn.Module):
    """DenseNet feature extractor (`features.*` keys as torchvision), optionally at output stride 16.

    With `stride16` (M3D-RPN) the last transition's pooling is removed and the 3x3 convolutions of the last
    dense block are dilated by 2, keeping the receptive field while halving the stride. Defaults build
    densenet121 (growth 32, blocks 6-12-24-16, 64 initial features, bottleneck 4); the output (after
    `features.norm5`, no ReLU, as torchvision's `.features`) has `out_channels` channels.
    """

    def __init__(
        self,
        growth_rate: int = 32,
        block_config: Sequence[int] = (6, 12, 24, 16),
        num_init_features: int = 64,
        bn_size: int = 4,
        stride16: bool = True,
    ):
        super().__init__()
        self.arch = "densenet"
        self.stride = 16 if stride16 else 32
        f = nn.Sequential()
        f.add_module("conv0", nn.Conv2d(3, num_init_features, 7, 2, 3, bias=False))
        f.add_module("norm0", nn.BatchNorm2d(num_init_features))
        f.add_module("relu0", nn.ReLU(inplace=True))
        f.add_module("pool0", nn.MaxPool2d(3, 2, 1))
        ch = num_init_features
        last = len(block_config) - 1
        for i, n in enumerate(block_config):
            dilation = 2 if stride16 and i == last else 1
            f.add_module(f"denseblock{i + 1}", _DenseBlock(n, ch, growth_rate, bn_size, dilation))
            ch += n * growth_rate
            if i != last:
                pool = not (stride16 and i == last - 1)
                f.add_module(f"transition{i + 1}", _Transition(ch, ch // 2, pool))
                ch //= 2
        f.add_module("norm5", nn.BatchNorm2d(ch))
        self.features = f
        self.out_channels = ch
        _init_weights(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.features(x)


def _init_weights(module: nn.Module) -> None:
    """torchvision's initialisation: Kaiming-normal convolutions, unit-gain batch norms."""
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


# Old torchvision DenseNet files name 'denselayer1.norm.1.weight' what modules now call 'norm1.weight'.
_OLD_DENSENET_KEY = re.compile(
    r"^(.*denselayer\d+\.(?:norm|relu|conv))\.((?:[12])\.(?:weight|bias|running_mean|running_var))$"
)


class PretrainedLoadError(RuntimeError):
    """A weight file does not fit the network; the message names every offending key."""


@dataclass
class LoadReport:
    """What `load_pretrained` did, by state-dict key."""

    loaded: list[str] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)  # in the network, not in the file
    unexpected: list[str] = field(default_factory=list)  # in the file, not in the network
    mismatched: list[str] = field(default_factory=list)  # 'key: file (shape) vs network (shape)'
    ignored_head: list[str] = field(default_factory=list)  # ImageNet classifier keys, unused
    tiled: list[str] = field(default_factory=list)  # conv1 weights tiled over input images

    @property
    def ok(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def problems(self, first: int = 3) -> str:
        """One line: the counts of missing, unexpected and mis-shaped keys, each with its first `first` keys."""
        parts = []
        for name, keys in (("missing keys", self.missing), ("unexpected keys", self.unexpected),
                           ("shape mismatches", self.mismatched)):
            if keys:
                more = f" (+{len(keys) - first} more)" if len(keys) > first else ""
                parts.append(f"{name} ({len(keys)}): {', '.join(keys[:first])}{more}")
        return "; ".join(parts)

    def summary(self) -> str:
        lines = [f"loaded {len(self.loaded)} tensors"]
        if self.tiled:
            lines.append(f"tiled over input images: {', '.join(self.tiled)}")
        if self.ignored_head:
            lines.append(f"ignored classifier head: {', '.join(self.ignored_head)}")
        for name, keys in (("missing", self.missing), ("unexpected", self.unexpected)):
            if keys:
                lines.append(f"{name} keys ({len(keys)}): {', '.join(keys)}")
        if self.mismatched:
            lines.append(f"shape mismatches ({len(self.mismatched)}): {'; '.join(self.mismatched)}")
        return "\n".join(lines)


def read_state_dict(source: str | Path | Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    if isinstance(source, Mapping):
        return dict(source)
    path = Path(source)
    if not path.is_file():
        raise FileNotFoundError(f"pretrained weight file {path} does not exist")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise PretrainedLoadError(
            f"{path} is not a readable torch weight file ({type(exc).__name__}: {exc}); "
            "expected torch.save of a torchvision state dict, e.g. resnet18-f37072fd.pth"
        ) from exc
    if isinstance(obj, Mapping) and "state_dict" in obj and isinstance(obj["state_dict"], Mapping):
        obj = obj["state_dict"]
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise PretrainedLoadError(f"{path} does not hold a state dict (a mapping of names to tensors)")
    return dict(obj)


def load_pretrained(
    model: nn.Module, source: str | Path | Mapping[str, torch.Tensor], strict: bool = True
) -> LoadReport:
    """Load a torchvision-format state dict (file path or mapping) into a ResNet or DenseNet from this module.

    Keys are compared by name and shape; `num_batches_tracked` counters may be absent (old files), the
    classifier head is ignored, and a 3-channel `conv1` fills a multi-image `conv1` by tiling / N. With
    `strict` any missing, unexpected or mis-shaped key raises `PretrainedLoadError` naming them all (and
    nothing is loaded); otherwise the fitting tensors are loaded and the report lists the rest.
    """
    state = read_state_dict(source)
    state = {(_OLD_DENSENET_KEY.sub(r"\1\2", k)): v for k, v in state.items()}
    state = {k.removeprefix("module."): v for k, v in state.items()}
    own = model.state_dict()
    report = LoadReport()
    to_load: dict[str, torch.Tensor] = {}
    n_images = getattr(model, "num_input_images", 1)
    for key, value in state.items():
        if key.startswith(HEAD_PREFIXES):
            report.ignored_head.append(key)
            continue
        if key not in own:
            report.unexpected.append(key)
            continue
        target = own[key]
        tileable = value.dim() == 4 and value.shape[1] * n_images == target.shape[1]
        if key == "conv1.weight" and n_images > 1 and tileable and value.shape[0] == target.shape[0]:
            value = value.repeat(1, n_images, 1, 1) / n_images
            report.tiled.append(key)
        if value.shape != target.shape:
            report.mismatched.append(f"{key}: file {tuple(value.shape)} vs network {tuple(target.shape)}")
            continue
        to_load[key] = value.to(target.dtype)
    report.missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    if strict and not report.ok:
        where = f" {source}" if isinstance(source, (str, Path)) else ""
        raise PretrainedLoadError(
            f"pretrained weights{where} do not fit {type(model).__name__} ({getattr(model, 'arch', '')}): "
            f"{report.problems()}; use a torchvision file of the same architecture at width 1.0"
        )
    model.load_state_dict(to_load, strict=False)
    report.loaded = sorted(to_load)
    return report
