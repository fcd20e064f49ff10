"""The per-frame perception pipeline shared by the ROS node and `objdepth infer`.

One call per camera frame, `Perception.process(stamp_ns, image, K, frame_id)`:

1. the image is resized to the networks' input sizes (K rescaled with it): a frame larger than ObjectNet's
   input is shrunk to it once, and DepthNet's input from that (`objects_image`);
2. DepthNet gives metric depth for the frame, PoseNet the camera motion T_t->s from this frame (t) to the
   previous one (s), ObjectNet the 3D cuboids (one after the other, or side by side on shares of the CPU
   threads: `parallel_networks`, runtime.parallel);
3. cuboids are associated with the previous frame's (paper score, `selfsup.association`) and keep their
   track ids; each associated object's motion V = L_s^-1 T_t->s L_t (Eq. 1) gives its speed;
4. PoseNet's translation is made consistent with DepthNet's depth: view synthesis sees only depth times
   translation, and the trained pair agrees only where it was fitted (on the demo's held-out drives PoseNet's
   translation was 15 % short of its DepthNet's scale, docs/node.md "One scale"). This frame's factor is the
   one on PoseNet's translation with which DepthNet's depth of this frame best synthesises it from the
   previous frame (training's SSIM + L1 on the grey images, outside the cuboids' 2D boxes, automasked; a 1-D
   search, `translation_consistency`), folded into a log-space filter like the scale's
   (`consistent_translation`);
5. scale correction, one estimate per frame from `scale_source`, smoothed by a filter in log space (a running
   mean over the first frames, then exponential with weight `scale_filter`) on top of the networks' own
   metric scale:
   - ground (the default): the road band just ahead, less the detected objects' 2D boxes, lies
     `camera_height` below the camera, so DepthNet's depth there, back-projected, gives the factor
     (runtime.ground_scale). It measures the static scene the
     translation follows; the boxes measure the cars, whose depth DepthNet gets wrong by more than the
     scene's (docs/node.md "One scale: the road against the boxes");
   - depth: the cuboids' depth against DepthNet's on the pixels each box covers (median over objects of the
     median ratio; the objects tracked as static, or every box while none is, as on the first frame:
     `scale_objects`), the measurement of training's `scale_target: depth`;
   - motion: a static object's pose change L_s L_t^-1 equals the camera motion, so each associated object
     implies a camera translation t_i; the scale s that makes most objects agree with the (consistent)
     PoseNet translation (s * t_T ~ t_i, consensus over the objects) and the least-squares fit over those
     inliers give the estimate.
   Objects whose smoothed speed w.r.t. the ground (from V under the corrected motion) exceeds `static_speed`
   are moving;
6. the scale-corrected motion is accumulated into the odometry T_odom_camera (odom = first frame);
7. one scale for every output: after step 4 depth and translation are one pair up to one factor, so the
   factor that makes the depth agree with the road (or the boxes, or the translation with the static
   objects) corrects both. The published depth (and so any point cloud made from it) is DepthNet's times the
   filtered scale, the published translation PoseNet's times the consistency factor and the same scale, while
   the cuboids are ObjectNet's own metric boxes: depth, points, cuboids and odometry agree. With
   `scale_correction` off both factors are 1 (the estimates are kept, not updated, and
   apply again when it is turned back on).

Time going backwards (a bag loop, a restarted driver) resets the window, tracks and odometry; a gap longer
than `max_gap_s` resets the window and tracks (the motion across it is unknown) but keeps the odometry.
"""

from __future__ import annotations

import copy
import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.nn import functional

from ..config_io import dataclass_from_dict
from ..geometry.camera import backproject, in_view, project, sample, scale_intrinsics
from ..geometry.se3 import invert_transform, matrix_to_axis_angle, transform_from_parameters
from ..model.anchors import STRIDE
from ..model.checkpoint import load_checkpoint
from ..model.config import INFERENCE_PRECISION_CHOICES
from ..model.networks import Models
from ..model.objects import ObjectOutputs
from ..model.precision import inference, prepare_input, prepare_module, resolve_precision
from ..records import ObjectBox, Prediction
from ..selfsup.association import MIN_SCORE, associate
from ..selfsup.motion import (
    cuboids_in_view,
    depth_scale_factor,
    motion_magnitude,
    object_motion,
    render_cuboids,
    select_slots,
)
from .backends import BACKENDS, BackendChoice, OnnxEngine
from .ground_scale import ground_scale
from .parallel import PARALLEL_CHOICES, Lanes, plan_lanes, resolve_parallel

DEVICES = ("cpu", "cuda", "auto")
SCALE_OBJECTS = ("static", "all")  # whose boxes the depth scale comes from (PerceptionConfig.scale_objects)
SCALE_SOURCES = ("motion", "depth", "ground")  # where the scale correction comes from (PerceptionConfig.scale_source)


