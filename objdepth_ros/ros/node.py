"""The `objdepth` ROS 2 node: camera in, metric depth, cuboids and scale-correct odometry out.

A thin shell around `runtime.Perception`. Inputs are the relative names `image` and `camera_info` (remap
them, as image_pipeline nodes are remapped: `-r image:=/camera/image_raw -r camera_info:=/camera/camera_info`);
`image_transport: compressed` subscribes to `<image>/compressed` as image_transport names it. Image and
CameraInfo (sensor-data QoS) are paired by stamp (`sync.StampPairer`) in the subscription callbacks, which
only queue the pair; one worker decodes, runs the pipeline and publishes, so the executor never blocks on
inference. The worker is the node's own thread, or, with `worker_thread=False`, whichever thread calls
`run()`: the `objdepth_node` script runs it in the main thread, where torch's OpenMP pool runs the networks
about 20 % faster than from a second thread. The queue is bounded and drops the oldest waiting frame when
the camera is faster than inference (counted), so latency never builds up.

Outputs follow image_transport / depth_image_proc naming: `~/depth/image` with its sibling
`~/depth/camera_info` (same header, K of the depth image), `~/depth_colormap`, `~/objects/markers`,
`~/objects` (Detection3DArray, where vision_msgs imports), `~/points`; and REP 103/105 frames: `~/odom` is
base_frame's pose in odom_frame, `/tf` carries odom_frame -> base_frame (where tf2_msgs imports) and the
camera mount (`ros.mount`) joins base_frame to the camera frame. Live parameters (`params.LIVE_PARAMS`) are
applied by the worker between two frames; the others are read-only.
Bad input (unknown encodings, missing or mismatched CameraInfo, time going backwards, NaN intrinsics, an input
remapped to a topic of another type, a mount /tf never provides) is logged, throttled per kind, and the
frame skipped where it must be; the node keeps running.
"""

from __future__ import annotations

import gc
import json
import os
import threading
import time
from collections import OrderedDict, deque
from pathlib import Path

import numpy as np
import torch
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from ..bag.writer import BagWriter
from ..geometry.camera import scale_intrinsics
from ..geometry.frames import base_odometry, base_step
from ..geometry.se3 import matrix_to_axis_angle
from ..msgs.convert import (
    camera_info_to_K,
    compressed_to_array,
    image_to_array,
    is_jpeg,
    jpeg_reduced_size,
    jpeg_reduction,
    stamp_to_ns,
)
from ..runtime.adapter import OnlineAdapter
from ..runtime.backends import BackendChoice, BackendError
from ..runtime.perception import Perception, PerceptionResult
from ..viz.colormaps import colorize_depth
from .factory import can_publish_live, message_class, rclpy_builder
from .frame_cpu import CpuSample
from .mount import TF_MESSAGE, TF_QOS, TF_STATIC_QOS, MountTracker
from .params import (
    CAMERA_INFO_INPUT,
    CHECKPOINT_SENTINELS,
    DEPRECATED,
    IMAGE_INPUT,
    IMAGE_TRANSPORTS,
    LIVE_PARAMS,
    NODE_NAME,
    adapter_config,
    check_live_value,
    checkpoint_or,
    declare_parameters,
    perception_config,
    read_parameters,
)
from .sync import Pair, StampPairer

COLOUR_ENCODINGS = ("rgb8", "bgr8", "mono8")
DETECTIONS = "vision_msgs/msg/Detection3DArray"
INPUT_CHECK_S = 2.0  # how often the inputs' publishers are checked for their type
SILENT_INPUT_S = 10.0  # an input nobody publishes this long after start is reported

# key -> (message type, topic, the publish.* flag that switches it; None = always)
OUTPUTS: dict[str, tuple[str, str, str | None]] = {
    "depth": ("sensor_msgs/msg/Image", "~/depth/image", None),
    "info": ("sensor_msgs/msg/CameraInfo", "~/depth/camera_info", None),
    "colormap": ("sensor_msgs/msg/Image", "~/depth_colormap", "publish.colormap"),
    "markers": ("visualization_msgs/msg/MarkerArray", "~/objects/markers", "publish.markers"),
    "objects": (DETECTIONS, "~/objects", "publish.objects"),
    "odom": ("nav_msgs/msg/Odometry", "~/odom", "publish.odom"),
    "tf": (TF_MESSAGE, "/tf", "publish.tf"),
    "points": ("sensor_msgs/msg/PointCloud2", "~/points", "publish.points"),
}


