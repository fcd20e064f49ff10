"""PoseNet: Monodepth2's separate ResNet on two stacked frames and its 6-DoF pose decoder.

Frame order (as Monodepth2): the network always sees the two frames in temporal order,
`forward(earlier, later)`, and its output `T` maps points from the earlier camera frame to the later one
(`p_later = T p_earlier`). `target_to_source(target, source, source_is_later)` orders the inputs that way
and inverts when the source is the earlier frame, so it returns `T_t->s` (docs/architecture.md,
"Conventions": maps target camera coordinates to source camera coordinates) for either neighbour with one
output direction.

`pose.forward_init` starts the translation forward along the optical axis instead of at about zero
(Monodepth2). From scratch, Monodepth2's PoseNet settles within ~200 steps on a lateral shift that
explains the mean horizontal flow of an asymmetric street (the near side flows faster), and DepthNet then
locks onto the structure that shift implies (a far hole in the image centre): measured in
docs/training.md ("Why self-supervised depth got worse with training"). A camera that looks along its
motion (any forward-facing vehicle camera, KITTI's included) starts right with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional

from ..geometry.se3 import invert_transform, transform_from_parameters
from .backbones import ResNet
from .config import ModelConfig
from .depth import MONODEPTH_MEAN, MONODEPTH_STD, check_input_size, disp_to_depth
from .precision import float32, keep_float32, upcast


@dataclass
class PoseOutput:
    """Relative pose of the later frame w.r.t. the earlier one: axis-angle (N, 3), translation (N, 3) in
    metres (up to the learned scale), and `T` (N, 4, 4) = [R(axis_angle) | translation]."""

    axis_angle: torch.Tensor
    translation: torch.Tensor
    T: torch.Tensor


class PoseDecoder(nn.Module):
    """1x1 squeeze + ReLU, two 3x3 convs + ReLU, 1x1 to 6, mean over H and W; the axis-angle times
    `rotation_scale`, the translation times `translation_scale` (Monodepth2: 0.01 on both).

    The last 1x1 convolution and everything after it run in float32 even under bf16 autocast: the pose
    becomes a rotation matrix and is inverted, where bf16's 8-bit mantissa would cost about 0.4 % of the
    translation (more than a slow car's motion between frames)."""

    def __init__(self, in_ch: int, channels: int = 256, rotation_scale: float = 0.01, translation_scale: float = 0.01):
        super().__init__()
        self.squeeze = nn.Conv2d(in_ch, channels, 1)
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.out = keep_float32(nn.Conv2d(channels, 6, 1))
        self.register_buffer("scale", torch.tensor([rotation_scale] * 3 + [translation_scale] * 3), persistent=False)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        x = functional.relu(self.squeeze(feature))
        x = functional.relu(self.conv1(x))
        x = functional.relu(self.conv2(x))
        with float32(x):
            return self.scale * self.out(upcast(x)).mean((2, 3))


class PoseNet(nn.Module):
    """Two RGB frames in [0, 1] (N, 3, H, W) each, H and W multiples of 32 -> `PoseOutput`."""

    def __init__(self, config: ModelConfig | None = None):
        super().__init__()
        config = config or ModelConfig()
        self.encoder = ResNet(config.pose.encoder, config.pose.width, num_input_images=2)
        p = config.pose
        self.decoder = PoseDecoder(self.encoder.channels[-1], p.decoder_channels, p.rotation_scale, p.translation_scale)
        if p.forward_init:
            # start moving forward (z decreases for a static point: T's t_z < 0) by forward_init x the depth
            # DepthNet starts at (disparity 0.5), so the first warps are a plausible forward motion
            start_depth = float(disp_to_depth(torch.tensor(0.5), config.min_depth, config.max_depth))
            with torch.no_grad():
                self.decoder.out.bias[5] = -p.forward_init * start_depth / p.translation_scale

    def forward(self, earlier: torch.Tensor, later: torch.Tensor) -> PoseOutput:
        if earlier.shape != later.shape:
            raise ValueError(f"PoseNet frames differ in shape: {tuple(earlier.shape)} vs {tuple(later.shape)}")
        check_input_size(earlier, 32, "PoseNet")
        x = (torch.cat([earlier, later], 1) - MONODEPTH_MEAN) / MONODEPTH_STD
        out = self.decoder(self.encoder(x)[-1])
        axis_angle, translation = out[:, :3], out[:, 3:]
        with float32(out):
            return PoseOutput(axis_angle, translation, transform_from_parameters(axis_angle, translation))

    def target_to_source(self, target: torch.Tensor, source: torch.Tensor, source_is_later: bool) -> torch.Tensor:
        """T_t->s (N, 4, 4), mapping target camera coordinates to source camera coordinates."""
        if source_is_later:
            return self(target, source).T
        T = self(source, target).T
        with float32(T):
            return invert_transform(T)