@dataclass
class PerceptionConfig:
    """Runtime settings (node parameters `perception.*`); network settings come from the checkpoint."""

    device: str = "cpu"  # cpu | cuda | auto (cuda when available)
    precision: str | None = "auto"  # auto | fp32 | bf16 | fp16 (GPU); None = the checkpoint's (auto: bf16 where native)
    channels_last: bool | None = None  # None = the checkpoint's
    objects: bool = True  # run ObjectNet (False: depth and ego-motion only)
    score_threshold: float | None = None  # ObjectNet score threshold; None = the checkpoint's
    nms_iou: float | None = None  # ObjectNet's 2D non-maximum suppression IoU; None = the checkpoint's
    window: int = 3  # frames kept (the newest two give the ego-motion; the adapter trains on the window)
    max_gap_s: float = 1.0  # a longer gap between frames resets the window and tracks
    min_association_score: float = MIN_SCORE  # paper score below which an object starts a new track
    static_speed: float = 1.5  # m/s: an object moving slower than this w.r.t. the ground is static
    scale_correction: bool = True  # correct the depth and PoseNet's translation scale by scale_source's factor
    scale_source: str = "ground"  # ground: the road just ahead at camera_height below the camera, less the detected
    # objects' 2D boxes (runtime.ground_scale; on 8 validation drives depth 1.003 and odometry 1.008 of metric
    # against 1.066 / 1.076 with depth, docs/node.md "One scale"); depth: the boxes' depth on their pixels;
    # motion: static objects' pose changes
    camera_height: float = 1.65  # m above the road (the camera mount's height; KITTI's 1.65 m), for ground
    min_object_pixels: int = 20  # scale_source depth: an object's box must meet at least this many depth pixels
    # scale_source depth: whose boxes give the scale. static: objects tracked slower than static_speed (else every
    # box, as at start-up, when a scale far off makes every object look moving); all: every box
    scale_objects: str = "static"
    # scale_source depth: only boxes the image border does not cut give the scale (ObjectNet places cut boxes too
    # far, but DepthNet puts them farther still: on 8 validation drives depth scale 1.080 with it against 1.066
    # without, docs/node.md "One scale"); false: every box of scale_objects
    scale_in_view: bool = False
    scale_filter: float = 0.3  # weight of one frame's scale estimate in the log-space filter (0..1]
    max_scale_step: float = 2.0  # a frame's scale estimate must be within [s / this, s * this] of the filter
    min_translation: float = 0.05  # m: below this camera translation a frame carries no scale information
    # fit PoseNet's translation to DepthNet's depth of this frame and the previous one before the scale applies,
    # so that the one scale makes depth and odometry metric together (step 4 of the module docstring)
    consistent_translation: bool = True
    # the two fits of a frame run on at most this many pixels (k the smallest integer that fits; 0 = every
    # pixel): the translation's photometric search on k x k block means, the scale from the boxes' depth on
    # every k-th pixel of every k-th row. The paper's 640x192 depth fits at 320x96, 4x cheaper (the search
    # 127 -> 35 ms on 2 AVX2 cores; docs/node.md "A lighter ObjectNet")
    fit_pixels: int = 32768
    speed_filter: float = 0.5  # weight of one frame's speed in a track's smoothed speed (0..1]
    input_size: tuple[int, int] | None = None  # (w, h) DepthNet/PoseNet input; None = the checkpoint's
    backend: str = "torch"  # torch | onnxruntime | openvino | auto (runtime.backends)
    onnx_dir: str | None = None  # `objdepth export` output for the ONNX backends; None = export into the cache
    int8: bool = False  # ONNX backends: DepthNet and PoseNet from the export's accepted int8 files (runtime.int8)
    parallel_networks: str = "auto"  # auto | on | off: networks side by side on shares of the cores (runtime.parallel)

    def validate(self) -> PerceptionConfig:
        if self.device not in DEVICES:
            raise ValueError(f"perception.device must be one of {DEVICES}, got {self.device!r}")
        if self.precision not in (None, *INFERENCE_PRECISION_CHOICES):
            raise ValueError(f"perception.precision must be one of {INFERENCE_PRECISION_CHOICES}, "
                             f"got {self.precision!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"perception.backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.parallel_networks not in PARALLEL_CHOICES:
            raise ValueError(f"perception.parallel_networks must be one of {PARALLEL_CHOICES}, "
                             f"got {self.parallel_networks!r}")
        if self.int8 and self.backend == "torch":
            raise ValueError("perception.int8 runs on the ONNX backends only: set backend onnxruntime, openvino or "
                             "auto, or int8 false")
        if self.window < 2:
            raise ValueError(f"perception.window must be >= 2 frames, got {self.window}")
        for name in ("scale_filter", "speed_filter"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"perception.{name} must be in (0, 1], got {getattr(self, name)}")
        if self.input_size is not None:
            w, h = (int(v) for v in self.input_size)
            if w <= 0 or h <= 0 or w % 32 or h % 32:
                raise ValueError(f"perception.input_size must be positive multiples of 32, got {self.input_size}")
            self.input_size = (w, h)
        if self.scale_objects not in SCALE_OBJECTS:
            raise ValueError(f"perception.scale_objects must be one of {SCALE_OBJECTS}, got {self.scale_objects!r}")
        if self.scale_source not in SCALE_SOURCES:
            raise ValueError(f"perception.scale_source must be one of {SCALE_SOURCES}, got {self.scale_source!r}")
        if self.min_object_pixels < 1:
            raise ValueError(f"perception.min_object_pixels must be >= 1, got {self.min_object_pixels}")
        if self.max_scale_step <= 1:
            raise ValueError(f"perception.max_scale_step must be > 1, got {self.max_scale_step}")
        if self.fit_pixels and self.fit_pixels < MIN_CONSISTENCY_PIXELS:
            raise ValueError(f"perception.fit_pixels must be 0 (full resolution) or >= "
                             f"{MIN_CONSISTENCY_PIXELS}, got {self.fit_pixels}")
        for name in ("max_gap_s", "static_speed", "min_translation", "camera_height"):
            if getattr(self, name) <= 0:
                raise ValueError(f"perception.{name} must be positive, got {getattr(self, name)}")
        return self

    @classmethod
    def from_dict(cls, data: dict[str, Any] | None) -> PerceptionConfig:
        """From a mapping of the fields above; unknown keys are errors that list the known ones."""
        return dataclass_from_dict(cls, data, where="perception").validate()


@dataclass
class WindowFrame:
    """One frame of the sliding window, as the networks saw it."""

    stamp_ns: int
    image: torch.Tensor  # (1, 3, h, w) float [0, 1] at the depth/pose input size, on the device
    K: np.ndarray  # (3, 3) intrinsics of `image`
    objects: list[ObjectBox]  # box2d in pixels of the image as received (`size`)
    depth: np.ndarray  # (h, w) float32 metres, as DepthNet gave it (before the scale correction)
    size: tuple[int, int]  # (width, height) of the image as received


@dataclass
class PerceptionResult:
    """Everything one frame produced: the Prediction plus what the node shows beside it."""

    prediction: Prediction
    speeds: dict[int, float] = field(default_factory=dict)  # track id -> smoothed speed, m/s
    T_t_to_s: np.ndarray | None = None  # scale-corrected motion to the previous frame (None: first frame)
    dt: float = 0.0  # seconds since the previous frame
    scale: float = 1.0  # the scale correction applied to this frame's depth and PoseNet's translation
    translation_factor: float = 1.0  # PoseNet's translation x this = the one consistent with DepthNet's depth
    reset: str | None = None  # why the window was reset before this frame, if it was
    timings: dict[str, float] = field(default_factory=dict)  # stage -> milliseconds (networks in lanes overlap)

    @property
    def twist(self) -> np.ndarray | None:
        """(vx, vy, vz, wx, wy, wz) of the camera in its own frame, from the last motion (None: first frame)."""
        if self.T_t_to_s is None or self.dt <= 0:
            return None
        return np.concatenate([self.T_t_to_s[:3, 3], np.asarray(matrix_to_axis_angle(self.T_t_to_s[:3, :3]))]) / self.dt


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("perception.device is 'cuda' but torch sees no CUDA device; use 'cpu' or 'auto'")
    return torch.device(name)


def image_to_tensor(image: np.ndarray, size: tuple[int, int], device: torch.device) -> torch.Tensor:
    """(1, 3, h, w) float [0, 1] RGB tensor of `image` (H, W, 3) uint8 resized to `size` = (w, h)."""
    if (image.shape[1], image.shape[0]) != tuple(size):
        image = cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA)
    t = torch.from_numpy(np.ascontiguousarray(image)).to(device)
    return t.permute(2, 0, 1).unsqueeze(0).float().div_(255.0)