# parallel_networks auto in the node: measured on a 2-core AVX2 EPYC with a 10 Hz camera, the networks side by side
# stalled 1-2 % of the frames for 1-3.7 s (the same frames offline never over 112 ms) and gave fewer frames out
LIVE_PARALLEL = ("auto in the live node: side by side stalled frames for seconds beside DDS and the camera "
                 "(docs/node.md, \"Real image sizes\"); parallel_networks: on to use it")
FINETUNE_AUTO = ("auto with online fine-tuning: every weight swap re-exports the ONNX networks in the background, "
                 "and beside the fine-tuning that cost 2.4x the output rate (2.75 against 6.64 Hz, 64 frames over 1 s "
                 "against 0, at 1242x375 on 2 AVX2 cores; docs/node.md \"Backends beside online fine-tuning\"); set "
                 "backend explicitly to use another")
FASTDDS_DEFAULT_SEGMENT_BYTES = 512 * 1024  # Fast DDS's default shared-memory segment (SharedMemTransportDescriptor)
FASTDDS_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def large_sample_risk() -> bool:
    """Whether this process runs Fast DDS with its default transports (no XML profile in the environment)."""
    from rclpy.utilities import get_rmw_implementation_identifier

    if any(os.environ.get(name) for name in FASTDDS_PROFILE_VARIABLES):
        return False
    return get_rmw_implementation_identifier().startswith("rmw_fastrtps")


class _GcWatch:
    """Longest garbage-collector pause since the last `take()` (gc.callbacks), to tell GC stalls apart."""

    def __init__(self) -> None:
        self._t0 = 0.0
        self.max_ms = 0.0
        self.collections = 0
        gc.callbacks.append(self)

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.max_ms = max(self.max_ms, (time.perf_counter() - self._t0) * 1e3)
            self.collections += info.get("generation", 0) == 2

    def take(self) -> dict:
        out = {"gc_max_pause_ms": round(self.max_ms, 2), "gc_full_collections": self.collections}
        self.max_ms = 0.0
        return out

    def close(self) -> None:
        if self in gc.callbacks:
            gc.callbacks.remove(self)


