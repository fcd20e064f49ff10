"""The `objdepth` ROS 2 node: camera in, metric depth, cuboids and scale-correct odometry out.

A thin shell around `runtime.Perception`. Image and CameraInfo (sensor-data QoS) are paired by stamp
(`sync.StampPairer`) in the subscription callbacks, which only queue the pair; one worker decodes, runs the
pipeline and publishes, so the executor never blocks on inference. The worker is the node's own thread, or,
with `worker_thread=False`, whichever thread calls `run()`: the `objdepth_node` script runs it in the main
thread, where torch's OpenMP pool runs the networks about 20 % faster than from a second thread. The queue is
bounded and drops the oldest waiting frame when the camera is faster than inference (counted), so latency
never builds up.
Bad input (unknown encodings, missing or mismatched CameraInfo, time going backwards, NaN intrinsics) is
logged with throttling and the frame skipped; the node keeps running. Outputs carry the input header.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from ..data.bag import BagWriter
from ..data.convert import camera_info_to_K, compressed_to_array, image_to_array, stamp_to_ns
from ..geometry.camera import scale_intrinsics
from ..runtime.adapter import OnlineAdapter
from ..runtime.perception import Perception, PerceptionResult, colorize_depth
from .factory import message_class, rclpy_builder
from .params import NODE_NAME, adapter_config, declare_parameters, perception_config
from .sync import Pair, StampPairer

COLOUR_ENCODINGS = ("rgb8", "bgr8", "mono8")


class PerceptionNode(Node):
    """See the module docstring; parameters in `ros.params` (config/objdepth_node.yaml)."""

    def __init__(self, perception: Perception | None = None, *, worker_thread: bool = True, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        p = self.params = declare_parameters(self)
        if p["threads"] > 0:
            torch.set_num_threads(int(p["threads"]))
        if perception is None:
            if not p["checkpoint"]:
                raise ValueError("parameter 'checkpoint' is empty: give the model file, e.g. -p checkpoint:=model.pt")
            perception = Perception.from_checkpoint(p["checkpoint"], perception_config(p))
        self.perception = perception
        c = perception.precision_choice
        self.get_logger().info(f"precision {c.precision} ({c.reason})")
        if p["warmup"]:
            self.get_logger().info(f"networks warmed up in {perception.warm_up():.1f} s")
        self.build = rclpy_builder()
        self.throttle = float(p["log_throttle_s"])
        self.counters = {"images": 0, "infos": 0, "processed": 0, "dropped_queue": 0, "bad_input": 0,
                         "errors": 0, "recorded": 0, "record_skipped": 0}
        self.latency_ms: deque[float] = deque(maxlen=100)  # decode + pipeline + publish, per frame
        self.stage_ms: deque[tuple[int, dict[str, float]]] = deque(maxlen=100)  # (stamp, pipeline stage times)
        self.pairer = StampPairer(slop_ns=int(p["sync.slop_ms"] * 1e6), max_images=int(p["sync.max_waiting"]))
        if p["queue_size"] < 1:
            raise ValueError(f"parameter queue_size must be >= 1, got {p['queue_size']}")
        self._queue: deque[Pair] = deque()
        self._queue_size = int(p["queue_size"])
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._unpaired_seen = 0

        reliability = p["output_reliability"]
        if reliability not in ("reliable", "best_effort"):
            raise ValueError(f"parameter output_reliability must be reliable or best_effort, got {reliability!r}")
        out_qos = QoSProfile(depth=int(p["output_depth"]), reliability=(
            ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort" else ReliabilityPolicy.RELIABLE))

        def pub(msgtype: str, topic: str, enabled: bool = True):
            return self.create_publisher(message_class(msgtype), topic, out_qos) if enabled else None

        self.pub_depth = pub("sensor_msgs/msg/Image", "~/depth")
        self.pub_info = pub("sensor_msgs/msg/CameraInfo", "~/depth/camera_info")
        self.pub_colormap = pub("sensor_msgs/msg/Image", "~/depth/colormap", p["publish.colormap"])
        self.pub_markers = pub("visualization_msgs/msg/MarkerArray", "~/objects/markers", p["publish.markers"])
        self.pub_odom = pub("nav_msgs/msg/Odometry", "~/odom", p["publish.odom"])
        self.pub_points = pub("sensor_msgs/msg/PointCloud2", "~/points", p["publish.points"])
        self.pub_status = pub("std_msgs/msg/String", "~/status")

        self.adapter = None
        self.pub_finetune = None
        acfg = adapter_config(p)
        if acfg.enabled:
            if not acfg.checkpoint_path and p["checkpoint"]:
                acfg.checkpoint_path = str(Path(p["checkpoint"]).with_suffix(".finetuned.pt"))
            self.adapter = OnlineAdapter(self.perception.models, acfg)
            self.pub_finetune = pub("std_msgs/msg/String", "~/finetune/status")
            self.adapter.start()

        self.recorder = None
        if p["record.path"]:
            self.recorder = BagWriter(p["record.path"], odom_frame=p["odom_frame"])
            self.recorder.__enter__()

        in_reliability = p["input_reliability"]
        if in_reliability not in ("reliable", "best_effort"):
            raise ValueError(f"parameter input_reliability must be best_effort or reliable, got {in_reliability!r}")
        in_qos = qos_profile_sensor_data
        if in_reliability == "reliable":
            in_qos = QoSProfile(depth=max(self._queue_size, 10), reliability=ReliabilityPolicy.RELIABLE)
        group = MutuallyExclusiveCallbackGroup()
        image_type = "sensor_msgs/msg/CompressedImage" if p["compressed"] else "sensor_msgs/msg/Image"
        self.image_topic = p["image_topic"] + ("/compressed" if p["compressed"] else "")
        self.create_subscription(message_class(image_type), self.image_topic, self._on_image, in_qos,
                                 callback_group=group)
        self.create_subscription(message_class("sensor_msgs/msg/CameraInfo"), p["camera_info_topic"], self._on_info,
                                 in_qos, callback_group=group)
        if p["status_period_s"] > 0:
            self.create_timer(float(p["status_period_s"]), self._report)
        self._worker = None
        if worker_thread:
            self._worker = threading.Thread(target=self.run, name="objdepth-inference", daemon=True)
            self._worker.start()
        self.get_logger().info(
            f"listening on {self.image_topic} + {p['camera_info_topic']}; "
            f"publishing under {self.get_fully_qualified_name()}"
            + (f"; recording to {p['record.path']}" if self.recorder else "")
            + ("; online fine-tuning on" if self.adapter else "")
        )

    # ------------------------------------------------------------------------------------------- input

    def _warn(self, text: str) -> None:
        self.get_logger().warning(text, throttle_duration_sec=self.throttle)

    def _on_image(self, msg) -> None:
        self.counters["images"] += 1
        self._enqueue(self.pairer.add_image(stamp_to_ns(msg.header.stamp), msg))
        unpaired = self.pairer.counters.images_unpaired
        if unpaired > self._unpaired_seen:
            self._unpaired_seen = unpaired
            what = "no CameraInfo has arrived" if self.pairer.counters.infos == 0 else "no CameraInfo within the slop"
            self._warn(f"{unpaired} image(s) dropped unpaired: {what} on {self.params['camera_info_topic']} "
                       f"(sync.slop_ms = {self.params['sync.slop_ms']:g}); check the camera driver's CameraInfo")

    def _on_info(self, msg) -> None:
        self.counters["infos"] += 1
        self._enqueue(self.pairer.add_info(stamp_to_ns(msg.header.stamp), msg))

    def _enqueue(self, pairs: list[Pair]) -> None:
        if not pairs:
            return
        with self._cond:
            for pair in pairs:
                if len(self._queue) >= self._queue_size:
                    self._queue.popleft()
                    self.counters["dropped_queue"] += 1
                self._queue.append(pair)
            self._cond.notify()

    def _decode(self, pair: Pair) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 image and K for it, or ValueError saying what is wrong with the messages."""
        msg = pair.image
        if self.params["compressed"]:
            image = compressed_to_array(msg)
        else:
            if msg.encoding not in COLOUR_ENCODINGS:
                raise ValueError(f"image encoding {msg.encoding!r} on {self.image_topic} is not a camera image; "
                                 f"supported: {', '.join(COLOUR_ENCODINGS)}")
            image = image_to_array(msg)
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        K = camera_info_to_K(pair.info)
        if not np.isfinite(K).all():
            raise ValueError(f"CameraInfo on {self.params['camera_info_topic']} has non-finite intrinsics {K.tolist()}")
        h, w = image.shape[:2]
        iw, ih = int(pair.info.width), int(pair.info.height)
        if iw > 0 and ih > 0 and (iw, ih) != (w, h):
            self._warn(f"CameraInfo is for {iw}x{ih} but the image is {w}x{h}: intrinsics rescaled to the image")
            K = scale_intrinsics(K, w / iw, h / ih)
        return image, K

    # ------------------------------------------------------------------------------------------ worker

    def run(self) -> None:
        """Process queued frames until `stop()` or `close()` (the worker loop; see the module docstring)."""
        while not self._stop.is_set():
            with self._cond:
                while not self._queue and not self._stop.is_set():
                    self._cond.wait(0.2)
                if self._stop.is_set():
                    return
                pair = self._queue.popleft()
            try:
                self._handle(pair)
            except ValueError as exc:
                self.counters["bad_input"] += 1
                self._warn(f"skipped frame {pair.stamp_ns}: {exc}")
            except Exception as exc:  # noqa: BLE001 - never let one frame kill the node
                self.counters["errors"] += 1
                self.get_logger().error(f"frame {pair.stamp_ns} failed: {type(exc).__name__}: {exc}",
                                        throttle_duration_sec=self.throttle)

    def _handle(self, pair: Pair) -> None:
        t0 = time.perf_counter()
        image, K = self._decode(pair)
        if self.adapter is not None:
            weights = self.adapter.take_weights()
            if weights is not None:
                self.perception.load_weights(weights)
        result = self.perception.process(pair.stamp_ns, image, K, pair.image.header.frame_id)
        if result.reset:
            self._warn(f"frame {pair.stamp_ns}: {result.reset}")
        self._publish(result, pair, image)
        if self.adapter is not None:
            self.adapter.offer(list(self.perception.window))
        self.counters["processed"] += 1
        self.stage_ms.append((pair.stamp_ns, result.timings))
        self.latency_ms.append((time.perf_counter() - t0) * 1e3)

    def _publish(self, result: PerceptionResult, pair: Pair, image: np.ndarray) -> None:
        pred = result.prediction
        b = self.build
        header = b.header(pred.stamp_ns, pred.frame_id)
        h, w = pred.depth.shape
        self.pub_depth.publish(b.image(pred.depth, "32FC1", header))
        self.pub_info.publish(b.camera_info(pred.K, w, h, header))
        colormap = None
        if self.pub_colormap is not None:
            colormap = colorize_depth(pred.depth, self.perception.models.config.max_depth)
            self.pub_colormap.publish(b.image(colormap, "rgb8", header))
        if self.pub_markers is not None:
            self.pub_markers.publish(b.marker_array(pred.objects, header, speeds=result.speeds))
        if self.pub_odom is not None:
            child = self.params["camera_frame"] or pred.frame_id
            odom_header = b.header(pred.stamp_ns, self.params["odom_frame"])
            self.pub_odom.publish(b.odometry(pred.T_odom_camera, odom_header, child, twist=result.twist))
        if self.pub_points is not None:
            self.pub_points.publish(self._points(pred.depth, pred.K, image, header))
        if self.recorder is not None:
            try:
                self.recorder.write_prediction(pred, colormap, speeds=result.speeds)
                self.counters["recorded"] += 1
            except ValueError as exc:  # stamps going backwards cannot go into one bag
                self.counters["record_skipped"] += 1
                self._warn(f"not recorded: {exc}")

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
        return {
            **self.counters,
            "queue": len(self._queue),
            "pairing": self.pairer.counters.as_dict(),
            "perception": dict(self.perception.counters),
            "scale": self.perception.scale,
            "latency_ms_mean": float(np.mean(lat)) if lat else None,
            "finetune": self.adapter.status() if self.adapter else None,
        }

    def _report(self) -> None:
        status = self.status()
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
        if self.adapter is not None:
            self.adapter.stop()
            if self.adapter.steps and self.adapter.config.checkpoint_path:
                self.adapter.save()
        if self.recorder is not None:
            recorder, self.recorder = self.recorder, None
            recorder.__exit__(None, None, None)
