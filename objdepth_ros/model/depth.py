"""DepthNet: Monodepth2's ResNet encoder and multi-scale disparity decoder, and disparity -> metric depth.

Input: RGB float images in [0, 1], (N, 3, H, W), H and W multiples of 32 and at least 64. The encoder normalisation
(x - 0.45) / 0.225 (Monodepth2) is part of the network. Output: float32 sigmoid disparities at 4
scales, `disps[s]` of shape (N, 1, H / 2^s, W / 2^s), s = 0 full resolution; the disparity convolutions and
the sigmoid run in float32 under bf16 autocast too.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional

from .backbones import ResNet
from .config import ModelConfig
from .precision import float32, keep_float32, upcast

MONODEPTH_MEAN, MONODEPTH_STD = 0.45, 0.225
NUM_SCALES = 4


def disp_to_depth(disp: torch.Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> torch.Tensor:
    """Metric depth 1 / (a * disp + b) from sigmoid disparity: disp 0 -> max_depth, disp 1 -> min_depth.

    Computed in at least float32, so a bf16 network output does not lose more precision here.
    """
    b = 1.0 / max_depth
    a = 1.0 / min_depth - b
    return 1.0 / (a * upcast(disp) + b)


def check_input_size(x: torch.Tensor, multiple: int, name: str, minimum: int = 32) -> None:
    if x.dim() != 4 or x.shape[1] % 3:
        raise ValueError(f"{name} expects (N, 3*k, H, W) RGB images, got shape {tuple(x.shape)}")
    h, w = x.shape[-2:]
    if h % multiple or w % multiple:
        raise ValueError(f"{name} needs H and W multiples of {multiple}, got {h}x{w}; resize (and scale K)")
    if h < minimum or w < minimum:
        raise ValueError(f"{name} needs H and W of at least {minimum}, got {h}x{w}")


def reflection_pad1(x: torch.Tensor) -> torch.Tensor:
    """Reflection padding by one pixel on each side (as nn.ReflectionPad2d(1)).

    For channels-last tensors it is built from slices and concatenations, which stay channels-last and
    are several times faster there than the reflection-pad kernel; NCHW tensors use that kernel.
    """
    if not x.is_contiguous(memory_format=torch.channels_last) or x.is_contiguous():
        return functional.pad(x, (1, 1, 1, 1), mode="reflect")
    x = torch.cat([x[:, :, 1:2], x, x[:, :, -2:-1]], 2)
    return torch.cat([x[:, :, :, 1:2], x, x[:, :, :, -2:-1]], 3)


class ConvBlock(nn.Module):
    """3x3 convolution with reflection padding, then ELU (Monodepth2)."""

    def __init__(self, in_ch: int, out_ch: int, activate: bool = True):
        super().__init__()
        self.conv = nn.Conv2d(in_ch, out_ch, 3)
        self.activate = activate

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(reflection_pad1(x))
        return functional.elu(x, inplace=True) if self.activate else x


class DepthDecoder(nn.Module):
    """Five up-sampling stages (i = 4..0): ConvBlock, nearest x2, concat skip i-1, ConvBlock; disp at 0-3."""

    def __init__(self, encoder_channels: list[int], channels: tuple[int, ...] = (16, 32, 64, 128, 256)):
        super().__init__()
        self.up0 = nn.ModuleList()
        self.up1 = nn.ModuleList()
        for i in range(5):
            in0 = encoder_channels[-1] if i == 4 else channels[i + 1]
            self.up0.append(ConvBlock(in0, channels[i]))
            in1 = channels[i] + (encoder_channels[i - 1] if i > 0 else 0)
            self.up1.append(ConvBlock(in1, channels[i]))
        self.disp = nn.ModuleList(keep_float32(ConvBlock(channels[s], 1, activate=False)) for s in range(NUM_SCALES))

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        x = features[-1]
        disps: list[torch.Tensor] = [None] * NUM_SCALES  # type: ignore[list-item]
        for i in range(4, -1, -1):
            x = functional.interpolate(self.up0[i](x), scale_factor=2.0, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], 1)
            x = self.up1[i](x)
            if i < NUM_SCALES:
                with float32(x):  # bf16 rounds sigmoid(z > ~6) to exactly 1 with zero gradient: a stuck pixel
                    disps[i] = torch.sigmoid(self.disp[i](upcast(x)))
        return disps


class DepthNet(nn.Module):
    """Single image -> sigmoid disparities at 4 scales; `depth()` gives metric depth at full resolution."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        config = config or ModelConfig()
        self.min_depth, self.max_depth = float(config.min_depth), float(config.max_depth)
        self.encoder = ResNet(config.depth.encoder, config.depth.width, num_input_images=1)
        self.decoder = DepthDecoder(self.encoder.channels, tuple(config.depth.decoder_channels))

    def forward(self, image: torch.Tensor) -> list[torch.Tensor]:
        check_input_size(image, 32, "DepthNet", minimum=64)  # reflection padding needs 2 rows at 1/32
        x = (image - MONODEPTH_MEAN) / MONODEPTH_STD
        return self.decoder(self.encoder(x))

    def to_depth(self, disp: torch.Tensor) -> torch.Tensor:
        """Metric depth from one of this network's disparities (its min/max depth)."""
        return disp_to_depth(disp, self.min_depth, self.max_depth)

    def depth(self, image: torch.Tensor) -> torch.Tensor:
        """Metric depth (N, 1, H, W) at the input resolution, in metres."""
        return self.to_depth(self(image)[0])
