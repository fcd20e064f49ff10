"""The node's parameters: one table with each name, default and meaning (config/objdepth_node.yaml mirrors it).

ROS parameters have no None, so "take the checkpoint's value" is written as "" (strings) or -1 / [0, 0]
(numbers). `perception_config` turns the values into the runtime's `PerceptionConfig`; `read_params_file`
reads a `--params-file` YAML without ROS, so `objdepth infer --params` runs with the node's settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..runtime.adapter import AdapterConfig
from ..runtime.perception import PerceptionConfig

NODE_NAME = "objdepth"


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    description: str


_P = PerceptionConfig()
_A = AdapterConfig()

PARAMS: tuple[Param, ...] = (
    Param("checkpoint", "", "model checkpoint file (objdepth train output); required"),
    Param("device", "cpu", "cpu | cuda | auto (cuda when available)"),
    Param("precision", "auto", "auto | fp32 | bf16; auto: bf16 only where the CPU/GPU computes it natively and faster;"
          " empty = the checkpoint's setting"),
    Param("memory_format", "", "nchw | channels_last; empty = the checkpoint's setting"),
    Param("threads", 0, "torch intra-op threads for inference; 0 = torch's default"),
    Param("warmup", True, "run the networks once at startup so the first frames do not pay the kernel set-up"),
    Param("image_topic", "/camera/image_raw", "input image topic (sensor_msgs/Image rgb8, bgr8 or mono8)"),
    Param("compressed", False, "subscribe to <image_topic>/compressed (sensor_msgs/CompressedImage png/jpeg)"),
    Param("camera_info_topic", "/camera/camera_info", "CameraInfo topic of the image (P, else K, is used)"),
    Param("sync.slop_ms", 5.0, "pair an image with the nearest CameraInfo at most this far in stamp (ms)"),
    Param("sync.max_waiting", 10, "images kept while waiting for their CameraInfo (oldest dropped)"),
    Param("queue_size", 2, "frames waiting for inference; when full the oldest is dropped (and counted)"),
    Param("input_reliability", "best_effort",
          "QoS of the input subscriptions: best_effort (sensor data, a camera's usual QoS) | reliable (lossless "
          "replay of a bag: every frame arrives, history depth max(queue_size, 10))"),
    Param("odom_frame", "odom", "fixed frame of ~/odom and of the recorded /tf"),
    Param("camera_frame", "", "child frame of ~/odom; empty = the image header's frame_id"),
    Param("publish.colormap", True, "publish ~/depth/colormap (rgb8, near = warm)"),
    Param("publish.markers", True, "publish ~/objects/markers (MarkerArray cuboids and labels)"),
    Param("publish.odom", True, "publish ~/odom (nav_msgs/Odometry, scale-corrected)"),
    Param("publish.points", False, "publish ~/points (PointCloud2 xyz + rgb from the depth)"),
    Param("points.stride", 4, "use every n-th depth pixel in each direction for ~/points"),
    Param("output_reliability", "reliable", "QoS of the outputs: reliable | best_effort"),
    Param("output_depth", 5, "QoS history depth of the outputs"),
    Param("record.path", "", "record the outputs (+ /tf, Detection3DArray) to this MCAP bag; empty = off"),
    Param("log_throttle_s", 5.0, "repeated warnings about bad input are logged at most this often (s)"),
    Param("status_period_s", 5.0, "period of the counters on ~/status (JSON) and in the log (s); 0 = off"),
    Param("perception.objects", _P.objects, "run ObjectNet (false: depth and ego-motion only)"),
    Param("perception.score_threshold", -1.0, "ObjectNet score threshold; -1 = the checkpoint's"),
    Param("perception.input_size", [0, 0], "DepthNet/PoseNet input (w, h), multiples of 32; [0, 0] = checkpoint's"),
    Param("perception.window", _P.window, "frames in the sliding window"),
    Param("perception.max_gap_s", _P.max_gap_s, "a longer gap between frames resets the window and tracks (s)"),
    Param("perception.min_association_score", _P.min_association_score,
          "association score (paper, max 3.5) below which an object starts a new track"),
    Param("perception.static_speed", _P.static_speed, "objects slower than this w.r.t. the ground are static (m/s)"),
    Param("perception.scale_correction", _P.scale_correction, "rescale PoseNet translation from static objects"),
    Param("perception.scale_filter", _P.scale_filter, "weight of one frame's scale estimate in the filter (0..1]"),
    Param("perception.max_scale_step", _P.max_scale_step, "a frame's scale estimate must be within this factor"),
    Param("perception.min_translation", _P.min_translation, "camera translation below which scale is not updated (m)"),
    Param("perception.speed_filter", _P.speed_filter, "weight of one frame's speed in a track's smoothed speed"),
    Param("online_finetune.enabled", _A.enabled, "self-supervised fine-tuning on the live stream, beside inference"),
    Param("online_finetune.lr", _A.lr, "learning rate of the fine-tuning steps (Adam)"),
    Param("online_finetune.min_interval_s", _A.min_interval_s, "at least this long between two steps (s)"),
    Param("online_finetune.swap_every", _A.swap_every, "steps between two weight swaps into the inference model"),
    Param("online_finetune.checkpoint_path", _A.checkpoint_path,
          "where fine-tuned checkpoints go (atomic writes); empty = <checkpoint>.finetuned.pt"),
    Param("online_finetune.checkpoint_every_s", _A.checkpoint_every_s, "write a checkpoint this often (s)"),
    Param("online_finetune.divergence_ratio", _A.divergence_ratio,
          "roll back when a loss exceeds this multiple of the running mean (or is NaN)"),
    Param("online_finetune.warmup_steps", _A.warmup_steps, "steps before the divergence test applies"),
)

PARAMS_BY_NAME: dict[str, Param] = {p.name: p for p in PARAMS}


def declare_parameters(node) -> dict[str, Any]:
    """Declare every parameter on `node` (with its description) and return the values it got."""
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for p in PARAMS:
        node.declare_parameter(p.name, p.default, ParameterDescriptor(description=p.description))
        values[p.name] = node.get_parameter(p.name).value
    return values


def defaults() -> dict[str, Any]:
    return {p.name: p.default for p in PARAMS}


def perception_config(values: dict[str, Any]) -> PerceptionConfig:
    """The runtime settings from parameter values (missing names take their defaults)."""
    v = {**defaults(), **values}
    sub = {k.split(".", 1)[1]: val for k, val in v.items() if k.startswith("perception.")}
    score = float(sub.pop("score_threshold"))
    size = [int(x) for x in sub.pop("input_size")]
    if len(size) != 2:
        raise ValueError(f"perception.input_size must be [width, height], got {size}")
    memory = str(v["memory_format"])
    if memory not in ("", "nchw", "channels_last"):
        raise ValueError(f"memory_format must be nchw, channels_last or empty, got {memory!r}")
    return PerceptionConfig.from_dict({
        **sub,
        "device": str(v["device"]),
        "precision": str(v["precision"]) or None,
        "channels_last": None if not memory else memory == "channels_last",
        "score_threshold": None if score < 0 else score,
        "input_size": None if size == [0, 0] else tuple(size),
    })


def adapter_config(values: dict[str, Any]) -> AdapterConfig:
    v = {**defaults(), **values}
    sub = {k.split(".", 1)[1]: val for k, val in v.items() if k.startswith("online_finetune.")}
    return AdapterConfig.from_dict(sub)


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def read_params_file(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """Parameter values for `node_name` from a ROS params YAML (`/**` entries first, then the node's own)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"params file {path} does not exist")
    data = yaml.safe_load(path.read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f"params file {path} must map node names to {{ros__parameters: ...}}")
    values: dict[str, Any] = {}
    for key in ("/**", node_name, f"/{node_name}"):
        section = data.get(key)
        if isinstance(section, dict):
            values.update(_flatten(section.get("ros__parameters") or {}))
    unknown = sorted(set(values) - set(PARAMS_BY_NAME))
    if unknown:
        raise ValueError(f"params file {path}: unknown parameter(s) {unknown}; see config/objdepth_node.yaml")
    return values