class PerceptionCore:
    """The node's behaviour on top of an rclpy `Node` (or `LifecycleNode`: `ros.lifecycle`), in the lifecycle's
    steps: `_setup` (parameters), `_configure` (model, recorder, mount), `_activate` (outputs, inputs, timers,
    worker), `_deactivate` (after the frame in hand), `_cleanup`."""

    def _setup(self) -> None:
        self.params = declare_parameters(self)
        self.throttle = float(self.params["log_throttle_s"])
        self._last_log: dict[str, float] = {}
        self.warnings: deque[tuple[str, str]] = deque(maxlen=50)  # (kind, text) of the warnings logged, newest last
        self._pending: dict = {}
        self._pending_lock = threading.Lock()
        self._busy = threading.Lock()  # held by the worker while it handles a frame
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._queue: deque[tuple[Pair, float]] = deque()
        self._input_subs: list = []
        self._own_timers: list = []
        self._missing: dict = {}
        self._worker = None
        self.perception: Perception | None = None
        self.adapter = None
        self.recorder = None
        self._gc = None
        self.pubs: dict[str, object | None] = dict.fromkeys(OUTPUTS)
        self.pub_status = self.pub_tf_static = self.pub_finetune = None
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _configure(self, perception: Perception | None = None) -> None:
        p = self.params = read_parameters(self)
        with self._pending_lock:
            self._pending.clear()
        self.throttle = float(p["log_throttle_s"])
        for old, new in DEPRECATED.items():
            if p[old]:
                self.get_logger().warning(f"parameter {old} is deprecated and goes in the next release: use {new}")
        if p["queue_size"] < 1:
            raise ValueError(f"parameter queue_size must be >= 1, got {p['queue_size']}")
        reliability = p["output_reliability"]
        if reliability not in ("reliable", "best_effort"):
            raise ValueError(f"parameter output_reliability must be reliable or best_effort, got {reliability!r}")
        if p["threads"] > 0:
            torch.set_num_threads(int(p["threads"]))
        if perception is None:
            if not p["checkpoint"]:
                raise ValueError("parameter 'checkpoint' is empty: give the model file, e.g. -p checkpoint:=model.pt")
            perception = self._load_perception(p)
        c = perception.precision_choice
        self.get_logger().info(f"precision {c.precision} ({c.reason})")
        b = perception.backend_choice
        self.get_logger().info(f"backend {b.backend} ({b.reason})")
        order = "side by side" if perception.parallel else "one after the other"
        self.get_logger().info(f"networks {order} ({perception.parallel_reason})")
        if p["warmup"]:
            self.get_logger().info(f"networks warmed up in {perception.warm_up():.1f} s")
        self.build = rclpy_builder()
        self.counters = {"images": 0, "infos": 0, "processed": 0, "dropped_queue": 0, "bad_input": 0,
                         "errors": 0, "recorded": 0, "record_skipped": 0, "wrong_type_inputs": 0}
        self.latency_ms: deque[float] = deque(maxlen=100)  # decode + pipeline + publish, per frame
        self.in_node_ms: deque[float] = deque(maxlen=1000)  # image arrival -> last output published
        # (stamp, stage times of one frame): decode, the pipeline's stages (prepare = resize, the networks,
        # tracking, total), publish, node = decode + prepare + publish + the rest of the handling (the node's
        # own overhead) and frame = all of it
        self.stage_ms: deque[tuple[int, dict[str, float]]] = deque(maxlen=100)
        self._slowest: dict | None = None  # the slowest frame since the last status report, stage by stage
        self._arrival: OrderedDict[int, float] = OrderedDict()  # image stamp -> monotonic arrival time
        self._gc = _GcWatch()
        self.pairer = StampPairer(slop_ns=int(p["sync.slop_ms"] * 1e6), max_images=int(p["sync.max_waiting"]))
        self._queue_size = int(p["queue_size"])
        self._unpaired_seen = 0
        self._out_qos = QoSProfile(depth=int(p["output_depth"]), reliability=(
            ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort" else ReliabilityPolicy.RELIABLE))
        for key, (msgtype, topic, _) in OUTPUTS.items():
            if not can_publish_live(msgtype):
                self.get_logger().info(f"{topic} ({msgtype}) is not published live: {msgtype.split('/')[0]} cannot "
                                       "be imported here (no pip wheel; a system ROS has it)"
                                       + ("; record.path writes it into the recording" if key != "points" else ""))
        self.mount = MountTracker(self, p, self._warn)
        self._static_sent: tuple | None = None
        acfg = adapter_config(p)
        if acfg.enabled:
            if not acfg.checkpoint_path and p["checkpoint"]:
                acfg.checkpoint_path = str(Path(p["checkpoint"]).with_suffix(".finetuned.pt"))
            self.adapter = OnlineAdapter(perception.models, acfg)
            self.adapter.start()
            if self.adapter.nice_error:
                self._warn("finetune_nice", self.adapter.nice_error)
        if p["record.path"]:
            self.recorder = BagWriter(p["record.path"], odom_frame=p["odom_frame"], base_frame=p["base_frame"],
                                      T_base_camera=self.mount.T)
            self.recorder.__enter__()
        self.perception = perception
        sizes = [perception.input_size] + ([perception.objects_input_size] if perception.config.objects else [])
        self._largest_input = (max(w for w, _ in sizes), max(h for _, h in sizes))  # a reduced JPEG covers it

    def _load_perception(self, p: dict) -> Perception:
        """The checkpoint's Perception on the configured backend; one that cannot run here (not installed, ONNX
        files of other weights or size) falls back to torch with a warning rather than not starting."""
        config = perception_config(p)
        finetune_auto = config.backend == "auto" and bool(p["online_finetune.enabled"])
        if finetune_auto:  # the start-up timing cannot see the re-exports that fine-tuning's swaps cost (FINETUNE_AUTO)
            config.backend = "torch"
        live_auto = config.parallel_networks == "auto"
        if live_auto:  # the start-up timing runs the networks alone, not beside DDS and a camera (LIVE_PARALLEL)
            config.parallel_networks = "off"
        try:
            perception = Perception.from_checkpoint(p["checkpoint"], config, log=self.get_logger().info)
        except BackendError as exc:
            if config.backend == "torch":
                raise
            self.get_logger().warning(f"backend {config.backend} cannot run ({exc}); running on torch instead")
            config.backend = "torch"
            perception = Perception.from_checkpoint(p["checkpoint"], config)
        if live_auto:
            perception.parallel_reason = LIVE_PARALLEL
        if finetune_auto:
            perception.backend_choice = BackendChoice("torch", FINETUNE_AUTO)
        return perception

    def _activate(self, worker_thread: bool) -> None:
        p = self.params
        self._sync_publishers()
        String = message_class("std_msgs/msg/String")
        self.pub_status = self.create_publisher(String, "~/status", self._out_qos)
        if self.mount.enabled and self.mount.source == "parameters" and p["camera_mount.publish"] \
                and can_publish_live(TF_MESSAGE):
            self.pub_tf_static = self.create_publisher(message_class(TF_MESSAGE), "/tf_static", TF_STATIC_QOS)
            self._static_sent = None
        if self.adapter is not None:
            self.pub_finetune = self.create_publisher(String, "~/finetune/status", self._out_qos)
        self._started = time.monotonic()
        self._subscribe(p)
        if p["status_period_s"] > 0:
            self._own_timers.append(self.create_timer(float(p["status_period_s"]), self._report))
        self._own_timers.append(self.create_timer(INPUT_CHECK_S, self._check_inputs))
        self._stop.clear()
        if worker_thread and self._worker is None:
            self._worker = threading.Thread(target=self.run, name="objdepth-inference", daemon=True)
            self._worker.start()
        self.get_logger().info(
            f"listening on {self.image_topic} + {self.info_topic}; publishing under {self.get_fully_qualified_name()}"
            + (f"; odometry of {p['base_frame']} in {p['odom_frame']}" if self.mount.enabled else "")
            + (f"; recording to {p['record.path']}" if self.recorder else "")
            + ("; online fine-tuning on" if self.adapter else "")
        )

    def _deactivate(self) -> None:
        """Stop taking frames: inputs, outputs and timers go, after the frame in hand; the model stays."""
        with self._busy:
            for sub in self._input_subs:
                self.destroy_subscription(sub)
            for timer in self._own_timers:
                self.destroy_timer(timer)
            self._input_subs, self._own_timers, self._missing = [], [], {}
            with self._cond:
                self._queue.clear()
            for key, pub in self.pubs.items():
                if pub is not None:
                    self.destroy_publisher(pub)
                    self.pubs[key] = None
            for name in ("pub_status", "pub_tf_static", "pub_finetune"):
                if getattr(self, name) is not None:
                    self.destroy_publisher(getattr(self, name))
                    setattr(self, name, None)

    def _cleanup(self) -> None:
        """Stop fine-tuning (saving its last weights), finalise the recording, drop the model."""
        with self._busy:
            if self._gc is not None:
                self._gc.close()
            if self.adapter is not None:
                adapter, self.adapter = self.adapter, None
                adapter.stop()
                if adapter.steps and adapter.config.checkpoint_path:
                    adapter.save()
            if self.recorder is not None:
                recorder, self.recorder = self.recorder, None
                recorder.__exit__(None, None, None)
            mount = getattr(self, "mount", None)
            for sub in mount.subscriptions if mount else ():
                self.destroy_subscription(sub)
            self.mount = None
            self.perception = None

    # ------------------------------------------------------------------------------------------- input

    def _subscribe(self, p: dict) -> None:
        transport = "compressed" if p["compressed"] else p["image_transport"]
        if transport not in IMAGE_TRANSPORTS:
            raise ValueError(f"parameter image_transport must be one of {IMAGE_TRANSPORTS}, got {transport!r}")
        self.compressed = transport == "compressed"
        image_base = self.resolve_topic_name(p["image_topic"] or IMAGE_INPUT)
        self.image_topic = image_base + "/compressed" if self.compressed else image_base
        self.info_topic = self.resolve_topic_name(p["camera_info_topic"] or CAMERA_INFO_INPUT)
        image_type = "sensor_msgs/msg/CompressedImage" if self.compressed else "sensor_msgs/msg/Image"
        self._inputs = {self.image_topic: (image_type, IMAGE_INPUT), self.info_topic: ("sensor_msgs/msg/CameraInfo",
                                                                                     CAMERA_INFO_INPUT)}
        in_reliability = p["input_reliability"]
        if in_reliability not in ("reliable", "best_effort"):
            raise ValueError(f"parameter input_reliability must be best_effort or reliable, got {in_reliability!r}")
        in_qos = qos_profile_sensor_data
        if in_reliability == "reliable":
            in_qos = QoSProfile(depth=max(self._queue_size, 10), reliability=ReliabilityPolicy.RELIABLE)
        group = MutuallyExclusiveCallbackGroup()
        self._missing = {self.image_topic: (self._on_image, in_qos, group),
                         self.info_topic: (self._on_info, in_qos, group)}
        self._subscribe_missing()

    def _subscribe_missing(self) -> None:
        """Create the input subscriptions not made yet: DDS refuses one for a topic that this process already
        has with another type (e.g. a remap onto a topic a node beside it publishes); retried every check."""
        for topic, (callback, qos, group) in list(self._missing.items()):
            want, name = self._inputs[topic]
            try:
                self._input_subs.append(self.create_subscription(message_class(want), topic, callback, qos,
                                                                    callback_group=group))
            except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError; the node must keep running
                self._warn(f"type-{topic}", f"cannot subscribe to {topic} as {want} (input '{name}'): {exc}; "
                           f"this process already has that topic with another type: point the remap ({name}:=TOPIC) "
                           "at the right topic")
                self.counters["wrong_type_inputs"] += 1
                continue
            del self._missing[topic]

    def _warn(self, key: str, text: str) -> None:
        """Log a warning at most every log_throttle_s per `key` (one line per kind of problem)."""
        now = time.monotonic()
        if now - self._last_log.get(key, -1e18) >= self.throttle:
            self._last_log[key] = now
            self.warnings.append((key, text))
            self.get_logger().warning(text)

    def _check_inputs(self) -> None:
        """Say when an input is remapped to a topic of another type, or when nobody publishes it."""
        self._subscribe_missing()
        for topic, (want, name) in self._inputs.items():
            infos = self.get_publishers_info_by_topic(topic)
            wrong = sorted({i.topic_type for i in infos} - {want})
            if wrong:
                self.counters["wrong_type_inputs"] += 1
                self._warn(f"type-{topic}", f"{topic} is published as {', '.join(wrong)} but the input '{name}' "
                           f"takes {want}: those messages never arrive; point the remap ({name}:=TOPIC) at the "
                           "right topic")
            elif not infos and time.monotonic() - self._started > SILENT_INPUT_S and not self.counters["images"]:
                self._warn(f"silent-{topic}", f"nothing is published on {topic} (input '{name}'); remap it to the "
                           f"camera, e.g. -r {name}:=/camera/{'image_raw' if name == IMAGE_INPUT else name}")

    def _on_image(self, msg) -> None:
        self.counters["images"] += 1
        if self.counters["images"] == 1:
            self._check_transport_size(len(msg.data))
        stamp = stamp_to_ns(msg.header.stamp)
        self._arrival[stamp] = time.monotonic()
        while len(self._arrival) > 4 * self.pairer.max_images + self._queue_size:
            self._arrival.popitem(last=False)
        self._enqueue(self.pairer.add_image(stamp, msg))
        unpaired = self.pairer.counters.images_unpaired
        if unpaired > self._unpaired_seen:
            self._unpaired_seen = unpaired
            what = "no CameraInfo has arrived" if self.pairer.counters.infos == 0 else "no CameraInfo within the slop"
            self._warn("unpaired", f"{unpaired} image(s) dropped unpaired: {what} on {self.info_topic} (sync.slop_ms "
                       f"= {self.params['sync.slop_ms']:g}); check the camera driver's CameraInfo")

    def _check_transport_size(self, nbytes: int) -> None:
        """Say once when images are too large for Fast DDS's default shared-memory segment: best-effort frames
        then travel in UDP fragments and many are lost (docs/node.md "Real image sizes")."""
        if nbytes <= FASTDDS_DEFAULT_SEGMENT_BYTES or not large_sample_risk():
            return
        self.get_logger().warning(
            f"images of {nbytes / 1e6:.1f} MB exceed Fast DDS's default 0.5 MB shared-memory segment: best-effort "
            "frames go in UDP fragments and many are lost; in the camera's and this node's environment set "
            "FASTRTPS_DEFAULT_PROFILES_FILE=$(objdepth share config/fastdds_large_images.xml)")

    def _on_info(self, msg) -> None:
        self.counters["infos"] += 1
        self._enqueue(self.pairer.add_info(stamp_to_ns(msg.header.stamp), msg))

    def _enqueue(self, pairs: list[Pair]) -> None:
        if not pairs:
            return
        now = time.monotonic()
        with self._cond:
            for pair in pairs:
                if len(self._queue) >= self._queue_size:
                    self._queue.popleft()
                    self.counters["dropped_queue"] += 1
                self._queue.append((pair, now))
            self._cond.notify()

    def _decode(self, pair: Pair) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 image and K for it, or ValueError saying what is wrong with the messages."""
        msg = pair.image
        iw, ih = int(pair.info.width), int(pair.info.height)
        reduction = 1
        if self.compressed:
            if self.params["jpeg_reduced_decode"] and iw > 0 and ih > 0 and is_jpeg(msg):
                reduction = jpeg_reduction((iw, ih), self._largest_input)
            image = compressed_to_array(msg, reduction)
        else:
            if msg.encoding not in COLOUR_ENCODINGS:
                raise ValueError(f"image encoding {msg.encoding!r} on {self.image_topic} is not a camera image; "
                                 f"supported: {', '.join(COLOUR_ENCODINGS)}")
            image = image_to_array(msg)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        K = camera_info_to_K(pair.info)
        if not np.isfinite(K).all():
            raise ValueError(f"CameraInfo on {self.info_topic} has non-finite intrinsics {K.tolist()}")
        h, w = image.shape[:2]
        if iw > 0 and ih > 0 and (iw, ih) != (w, h):
            if reduction == 1 or (w, h) != jpeg_reduced_size((iw, ih), reduction):
                self._warn("info-size", f"CameraInfo is for {iw}x{ih} but the image is {w}x{h}: intrinsics rescaled")
            K = scale_intrinsics(K, w / iw, h / ih)
        return image, K

    # ---------------------------------------------------------------------------------- live parameters

    def _on_set_parameters(self, parameters):
        """Accept changes of live parameters (checked here, applied by the worker before the next frame)."""
        from rcl_interfaces.msg import SetParametersResult

        for prm in parameters:
            if prm.name in LIVE_PARAMS:
                why = check_live_value(prm.name, prm.value)
                if why:
                    return SetParametersResult(successful=False, reason=why)
        with self._pending_lock:
            self._pending.update({prm.name: prm.value for prm in parameters if prm.name in LIVE_PARAMS})
        return SetParametersResult(successful=True)

    def _apply_pending(self) -> None:
        with self._pending_lock:
            pending, self._pending = self._pending, {}
        if not pending:
            return
        self.params.update(pending)
        cfg = self.perception.config
        for key in CHECKPOINT_SENTINELS:
            if f"perception.{key}" in pending:
                setattr(cfg, key, checkpoint_or(pending[f"perception.{key}"]))
        if "perception.scale_correction" in pending:
            cfg.scale_correction = bool(pending["perception.scale_correction"])
        if "log_throttle_s" in pending:
            self.throttle = float(pending["log_throttle_s"])
        if any(k.startswith("publish.") for k in pending):
            self._sync_publishers()
        self.get_logger().info("parameters changed: " + ", ".join(f"{k} = {v!r}" for k, v in sorted(pending.items())))

    def _sync_publishers(self) -> None:
        """Create the outputs that are switched on (and importable), destroy those switched off."""
        for key, (msgtype, topic, flag) in OUTPUTS.items():
            want = (flag is None or bool(self.params[flag])) and can_publish_live(msgtype)
            if want and self.pubs[key] is None:
                qos = TF_QOS if key == "tf" else self._out_qos
                self.pubs[key] = self.create_publisher(message_class(msgtype), topic, qos)
            elif not want and self.pubs[key] is not None:
                self.destroy_publisher(self.pubs[key])
                self.pubs[key] = None

    # ------------------------------------------------------------------------------------------ worker

    def run(self) -> None:
        """Process queued frames until `stop()` or `close()` (the worker loop; see the module docstring)."""
        while not self._stop.is_set():
            with self._cond:
                while not self._queue and not self._stop.is_set():
                    self._cond.wait(0.2)
                if self._stop.is_set():
                    return
                pair, queued_at = self._queue.popleft()
            with self._busy:
                if self.perception is None or self.pubs["depth"] is None:  # deactivated while it waited
                    continue
                try:
                    self._apply_pending()
                    self._handle(pair, queued_at)
                except ValueError as exc:
                    self.counters["bad_input"] += 1
                    self._warn("bad-input", f"skipped frame {pair.stamp_ns}: {exc}")
                except Exception as exc:  # noqa: BLE001 - never let one frame kill the node
                    self.counters["errors"] += 1
                    self._warn("error", f"frame {pair.stamp_ns} failed: {type(exc).__name__}: {exc}")

    def _handle(self, pair: Pair, queued_at: float) -> None:
        cpu_before = CpuSample.take()
        t0 = time.perf_counter()
        start = time.monotonic()
        image, K = self._decode(pair)
        t_decoded = time.perf_counter()
        if self.adapter is not None:
            weights = self.adapter.take_weights()
            if weights is not None:
                self.perception.load_weights(weights)
        result = self.perception.process(pair.stamp_ns, image, K, pair.image.header.frame_id)
        if result.reset:
            self._warn("reset", f"frame {pair.stamp_ns}: {result.reset}")
        t_process = time.perf_counter()
        self._publish(result, image)
        t_published = time.perf_counter()
        if self.adapter is not None:
            self.adapter.offer(list(self.perception.window))
        done = time.perf_counter()
        self.counters["processed"] += 1
        handled = (done - t0) * 1e3
        stages = {**result.timings, "decode": (t_decoded - t0) * 1e3, "publish": (t_published - t_process) * 1e3}
        stages["node"] = handled - result.timings["total"] + result.timings.get("prepare", 0.0)
        stages["frame"] = handled
        self.stage_ms.append((pair.stamp_ns, stages))
        self.latency_ms.append(handled)
        arrived = self._arrival.pop(pair.stamp_ns, queued_at)
        total = (time.monotonic() - arrived) * 1e3
        self.in_node_ms.append(total)
        if self._slowest is None or total > self._slowest["in_node_ms"]:
            self._slowest = {"stamp_ns": pair.stamp_ns, "in_node_ms": round(total, 1),
                             "pairing_ms": round((queued_at - arrived) * 1e3, 1),
                             "queue_ms": round((start - queued_at) * 1e3, 1),
                             "process_ms": round((t_process - t0) * 1e3, 1),
                             "publish_ms": round((done - t_process) * 1e3, 1),
                             "stages_ms": {name: round(ms, 1) for name, ms in stages.items()},
                             "cpu": cpu_before.until(CpuSample.take())}  # on the CPU, preempted or stolen

    def _publish(self, result: PerceptionResult, image: np.ndarray) -> None:
        pred = result.prediction
        b, pubs = self.build, self.pubs
        header = b.header(pred.stamp_ns, pred.frame_id)
        h, w = pred.depth.shape
        pubs["depth"].publish(b.image(pred.depth, "32FC1", header))
        pubs["info"].publish(b.camera_info(pred.K, w, h, header))
        colormap = None
        if self._viewed("colormap") or (pubs["colormap"] is not None and self.recorder is not None):
            colormap = colorize_depth(pred.depth, self.perception.models.config.max_depth)
            pubs["colormap"].publish(b.image(colormap, "rgb8", header))
        if self._viewed("markers"):
            pubs["markers"].publish(b.marker_array(pred.objects, header, speeds=result.speeds))
        if self._viewed("objects"):
            pubs["objects"].publish(b.detection3d_array(pred.objects, header))
        self._publish_motion(result)
        if self._viewed("points"):
            pubs["points"].publish(self._points(pred.depth, pred.K, image, header))
        if self.recorder is not None:
            try:
                self.recorder.write_prediction(pred, colormap, speeds=result.speeds)
                self.counters["recorded"] += 1
            except ValueError as exc:  # stamps going backwards cannot go into one bag
                self.counters["record_skipped"] += 1
                self._warn("record", f"not recorded: {exc}")

    def _viewed(self, name: str) -> bool:
        """Whether the views of a frame (colormap, markers, detections, points) have a subscriber now: they are
        only built then, as a camera driver publishes lazily, so that a robot without RViz attached does not
        pay for them (3-4 ms a frame with a dozen cuboids). Depth, its camera_info and the odometry always go out."""
        pub = self.pubs[name]
        return pub is not None and pub.get_subscription_count() > 0

    def _publish_motion(self, result: PerceptionResult) -> None:
        """~/odom of base_frame in odom_frame (REP 105), /tf odom -> base and the mount on /tf_static."""
        pred, b, p = result.prediction, self.build, self.params
        camera = self.mount.camera(pred.frame_id)
        if self.mount.enabled:
            if self.mount.update(pred.frame_id) and self.recorder is not None:
                self.recorder.set_mount(self.mount.T)
            M = self.mount.T
            child, T = p["base_frame"], base_odometry(pred.T_odom_camera, M)
            step = None if result.T_t_to_s is None else base_step(result.T_t_to_s, M)
            if self.pub_tf_static is not None and self._static_sent != (camera, M.tobytes()):
                self.pub_tf_static.publish(b.tf_message(M, p["base_frame"], camera, pred.stamp_ns))
                self._static_sent = (camera, M.tobytes())
        else:
            child, T, step = camera, pred.T_odom_camera, result.T_t_to_s
        twist = None
        if step is not None and result.dt > 0:
            twist = np.concatenate([step[:3, 3], np.asarray(matrix_to_axis_angle(step[:3, :3]))]) / result.dt
        if self.pubs["odom"] is not None:
            self.pubs["odom"].publish(b.odometry(T, b.header(pred.stamp_ns, p["odom_frame"]), child, twist=twist))
        if self.pubs["tf"] is not None:
            self.pubs["tf"].publish(b.tf_message(T, p["odom_frame"], child, pred.stamp_ns))

    def _points(self, depth: np.ndarray, K: np.ndarray, image: np.ndarray, header):
        s = max(1, int(self.params["points.stride"]))
        h, w = depth.shape
        v, u = np.mgrid[0:h:s, 0:w:s]
        z = depth[v, u]
        keep = np.isfinite(z)
        u, v, z = u[keep], v[keep], z[keep]
        xyz = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], -1)
        ys = (v * image.shape[0] / h).astype(int)
        xs = (u * image.shape[1] / w).astype(int)
        return self.build.point_cloud2(xyz, header, image[ys, xs])

    # ------------------------------------------------------------------------------------------ status

    def status(self) -> dict:
        lat = list(self.latency_ms)
        in_node = np.asarray(self.in_node_ms) if self.in_node_ms else None
        return {
            **self.counters,
            "queue": len(self._queue),
            "pairing": self.pairer.counters.as_dict(),
            "perception": dict(self.perception.counters),
            "scale": self.perception.applied_scale,
            "translation_factor": self.perception.translation_factor,
            "scale_estimate": self.perception.scale,
            "mount": "tf" if self.mount.from_tf else "parameters" if self.mount.enabled else "none",
            "latency_ms_mean": float(np.mean(lat)) if lat else None,
            "stage_ms_p50": self._stage_medians(),
            "in_node_ms": None if in_node is None else {
                "p50": float(np.percentile(in_node, 50)), "p99": float(np.percentile(in_node, 99)),
                "max": float(in_node.max())},
            "finetune": self.adapter.status() if self.adapter else None,
            "last_warnings": [text for _, text in list(self.warnings)[-3:]],
        }

    def _stage_medians(self) -> dict[str, float] | None:
        """Median ms of each stage over the last frames (stage_ms): where a frame's time goes, on ~/status."""
        records = [st for _, st in self.stage_ms]
        if not records:
            return None
        names = sorted({name for st in records for name in st})
        return {name: round(float(np.median([st[name] for st in records if name in st])), 2) for name in names}

    def _report(self) -> None:
        status = self.status()
        status["slowest"], self._slowest = self._slowest, None
        status.update(self._gc.take())
        String = message_class("std_msgs/msg/String")
        self.pub_status.publish(String(data=json.dumps(status)))
        if self.adapter is not None:
            self.pub_finetune.publish(String(data=json.dumps(status["finetune"])))
        self.get_logger().info(
            f"processed {status['processed']}, dropped {status['dropped_queue']} (queue), "
            f"{status['pairing']['images_unpaired']} unpaired, {status['bad_input']} bad input; "
            f"latency {status['latency_ms_mean'] or 0:.0f} ms; scale {status['scale']:.3f}"
            + (f"; fine-tuning: {status['finetune']['steps']} steps, loss {status['finetune']['loss']:.4f}"
               if self.adapter else "")
        )

    def stop(self) -> None:
        """Make `run()` return after the frame in hand (safe from a signal handler: no lock is taken)."""
        self._stop.set()

    def close(self) -> None:
        """Stop the worker and the fine-tuning, save the last fine-tuned weights, finalise the recording."""
        self.stop()
        with self._cond:
            self._cond.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=30.0)
        self._cleanup()


class PerceptionNode(PerceptionCore, Node):
    """The node, configured and active from construction (see the module docstring); parameters in `ros.params`
    (config/objdepth_node.yaml). `perception` replaces the checkpoint's pipeline (tests, benchmarks)."""

    def __init__(self, perception: Perception | None = None, *, worker_thread: bool = True, **node_kwargs) -> None:
        Node.__init__(self, NODE_NAME, **node_kwargs)
        self._setup()
        self._configure(perception)
        self._activate(worker_thread)
