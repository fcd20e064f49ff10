"""The node's parameters: one table with each name, default and meaning (config/objdepth_node.yaml mirrors it).

ROS parameters have no None, so "take the checkpoint's value" is written as "" (strings) or -1 / [0, 0]
(numbers). `perception_config` turns the values into the runtime's `PerceptionConfig`; `read_params_file`
reads a `--params-file` YAML without ROS, so `objdepth infer --params` runs with the node's settings.

Parameters marked `live` change while the node runs (`ros2 param set /objdepth publish.points true`); every
other one is declared read-only, so `ros2 param set` refuses it with a reason instead of silently doing
nothing. `DEPRECATED` parameters still work for one release and log a warning saying what replaces them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ..geometry.frames import KITTI_MOUNT_RPY, KITTI_MOUNT_XYZ, mount_transform
from ..runtime.adapter import AdapterConfig
from ..runtime.perception import PerceptionConfig

NODE_NAME = "objdepth"
# The node's relative input names (remap them: -r image:=/camera/image_raw -r camera_info:=/camera/camera_info)
IMAGE_INPUT = "image"
CAMERA_INFO_INPUT = "camera_info"
IMAGE_TRANSPORTS = ("raw", "compressed")
MOUNT_SOURCES = ("parameters", "tf")


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    description: str
    live: bool = False  # may change at run time (else declared read_only)


_P = PerceptionConfig()
_A = AdapterConfig()

PARAMS: tuple[Param, ...] = (
    Param("checkpoint", "", "model checkpoint file (objdepth train output); required"),
    Param("device", "cpu", "cpu | cuda | auto (cuda when available)"),
    Param("precision", "auto", "auto | fp32 | bf16 | fp16 (GPU); auto: bf16 only where the CPU/GPU computes it "
          "natively and faster; empty = the checkpoint's setting"),
    Param("backend", "torch",
          "torch | onnxruntime | openvino | auto: what runs the networks; auto times the installed ones on a few "
          "frames at start-up (cached per CPU model and weights) and logs its choice, and runs torch while "
          "online_finetune.enabled (each weight swap re-exports an ONNX backend); a backend that cannot run "
          "falls back to torch with a warning"),
    Param("onnx_dir", "", "objdepth export output for the onnxruntime / openvino backends; empty = export into "
          "~/.cache/objdepth_ros/onnx at start-up"),
    Param("int8", False, "onnxruntime / openvino: DepthNet and PoseNet from the export's int8 files (objdepth export "
          "--int8 --calib BAG --heldout BAG); ObjectNet stays fp32"),
    Param("parallel_networks", "auto",
          "auto | on | off: run DepthNet, PoseNet and ObjectNet side by side, each lane on its share of the threads "
          "(DepthNet + PoseNet beside ObjectNet), instead of one after the other on all; same outputs; auto: off in "
          "the node (side by side stalled live frames for seconds), timed at start-up in objdepth infer"),
    Param("memory_format", "", "nchw | channels_last; empty = the checkpoint's setting"),
    Param("threads", 0, "intra-op threads for inference, all networks together (torch and the ONNX backends); "
          "0 = torch's default"),
    Param("warmup", True, "run the networks once at startup so the first frames do not pay the kernel set-up"),
    Param("image_transport", "raw",
          "raw | compressed: subscribe to the input 'image' (sensor_msgs/Image rgb8, bgr8, mono8) or to "
          "'<image>/compressed' (CompressedImage png/jpeg), the topic names image_transport uses"),
    Param("image_topic", "", "DEPRECATED (remap instead: -r image:=/camera/image_raw); non-empty: the image topic"),
    Param("jpeg_reduced_decode", True,
          "image_transport compressed: decode a JPEG at 1/2, 1/4 or 1/8 of its size (libjpeg's DCT scaling, K "
          "scaled with it) when that still covers the networks' largest input; false = full-size decode"),
    Param("compressed", False, "DEPRECATED (use image_transport: compressed); true: subscribe to <image>/compressed"),
    Param("camera_info_topic", "",
          "DEPRECATED (remap instead: -r camera_info:=/camera/camera_info); non-empty: the CameraInfo topic"),
    Param("sync.slop_ms", 5.0, "pair an image with the nearest CameraInfo at most this far in stamp (ms)"),
    Param("sync.max_waiting", 10, "images kept while waiting for their CameraInfo (oldest dropped)"),
    Param("queue_size", 2, "frames waiting for inference; when full the oldest is dropped (and counted)"),
    Param("input_reliability", "best_effort",
          "QoS of the input subscriptions: best_effort (sensor data, a camera's usual QoS) | reliable (lossless "
          "replay of a bag: every frame arrives, history depth max(queue_size, 10))"),
    Param("odom_frame", "odom", "fixed frame of ~/odom and /tf (REP 105): where base_frame was at the first frame"),
    Param("base_frame", "base_link",
          "robot body frame (REP 103: x forward, y left, z up); ~/odom is its pose in odom_frame; empty = the "
          "camera frame itself (odom -> camera optical frame, no mount)"),
    Param("camera_frame", "", "the camera (optical) frame of the mount, child of base_frame; empty = the image "
          "header's frame_id"),
    Param("camera_mount.source", "parameters",
          "parameters | tf: the mount base_frame -> camera frame from camera_mount.xyz/rpy, or looked up on /tf "
          "and /tf_static (needs tf2_msgs; until found, and where it is not importable, the parameters are used)"),
    Param("camera_mount.xyz", list(KITTI_MOUNT_XYZ),
          "camera position in base_frame (m); default: KITTI's colour camera on its car, base_link on the ground "
          "under its GPS/IMU"),
    Param("camera_mount.rpy", list(KITTI_MOUNT_RPY),
          "camera frame orientation in base_frame, roll pitch yaw (rad, fixed axes as in URDF); default: an "
          "optical frame (z forward, x right, y down) looking along base x"),
    Param("camera_mount.publish", True,
          "with camera_mount.source parameters: publish the mount on /tf_static (where tf2_msgs imports)"),
    Param("publish.colormap", True, "publish ~/depth_colormap (rgb8, near = warm)", live=True),
    Param("publish.markers", True, "publish ~/objects/markers (MarkerArray cuboids and labels)", live=True),
    Param("publish.objects", True, "publish ~/objects (vision_msgs/Detection3DArray, where vision_msgs imports)",
          live=True),
    Param("publish.odom", True, "publish ~/odom (nav_msgs/Odometry of base_frame in odom_frame, scale-corrected)",
          live=True),
    Param("publish.tf", True, "publish odom_frame -> base_frame on /tf (where tf2_msgs imports)", live=True),
    Param("publish.points", False, "publish ~/points (PointCloud2 xyz + rgb from the depth)", live=True),
    Param("points.stride", 4, "use every n-th depth pixel in each direction for ~/points", live=True),
    Param("output_reliability", "reliable", "QoS of the outputs: reliable | best_effort"),
    Param("output_depth", 5, "QoS history depth of the outputs"),
    Param("record.path", "", "record the outputs (+ /tf, /tf_static, Detection3DArray) to this MCAP bag; empty = off"),
    Param("log_throttle_s", 5.0, "each kind of repeated warning (bad input, topics, mount) is logged at most this "
          "often (s)", live=True),
    Param("status_period_s", 5.0, "period of the counters on ~/status (JSON) and in the log (s); 0 = off"),
    Param("perception.objects", _P.objects, "run ObjectNet (false: depth and ego-motion only)"),
    Param("perception.score_threshold", -1.0, "ObjectNet score threshold in [0, 1]; -1 = the checkpoint's", live=True),
    Param("perception.nms_iou", -1.0, "ObjectNet's 2D non-maximum suppression IoU in (0, 1]: of two overlapping "
          "boxes the lower-scoring one is dropped from this IoU; -1 = the checkpoint's", live=True),
    Param("perception.input_size", [0, 0], "DepthNet/PoseNet input (w, h), multiples of 32; [0, 0] = checkpoint's"),
    Param("perception.window", _P.window, "frames in the sliding window"),
    Param("perception.max_gap_s", _P.max_gap_s, "a longer gap between frames resets the window and tracks (s)"),
    Param("perception.min_association_score", _P.min_association_score,
          "association score (paper, max 3.5) below which an object starts a new track"),
    Param("perception.static_speed", _P.static_speed, "objects slower than this w.r.t. the ground are static (m/s)"),
    Param("perception.scale_correction", _P.scale_correction,
          "rescale depth and PoseNet translation by scale_source's factor (off: the networks' own scale)", live=True),
    Param("perception.scale_source", _P.scale_source,
          "scale from: ground (the road ahead at camera_height) | depth (the boxes' depth on their pixels) | "
          "motion (static objects' pose changes)"),
    Param("perception.camera_height", _P.camera_height,
          "scale_source ground: the camera's height above the road (m; the camera mount's z)"),
    Param("perception.min_object_pixels", _P.min_object_pixels,
          "scale_source depth: depth pixels a box must cover to count"),
    Param("perception.scale_objects", _P.scale_objects,
          "scale_source depth: boxes of static (tracked slower than static_speed; every box while none is) | all"),
    Param("perception.scale_in_view", _P.scale_in_view,
          "scale_source depth: only boxes the image border does not cut give the scale (ObjectNet puts cut ones far)"),
    Param("perception.scale_filter", _P.scale_filter, "weight of one frame's scale estimate in the filter (0..1]"),
    Param("perception.max_scale_step", _P.max_scale_step, "a frame's scale estimate must be within this factor"),
    Param("perception.min_translation", _P.min_translation, "camera translation below which scale is not updated (m)"),
    Param("perception.consistent_translation", _P.consistent_translation,
          "fit PoseNet's translation to DepthNet's depth (photometric 1-D search) before the one scale applies"),
    Param("perception.fit_pixels", _P.fit_pixels,
          "that search runs on at most this many pixels (k x k block means); 0 = full resolution"),
    Param("perception.speed_filter", _P.speed_filter, "weight of one frame's speed in a track's smoothed speed"),
    Param("online_finetune.enabled", _A.enabled, "self-supervised fine-tuning on the live stream, beside inference"),
    Param("online_finetune.lr", _A.lr, "learning rate of the fine-tuning steps (Adam)"),
    Param("online_finetune.min_interval_s", _A.min_interval_s, "at least this long between two steps (s)"),
    Param("online_finetune.threads", _A.threads,
          "intra-op threads of the fine-tuning thread; 0 = torch's count (two teams on two cores stalled frames)"),
    Param("online_finetune.nice", _A.nice,
          "niceness of the fine-tuning thread, 0-19 (Linux, per thread): higher yields the CPU to inference"),
    Param("online_finetune.swap_every", _A.swap_every, "steps between two weight swaps into the inference model"),
    Param("online_finetune.checkpoint_path", _A.checkpoint_path,
          "where fine-tuned checkpoints go (atomic writes); empty = <checkpoint>.finetuned.pt"),
    Param("online_finetune.checkpoint_every_s", _A.checkpoint_every_s, "write a checkpoint this often (s)"),
    Param("online_finetune.divergence_ratio", _A.divergence_ratio,
          "roll back when a loss exceeds this multiple of the running mean (or is NaN)"),
    Param("online_finetune.warmup_steps", _A.warmup_steps, "steps before the divergence test applies"),
    Param("online_finetune.holdout_every", _A.holdout_every,
          "every n-th window is held back to validate the new weights on (0: no validation)"),
    Param("online_finetune.holdout_windows", _A.holdout_windows, "held-back windows kept (the newest)"),
    Param("online_finetune.validate_every", _A.validate_every, "verified steps between two validations"),
    Param("online_finetune.holdout_tolerance", _A.holdout_tolerance,
          "new weights may be worse on the held-back windows by this fraction; worse rolls back"),
    Param("online_finetune.min_spread_ratio", _A.min_spread_ratio,
          "roll back when the held-back depth spread falls below this fraction of the start's (collapse guard)"),
    Param("online_finetune.min_image_change", _A.min_image_change,
          "skip windows whose frames differ less (mean |difference|, 0..1): a standing camera"),
)

PARAMS_BY_NAME: dict[str, Param] = {p.name: p for p in PARAMS}
LIVE_PARAMS = frozenset(p.name for p in PARAMS if p.live)
DEPRECATED = {  # old name -> what replaces it
    "image_topic": f"a remap of the input: -r {IMAGE_INPUT}:=TOPIC",
    "compressed": "image_transport: compressed",
    "camera_info_topic": f"a remap of the input: -r {CAMERA_INFO_INPUT}:=TOPIC",
}


ON_OFF_PARAMS = ("parallel_networks",)  # string parameters whose values "on" / "off" YAML reads as booleans


def declare_parameters(node) -> dict[str, Any]:
    """Declare every parameter on `node` (with its description; read-only unless live) and return the values."""
    from rcl_interfaces.msg import ParameterDescriptor

    for p in PARAMS:
        node.declare_parameter(p.name, p.default, ParameterDescriptor(description=p.description, read_only=not p.live,
                                                                      dynamic_typing=p.name in ON_OFF_PARAMS))
    return read_parameters(node)


def read_parameters(node) -> dict[str, Any]:
    """The declared parameters' values; `-p NAME:=off` arrives as the bool false (YAML 1.1): read as "off"."""
    values = {}
    for p in PARAMS:
        value = node.get_parameter(p.name).value
        values[p.name] = ("on" if value else "off") if p.name in ON_OFF_PARAMS and isinstance(value, bool) else value
    return values