def shrink(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """`image` (H, W, ...) area-resized to `size` = (w, h), which it covers.

    While both sides are even and half the image still covers `size`, it is first averaged over 2x2 blocks
    (OpenCV's vectorised integer area path), then area-resized the rest of the way. OpenCV's general area
    resize runs on one thread: 1920x1080 -> 640x192 took 6.3 ms on a 2-core AVX2 CPU, halving first 3.2 ms
    (1280x720: 3.2 -> 1.4 ms; docs/node.md "Real image sizes"). The result is a box filter of a box filter, a
    little softer than the direct area resize at sharp edges (mean 0.5 grey levels apart on a KITTI frame).
    """
    width, height = image.shape[1], image.shape[0]
    while width % 2 == 0 and height % 2 == 0 and width // 2 >= size[0] and height // 2 >= size[1]:
        width, height = width // 2, height // 2
        image = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    if (width, height) == tuple(size):
        return image
    return cv2.resize(image, tuple(size), interpolation=cv2.INTER_AREA)


def _covers(image: np.ndarray, size: tuple[int, int]) -> bool:
    """True when `image` (H, W, 3) is at least `size` = (w, h) in both directions (resizing to it shrinks)."""
    return image.shape[1] >= size[0] and image.shape[0] >= size[1]


def check_input(image: Any, K: Any) -> tuple[np.ndarray, np.ndarray]:
    """The image as (H, W, 3) uint8 and K as (3, 3) float64, or ValueError saying what is wrong."""
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got shape {image.shape} dtype {image.dtype}")
    if image.shape[0] < 8 or image.shape[1] < 8:
        raise ValueError(f"image of {image.shape[1]}x{image.shape[0]} pixels is too small")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite 3x3 intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    return image, K


MIN_CONSISTENCY_PIXELS = 200  # pixels that must land in the previous frame for a translation fit to count
# translation over median depth below which a frame carries no information on the translation's factor (0.05 m
# at a median depth of 10 m: perception.min_translation's bound for a metric pair, for one of any scale)
MIN_RELATIVE_TRANSLATION = 0.005
COARSE, FINE = 11, 7  # candidates of the translation fit's two log grids (the fine one spans two coarse steps)


def _photometric_against(target: torch.Tensor, ssim_weight: float = 0.85) -> Any:
    """pe(x) = ssim_weight * SSIM dissimilarity + (1 - ssim_weight) * L1 of images x (C, 1, H, W) against one
    grey `target` (1, 1, H, W): training's photometric error (selfsup.losses.photometric_error) on one channel,
    with the target's padded moments computed once, so that a candidate costs three 3x3 means, not five."""
    from ..selfsup.losses import box_mean3

    c1, c2 = 0.01**2, 0.03**2
    y = functional.pad(target, (1, 1, 1, 1), mode="reflect")
    mu_y = box_mean3(y)
    sigma_y = box_mean3(y * y) - mu_y**2

    def pe(x: torch.Tensor) -> torch.Tensor:
        xp = functional.pad(x, (1, 1, 1, 1), mode="reflect")
        mu_x = box_mean3(xp)
        sigma_x = box_mean3(xp * xp) - mu_x**2
        sigma_xy = box_mean3(xp * y) - mu_x * mu_y
        ssim = ((2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sigma_x + sigma_y + c2))
        return (ssim_weight * torch.clamp((1 - ssim) / 2, 0, 1) + (1 - ssim_weight) * (x - target).abs())[:, 0]

    return pe


def fit_factor(pixels: int, max_pixels: int) -> int:
    """The smallest integer k with pixels / k^2 <= max_pixels (1 when max_pixels is 0: every pixel)."""
    return math.ceil(math.sqrt(pixels / max_pixels)) if max_pixels and pixels > max_pixels else 1


def translation_consistency(image_t: torch.Tensor, image_s: torch.Tensor, depth_t: np.ndarray, K: np.ndarray,
                            T: np.ndarray, mask: np.ndarray, around: float = 1.0,
                            max_step: float = 2.0, max_pixels: int = 0) -> float | None:
    """The factor f on T's translation with which DepthNet's depth of the target frame best synthesises it
    from the source frame: training's photometric error (SSIM + L1, on the grey images) over `mask`,
    minimised over f.

    View synthesis sees only depth times translation, and the trained pair is consistent only on the frames it
    was fitted to: on other drives PoseNet's translation can be off against its own DepthNet (docs/node.md,
    "One scale"). f is searched in [around / max_step, around * max_step] (a log grid, then a finer one around
    the best, then a parabola through the three best), over the `mask` pixels that land in the source image for
    every candidate and whose error at the coarse optimum beats the unwarped source's (Monodepth2's automask:
    sky, and whatever moves with the camera). image_t, image_s (1, 3, H, W) in [0, 1]; depth_t (H, W); K (3, 3)
    of that size; T (4, 4) = T_t->s. With `max_pixels` > 0 the search runs on k x k block means (k the smallest
    integer giving at most that many pixels; a block counts in `mask` only when all of it does). None when fewer
    than MIN_CONSISTENCY_PIXELS pixels take part.
    """
    _, _, h, w = image_t.shape
    target = image_t.float().cpu().mean(1, keepdim=True)
    source = image_s.float().cpu().mean(1, keepdim=True)
    keep = torch.from_numpy(np.ascontiguousarray(mask, dtype=bool))
    d_t = torch.from_numpy(np.ascontiguousarray(depth_t, dtype=np.float32))[None, None]
    k = fit_factor(h * w, max_pixels)
    if k > 1:
        h, w = h // k, w // k
        target, source, d_t = (functional.avg_pool2d(v[..., :h * k, :w * k], k) for v in (target, source, d_t))
        keep = functional.avg_pool2d(keep[None, None, :h * k, :w * k].float(), k)[0, 0] == 1.0
        K = scale_intrinsics(K, 1.0 / k, 1.0 / k)
    if int(keep.sum()) < MIN_CONSISTENCY_PIXELS:
        return None
    rotated = torch.from_numpy(T[:3, :3]).float() @ backproject(d_t, torch.from_numpy(np.linalg.inv(K)).float())[0]
    t = torch.from_numpy(T[:3, 3]).float()
    Kt = torch.from_numpy(K).float()[None]
    pe = _photometric_against(target)
    identity = pe(source)[0]

    def errors(factors: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        f = torch.from_numpy(factors).float()
        uv, z = project(rotated[None] + f[:, None, None] * t[None, :, None], Kt.expand(len(f), 3, 3))
        return pe(sample(source.expand(len(f), 1, h, w), uv)), in_view(uv, z, h, w).reshape(len(f), h, w).all(0)

    def search(factors: np.ndarray, use: torch.Tensor) -> tuple[np.ndarray, torch.Tensor, torch.Tensor]:
        err, valid = errors(factors)
        use = use & valid
        if int(use.sum()) < MIN_CONSISTENCY_PIXELS:
            return np.full(len(factors), np.inf), err, use
        return err[:, use].mean(1).double().numpy(), err, use

    coarse = around * np.exp(np.linspace(-math.log(max_step), math.log(max_step), COARSE))
    cost, err, use = search(coarse, keep)
    if not np.isfinite(cost).any():
        return None
    k = int(np.argmin(cost))
    use = use & (err[k] < identity)  # automask at the coarse optimum
    step = 2 * math.log(max_step) / (COARSE - 1)  # one coarse step either side, in FINE candidates
    fine = coarse[k] * np.exp(np.linspace(-step, step, FINE))
    cost, _, _ = search(fine, use)
    if not np.isfinite(cost).any():
        return None
    i = int(np.clip(np.argmin(cost), 1, FINE - 2))
    x, y = np.log(fine[i - 1:i + 2]), cost[i - 1:i + 2]
    curvature = y[0] - 2 * y[1] + y[2]
    offset = float(np.clip(0.5 * (y[0] - y[2]) / curvature, -1.0, 1.0)) if curvature > 0 else 0.0
    return float(math.exp(x[1] + offset * (x[1] - x[0])))


class Perception:
    """The pipeline (module docstring). Not thread-safe: one caller at a time (the node's worker).

    It owns `models`: they are moved to the device and converted in place for inference (memory format,
    bf16 weights), so give it its own copy (`from_checkpoint` does) and never train those modules.
    """

    def __init__(self, models: Models, config: PerceptionConfig | None = None, *,
                 checkpoint: str | Path | None = None, log: Any = None) -> None:
        self.config = (config or PerceptionConfig()).validate()
        self.device = resolve_device(self.config.device)
        mc = models.config
        self.precision_choice = resolve_precision(self.config.precision or mc.precision, self.device)
        self.precision = self.precision_choice.precision
        self.channels_last = mc.channels_last if self.config.channels_last is None else self.config.channels_last
        self.input_size = tuple(self.config.input_size or mc.input_size)
        self.objects_input_size = tuple(mc.objects_input_size)
        if self.config.objects and not bool(models.objects.anchors.fitted):
            raise ValueError(
                "this checkpoint's ObjectNet has no fitted anchors (it was never trained on labels): "
                "train ObjectNet first, or set perception.objects false to run depth and ego-motion only"
            )
        self.models = models.to(self.device).eval()
        bf16 = self.precision == "bf16"  # weights stored in bf16 too: autocast need not cast them every call
        # what the ONNX backends export: the fp32 weights (bf16-stored ones would round them)
        self.export_models = copy.deepcopy(self.models).cpu() if bf16 and self.config.backend != "torch" \
            else self.models
        for net in (self.models.depth, self.models.pose, self.models.objects):
            prepare_module(net, self.channels_last, bf16_weights=bf16)
        self.window: deque[WindowFrame] = deque(maxlen=self.config.window)
        self.counters = {"frames": 0, "resets_time": 0, "resets_gap": 0, "size_changes": 0, "scale_updates": 0,
                         "translation_updates": 0, "objects_invalid": 0}
        self.scale = 1.0
        self.translation_factor = 1.0  # filtered consistency factor of PoseNet's translation (module docstring)
        self._next_track = 1
        self._speeds: dict[int, float] = {}
        self._T_odom = np.eye(4)
        self._last_stamp: int | None = None
        self._last_size: tuple[int, int] | None = None
        self.checkpoint = checkpoint
        self.engine: OnnxEngine | None = None  # the exported networks, for a backend other than torch
        self.last_swap_s: float | None = None  # how long the last weight swap (re-export in the background) took
        self._swaps: list[Any] = []  # futures of background re-exports, oldest first
        self._swapper: Any = None  # their one worker thread
        self.swaps = 0  # re-exported engines put in
        self.threads = torch.get_num_threads()  # intra-op threads of the networks, all lanes together
        self.parallel, self.parallel_reason = resolve_parallel(self.config.parallel_networks, self.device,
                                                               self.threads)
        self.lane_plan = plan_lanes(self.threads, self.config.objects) if self.parallel is not False else None
        self._lanes = Lanes(self.lane_plan) if self.lane_plan is not None else None
        self.backend_choice = BackendChoice("torch", "as configured")
        if self.config.backend != "torch" or self.parallel is None:
            from .backend_select import select_backend

            measure = self.parallel is None
            self.backend_choice, self.engine, self.parallel = select_backend(self, log)
            if measure:
                fast = "faster" if self.parallel else "slower"
                self.parallel_reason = f"auto: {fast} side by side at start-up, timings on the backend line"
        if not self.parallel and self._lanes is not None:
            self._lanes.close()
            self._lanes, self.lane_plan = None, None

    @classmethod
    def from_checkpoint(cls, path: str | Path, config: PerceptionConfig | None = None, log: Any = None) -> Perception:
        """Load `path`; `log(text)` hears the steps of the backend choice (export, measurements)."""
        config = (config or PerceptionConfig()).validate()
        models, _ = load_checkpoint(path, device=resolve_device(config.device))
        return cls(models, config, checkpoint=path, log=log)

    # ------------------------------------------------------------------------------------------ state

    def reset(self, odometry: bool = True) -> None:
        """Forget the window and the tracks (and, with `odometry`, restart odometry at the identity).

        The scale estimate is kept: it is a property of the networks (their joint depth/translation
        scale), not of the scene, so a bag loop or a gap does not make it wrong.
        """
        self.window.clear()
        self._speeds.clear()
        if odometry:
            self._T_odom = np.eye(4)

    def load_weights(self, state: dict[str, dict[str, torch.Tensor]]) -> None:
        """Swap in new network weights ({'depth': ..., 'pose': ..., 'objects': ...}) between two frames."""
        for name, sd in state.items():
            getattr(self.models, name).load_state_dict(sd)
            if self.export_models is not self.models:
                getattr(self.export_models, name).load_state_dict(sd)
        if self.engine is not None:  # the exported networks follow, re-exported in the background
            from .backend_select import start_reexport

            self._swaps.append(start_reexport(self))

    def _take_swaps(self, wait: bool = False) -> None:
        """Put in the newest re-exported engine that is ready (all of them with `wait`); errors are raised."""
        while self._swaps and (wait or self._swaps[0].done()):
            self.engine, self.last_swap_s = self._swaps.pop(0).result()
            self.swaps += 1

    def finish_swaps(self) -> None:
        """Wait for the background re-exports in flight and use the last (tests, shutdown)."""
        self._take_swaps(wait=True)

    def warm_up(self) -> float:
        """Run every network once on a grey frame (no state change), so that the first camera frames do not
        pay for the kernels' one-time set-up (seconds on a CPU). Returns the seconds it took."""
        t0 = time.perf_counter()
        w, h = self.input_size
        x = torch.full((1, 3, h, w), 0.5, device=self.device)
        ow, oh = self.objects_input_size
        K = np.array([[float(ow), 0.0, ow / 2], [0.0, float(ow), oh / 2], [0.0, 0.0, 1.0]])
        self.networks(x, x, np.full((oh, ow, 3), 128, np.uint8), K, {})
        self.counters["objects_invalid"] = 0
        return time.perf_counter() - t0

    # ---------------------------------------------------------------------------------------- networks

    def networks(self, x: torch.Tensor, previous: torch.Tensor | None, image: np.ndarray, K: np.ndarray,
                 timings: dict[str, float], image_size: tuple[int, int] | None = None,
                 ) -> tuple[np.ndarray, np.ndarray | None, list[ObjectBox]]:
        """One frame's network outputs: depth of `x`, T_t->s to `previous` (None without one), and the cuboids
        of `image` when objects are on; one after the other, or side by side in the lanes (parallel_networks).
        `image` is the camera image or its resize for ObjectNet (`objects_image`); K and `image_size` (width,
        height; default `image`'s) are the camera image's, so that boxes come out in its pixels. `timings`
        gets each network's milliseconds."""
        image_size = image_size or (image.shape[1], image.shape[0])
        jobs: dict[str, Any] = {"depth": lambda: self._depth(x)}
        if previous is not None:
            jobs["pose"] = lambda: self._pose(previous, x)
        if self.config.objects:
            jobs["objects"] = lambda: self._objects(image, K, image_size)
        timings.update(depth=0.0, pose=0.0, objects=0.0)
        if self.parallel and self._lanes is not None:
            out = self._lanes.run(jobs, timings)
        else:
            out = {}
            for name, job in jobs.items():
                t0 = time.perf_counter()
                out[name] = job()
                timings[name] = (time.perf_counter() - t0) * 1e3
        return out["depth"], out.get("pose"), out.get("objects", [])

    def _depth(self, x: torch.Tensor) -> np.ndarray:
        if self.engine is not None:
            disp = torch.from_numpy(self.engine.depth_disp(x.cpu().numpy()))
            return self.models.depth.to_depth(disp)[0, 0].numpy()
        with inference(self.precision, self.device):
            depth = self.models.depth.depth(prepare_input(x, self.channels_last))
        return depth[0, 0].float().cpu().numpy()

    def _pose(self, previous: torch.Tensor, current: torch.Tensor) -> np.ndarray:
        """T_t->s from the current (target) frame to the previous (source) frame."""
        if self.engine is not None:  # PoseNet(earlier=previous, later=current), inverted (PoseNet.target_to_source)
            out = torch.from_numpy(self.engine.pose(previous.cpu().numpy(), current.cpu().numpy()))
            return invert_transform(transform_from_parameters(out[:, :3], out[:, 3:]))[0].double().numpy()
        with inference(self.precision, self.device):
            T = self.models.pose.target_to_source(
                prepare_input(current, self.channels_last), prepare_input(previous, self.channels_last),
                source_is_later=False,
            )
        return T[0].double().cpu().numpy()

    def _objects(self, image: np.ndarray, K: np.ndarray, image_size: tuple[int, int]) -> list[ObjectBox]:
        """Cuboids in the camera frame; box2d in pixels of the camera image (`image_size`, intrinsics K), of
        which `image` is the camera image itself or its resize for ObjectNet."""
        x = image_to_tensor(image, self.objects_input_size, self.device)
        if self.engine is not None:
            cls, box2d, box3d = (torch.from_numpy(a) for a in self.engine.objects(x.cpu().numpy()))
            ow, oh = self.objects_input_size
            out = ObjectOutputs(cls, box2d, box3d, (oh // STRIDE, ow // STRIDE), (ow, oh))
        else:
            with inference(self.precision, self.device):
                out = self.models.objects(prepare_input(x, self.channels_last))
        objects = self.models.objects.decode(out, K, image_size, score_thresh=self.config.score_threshold,
                                             nms_iou=self.config.nms_iou)[0].objects
        return self._valid_objects(objects)

    def objects_image(self, image: np.ndarray) -> np.ndarray:
        """The camera image resized once to ObjectNet's input when it is at least that large (objects on), else
        the image itself. The depth input is resized from it when it covers that too, so a large frame is
        shrunk once, not once per network (docs/node.md "Real image sizes" has the cost)."""
        size = tuple(self.objects_input_size)
        if not self.config.objects or not _covers(image, size) or (image.shape[1], image.shape[0]) == size:
            return image
        return shrink(image, size)

    def _valid_objects(self, objects: list[ObjectBox]) -> list[ObjectBox]:
        """Drop (and count) cuboids with non-finite or non-positive geometry: they would poison tracking."""
        kept = [
            o for o in objects
            if np.isfinite(o.center).all() and np.isfinite(o.size).all() and (np.asarray(o.size) > 0).all()
            and np.isfinite(o.box2d).all() and math.isfinite(o.rotation_y)
        ]
        self.counters["objects_invalid"] += len(objects) - len(kept)
        return kept

    # ------------------------------------------------------------------------------------------- frame

    def process(self, stamp_ns: int, image: np.ndarray, K: np.ndarray, frame_id: str) -> PerceptionResult:
        """Run the pipeline on one frame (RGB uint8 (H, W, 3), K of that image); see the module docstring."""
        t0 = time.perf_counter()
        if self._swaps:
            self._take_swaps()
        image, K = check_input(image, K)
        stamp_ns = int(stamp_ns)
        reset = self._check_time(stamp_ns)
        size = (image.shape[1], image.shape[0])
        if self._last_size is not None and size != self._last_size:
            self.counters["size_changes"] += 1
        self._last_size = size
        self.counters["frames"] += 1
        timings: dict[str, float] = {}

        def lap(name: str, start: float) -> float:
            now = time.perf_counter()
            timings[name] = (now - start) * 1e3
            return now

        objects_image = self.objects_image(image)
        x = image_to_tensor(objects_image if _covers(objects_image, self.input_size) else image, self.input_size,
                            self.device)
        K_net = scale_intrinsics(K, self.input_size[0] / size[0], self.input_size[1] / size[1])
        t = lap("prepare", t0)
        previous = self.window[-1] if self.window else None
        depth, T_raw, objects = self.networks(x, previous.image if previous is not None else None, objects_image, K,
                                              timings, size)
        t = time.perf_counter()
        net_depth = depth
        if previous is not None:
            matches = associate(objects, previous.objects, self.config.min_association_score)
        else:
            matches = np.full(len(objects), -1)
        if self.config.scale_source == "depth":
            self._scale_from_depth(depth, K_net, objects, self._scale_objects(objects, previous, matches))
        elif self.config.scale_source == "ground" and self.config.scale_correction:
            h, w = depth.shape  # the detected objects' 2D boxes, in the depth map's pixels, are not road
            boxes = np.array([o.box2d for o in objects], dtype=np.float64).reshape(-1, 4)
            boxes *= [w / size[0], h / size[1], w / size[0], h / size[1]]
            s_ground = ground_scale(depth, self._depth_intrinsics(depth, K_net), self.config.camera_height,
                                    exclude=boxes)
            if s_ground is not None:
                self._update_scale(s_ground)

        dt = (stamp_ns - previous.stamp_ns) / 1e9 if previous is not None else 0.0
        T = None
        if previous is not None:
            pairs = [(objects[i], previous.objects[j]) for i, j in enumerate(matches) if j >= 0]
            T = self._correct_scale(self._consistent_translation(T_raw, x, depth, previous, objects, K_net, size),
                                    pairs, dt)
            self._label_motion(T, pairs, dt)
            self._T_odom = self._T_odom @ T
            U, _, Vt = np.linalg.svd(self._T_odom[:3, :3])  # keep a proper rotation over long drives
            self._T_odom[:3, :3] = U @ Vt
        for i, obj in enumerate(objects):
            if matches[i] < 0:
                obj.track_id = self._next_track
                self._next_track += 1
        live = {o.track_id for o in objects}
        self._speeds = {k: v for k, v in self._speeds.items() if k in live}
        scale = self.applied_scale
        if scale != 1.0:  # one scale for depth, points, cuboids and odometry (module docstring, step 7)
            depth = depth * np.float32(scale)
        lap("tracking", t)

        self.window.append(WindowFrame(stamp_ns, x, K_net, objects, net_depth, size))
        self._last_stamp = stamp_ns
        prediction = Prediction(stamp_ns, str(frame_id), depth, K_net, objects, self._T_odom.copy())
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return PerceptionResult(prediction, dict(self._speeds), T, dt, scale, self.applied_translation_factor,
                                reset, timings)

    @property
    def applied_scale(self) -> float:
        """The factor on depth and translation: the filtered estimate, or 1 with scale correction off."""
        return self.scale if self.config.scale_correction else 1.0

    @property
    def applied_translation_factor(self) -> float:
        """The factor that makes PoseNet's translation agree with DepthNet's depth (1 with either switch off)."""
        return self.translation_factor if self.config.scale_correction and self.config.consistent_translation \
            else 1.0

    def _check_time(self, stamp_ns: int) -> str | None:
        if self._last_stamp is None:
            return None
        if stamp_ns <= self._last_stamp:
            self.counters["resets_time"] += 1
            self.reset(odometry=True)
            return f"time went backwards ({(self._last_stamp - stamp_ns) / 1e9:.3f} s): window and odometry reset"
        gap = (stamp_ns - self._last_stamp) / 1e9
        if gap > self.config.max_gap_s:
            self.counters["resets_gap"] += 1
            self.reset(odometry=False)
            return f"{gap:.3f} s since the previous frame (> max_gap_s {self.config.max_gap_s:g}): window reset"
        return None

    # ----------------------------------------------------------------------------------- scale, motion

    def _correct_scale(self, T_raw: np.ndarray, pairs: list[tuple[ObjectBox, ObjectBox]], dt: float) -> np.ndarray:
        """PoseNet's motion with its translation scaled by the filtered scale (module docstring, step 5)."""
        cfg = self.config
        t_T = T_raw[:3, 3]
        norm2 = float(t_T @ t_T)
        if cfg.scale_source == "motion" and cfg.scale_correction and pairs and norm2 >= cfg.min_translation**2:
            # camera translation implied by each object, if it were static: tran(L_s L_t^-1)
            implied = np.stack([(s.pose() @ np.linalg.inv(t.pose()))[:3, 3] for t, s in pairs])
            candidates = implied @ t_T / norm2
            tol = cfg.static_speed * dt
            lo, hi = self.scale / cfg.max_scale_step, self.scale * cfg.max_scale_step
            best = None
            for s in candidates:
                if not lo <= s <= hi:
                    continue
                inliers = np.linalg.norm(implied - s * t_T, axis=1) <= tol
                if not inliers.any():  # not even its own object agrees (it moves across the camera's path)
                    continue
                key = (int(inliers.sum()), -abs(math.log(s / self.scale)))
                if best is None or key > best[0]:
                    best = (key, inliers)
            if best is not None:
                inl = best[1]
                self._update_scale((implied[inl] @ t_T).mean() / norm2)
        T = T_raw.copy()
        T[:3, 3] *= self.applied_scale
        return T

    def _consistent_translation(self, T_raw: np.ndarray, x: torch.Tensor, depth: np.ndarray, previous: WindowFrame,
                                objects: list[ObjectBox], K_net: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """PoseNet's motion with its translation times the filtered consistency factor (module docstring, step 4).

        This frame's factor is `translation_consistency` of DepthNet's depth of this frame and the previous one,
        on the nearer half of the pixels outside every cuboid's 2D box (moving cars follow their own motion;
        far pixels barely change depth with the translation). It enters a log-space filter like the scale's."""
        cfg = self.config
        if cfg.scale_correction and cfg.consistent_translation:
            # standing still carries no information; measured against the depth, so a scale-free pair counts too
            moved = float(np.linalg.norm(T_raw[:3, 3])) * self.translation_factor / max(float(np.median(depth)), 1e-9)
            if moved >= MIN_RELATIVE_TRANSLATION:
                h, w = depth.shape
                mask = np.ones((h, w), bool)
                sx, sy = w / size[0], h / size[1]
                for o in objects:
                    x0, y0, x1, y1 = o.box2d
                    mask[max(0, int(y0 * sy)):max(0, int(math.ceil(y1 * sy))),
                         max(0, int(x0 * sx)):max(0, int(math.ceil(x1 * sx)))] = False
                f = translation_consistency(x, previous.image, depth, self._depth_intrinsics(depth, K_net), T_raw,
                                            mask, self.translation_factor, cfg.max_scale_step, cfg.fit_pixels)
                if f is not None:
                    self.translation_factor = self._fold(self.translation_factor, f,
                                                         self.counters["translation_updates"])
                    self.counters["translation_updates"] += 1
        T = T_raw.copy()
        T[:3, 3] *= self.applied_translation_factor
        return T

    def _scale_objects(self, objects: list[ObjectBox], previous: WindowFrame | None,
                       matches: np.ndarray) -> np.ndarray:
        """Which boxes the depth scale comes from (`scale_objects`), a bool per object. static: those associated
        with a track whose smoothed speed so far is at most `static_speed`, when there is one; else every box.
        A moving car's depth is the part of DepthNet's least like the static scene's (co-moving cars are
        predicted too far, docs/node.md "One scale"), and the translation follows the static scene."""
        every = np.ones(len(objects), bool)
        if self.config.scale_objects == "all" or previous is None:
            return every
        static = np.array([j >= 0 and self._speeds.get(previous.objects[j].track_id, math.inf)
                           <= self.config.static_speed for j in matches], bool)
        return static if static.any() else every

    def _scale_from_depth(self, depth: np.ndarray, K_net: np.ndarray, objects: list[ObjectBox],
                          use: np.ndarray) -> None:
        """This frame's scale from the cuboids' depth against DepthNet's on the pixels each box covers (the
        nearest box where two overlap): the median over the objects in `use` of their median ratio, as training's
        `scale_target: depth` measures it. Every box is drawn, so that one left out still hides what it covers.
        On a depth map over `fit_pixels`, on every k-th pixel of every k-th row (`min_object_pixels` / k^2 each)."""
        cfg = self.config
        if not cfg.scale_correction or not use.any():
            return
        K_d = self._depth_intrinsics(depth, K_net)
        step = fit_factor(depth.size, cfg.fit_pixels)
        min_pixels = cfg.min_object_pixels
        if step > 1:  # pixel (u, v) is the full map's (step u, step v): K scales exactly by 1 / step
            depth, K_d = depth[::step, ::step], scale_intrinsics(K_d, 1.0 / step, 1.0 / step)
            min_pixels = math.ceil(min_pixels / step**2)
        h, w = depth.shape
        L = torch.from_numpy(np.stack([o.pose() for o in objects]))
        size = torch.from_numpy(np.stack([np.asarray(o.size, dtype=np.float64) for o in objects]))
        if cfg.scale_in_view:
            use = use & cuboids_in_view(L, size, torch.from_numpy(K_d), h, w).numpy()
            if not use.any():
                return
        box_depth, slot = render_cuboids(L, size, torch.from_numpy(K_d), h, w)
        slot = select_slots(slot[None], torch.from_numpy(use)[None])[0]
        k, n = depth_scale_factor(torch.from_numpy(depth.astype(np.float64))[None, None], box_depth[None, None],
                                  slot[None], len(objects), min_pixels)
        if n:
            self._update_scale(float(k))

    def _depth_intrinsics(self, depth: np.ndarray, K_net: np.ndarray) -> np.ndarray:
        """K of DepthNet's output `depth` (its size can differ from the network input's, K_net's)."""
        h, w = depth.shape
        return scale_intrinsics(K_net, w / self.input_size[0], h / self.input_size[1])

    def _fold(self, current: float, estimate: float, updates: int) -> float:
        """The log-space filter of the scale and the translation factor: a running mean over the first
        `updates`, then exponential with weight `scale_filter`."""
        w = max(self.config.scale_filter, 1.0 / (updates + 1))
        return float(math.exp((1 - w) * math.log(current) + w * math.log(estimate)))

    def _update_scale(self, s_frame: float) -> None:
        """Fold one frame's estimate, clipped to [s / max_scale_step, s * max_scale_step], into the filter."""
        cfg = self.config
        s_frame = float(np.clip(s_frame, self.scale / cfg.max_scale_step, self.scale * cfg.max_scale_step))
        self.scale = self._fold(self.scale, s_frame, self.counters["scale_updates"])
        self.counters["scale_updates"] += 1

    def _label_motion(self, T: np.ndarray, pairs: list[tuple[ObjectBox, ObjectBox]], dt: float) -> None:
        """Track ids from the previous frame; speed from V = L_s^-1 T_t->s L_t; moving above static_speed."""
        if not pairs:
            return
        L_t = torch.from_numpy(np.stack([t.pose() for t, _ in pairs]))
        L_s = torch.from_numpy(np.stack([s.pose() for _, s in pairs]))
        V = object_motion(torch.from_numpy(T)[None], L_s, L_t)
        displacement, _ = motion_magnitude(V)
        w = self.config.speed_filter
        for (target, source), d in zip(pairs, displacement.tolist()):
            target.track_id = source.track_id
            speed = d / dt if dt > 0 else 0.0
            old = self._speeds.get(target.track_id)
            self._speeds[target.track_id] = speed if old is None else (1 - w) * old + w * speed
            target.moving = self._speeds[target.track_id] > self.config.static_speed