def check_live_value(name: str, value: Any) -> str | None:
    """Why `value` is not acceptable for the live parameter `name`, or None when it is."""
    if name == "perception.score_threshold" and not (value == -1.0 or 0.0 <= value <= 1.0):
        return f"perception.score_threshold must be -1 (the checkpoint's) or in [0, 1], got {value}"
    if name == "perception.nms_iou" and not (value == -1.0 or 0.0 < value <= 1.0):
        return f"perception.nms_iou must be -1 (the checkpoint's) or in (0, 1], got {value}"
    if name == "points.stride" and value < 1:
        return f"points.stride must be >= 1, got {value}"
    if name == "log_throttle_s" and not (value >= 0 and math.isfinite(value)):
        return f"log_throttle_s must be a finite number >= 0, got {value}"
    return None


def camera_mount(values: dict[str, Any]):
    """T_base_camera (4x4) from camera_mount.xyz/rpy; `geometry.frames.MountError` when they are no rigid mount."""
    v = {**defaults(), **values}
    return mount_transform(v["camera_mount.xyz"], v["camera_mount.rpy"])


def defaults() -> dict[str, Any]:
    return {p.name: p.default for p in PARAMS}


CHECKPOINT_SENTINELS = ("score_threshold", "nms_iou")  # perception.* floats where -1 means the checkpoint's value


def checkpoint_or(value: float) -> float | None:
    """A `CHECKPOINT_SENTINELS` parameter's value as PerceptionConfig takes it: -1 (the checkpoint's) is None."""
    value = float(value)
    return None if value < 0 else value


def perception_config(values: dict[str, Any]) -> PerceptionConfig:
    """The runtime settings from parameter values (missing names take their defaults)."""
    v = {**defaults(), **values}
    sub = {k.split(".", 1)[1]: val for k, val in v.items() if k.startswith("perception.")}
    sentinels = {k: checkpoint_or(sub.pop(k)) for k in CHECKPOINT_SENTINELS}
    size = [int(x) for x in sub.pop("input_size")]
    if len(size) != 2:
        raise ValueError(f"perception.input_size must be [width, height], got {size}")
    memory = str(v["memory_format"])
    if memory not in ("", "nchw", "channels_last"):
        raise ValueError(f"memory_format must be nchw, channels_last or empty, got {memory!r}")
    return PerceptionConfig.from_dict({
        **sub,
        "device": str(v["device"]),
        "backend": str(v["backend"]),
        "onnx_dir": str(v["onnx_dir"]) or None,
        "int8": bool(v["int8"]),
        "parallel_networks": str(v["parallel_networks"]),
        "precision": str(v["precision"]) or None,
        "channels_last": None if not memory else memory == "channels_last",
        **sentinels,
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
