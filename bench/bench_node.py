"""Benchmark of the runtime pipeline and the ROS node (results in docs/node.md).

1. Stage latency of `Perception.process` (prepare, depth, pose, objects, tracking) for fp32 NCHW and bf16
   channels-last, run alternately on the same synthetic frames so machine load hits both alike.
2. Node overhead: a camera node publishes one frame at a time (the next after the previous output came
   back), the listener takes the time from publish to the last output (~/odom); overhead = that minus the
   pipeline's own time for the frame (measured inside the node); also the node's internal part (decode,
   queue, building and publishing the outputs) apart from the DDS transport of the 640x192 image.
3. Sustained output rate with a 10 Hz camera for `--seconds`, and the frames dropped by the bounded queue;
   both variants with ObjectNet, and bf16 channels-last without it (depth + pose alone).
The node's worker runs in the main thread, as `objdepth_node` runs it.

    .venv/bin/python bench/bench_node.py --config paper --size 640x192 --frames 6 --seconds 15 \
        --json docs/bench_node.json

Networks have random weights (speed does not depend on them); ObjectNet anchors are fitted to the frames.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import torch

from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.runtime.perception import Perception, PerceptionConfig
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

STAGES = ("prepare", "depth", "pose", "objects", "tracking", "total")
VARIANTS = {"fp32_nchw": ("fp32", False), "bf16_channels_last": ("bf16", True)}
ONNX_VARIANTS = ("onnxruntime", "openvino")  # --backends: the exported networks (fp32) on these runtimes


def median(xs):
    return float(statistics.median(xs)) if xs else float("nan")


def stage_latency(models, frames, repeats: int, backends: tuple[str, ...] = ()) -> dict:
    """Median ms per stage for each variant (and each of `backends`); they alternate frame by frame."""
    pipes = {name: Perception(copy.deepcopy(models), PerceptionConfig(precision=p, channels_last=cl))
             for name, (p, cl) in VARIANTS.items()}  # each converts its own copy in place
    for backend in backends:  # exported into the cache (~/.cache/objdepth_ros/onnx) once
        pipes[backend] = Perception(copy.deepcopy(models), PerceptionConfig(precision="fp32", backend=backend))
    for pipe in pipes.values():
        pipe.warm_up()
    times = {name: {s: [] for s in STAGES} for name in pipes}
    for r in range(repeats):
        for k, frame in enumerate(frames):
            for name, pipe in pipes.items():
                stamp = frames[0].stamp_ns + (r * len(frames) + k) * 10**8
                res = pipe.process(stamp, frame.image, frame.K, frame.frame_id)
                if r == 0 and k == 0:  # the first frame has no pose; warm-up
                    continue
                for s in STAGES:
                    times[name][s].append(res.timings[s])
    out = {}
    for name in pipes:
        med = {s: median(v) for s, v in times[name].items()}
        med["depth_pose_hz"] = 1e3 / (med["prepare"] + med["depth"] + med["pose"] + med["tracking"])
        med["full_hz"] = 1e3 / med["total"]
        med["samples"] = len(times[name]["total"])
        out[name] = med
    return out


def node_runs(checkpoint: Path, frames, variant: str, seconds: float, domain: int, objects: bool = True) -> dict:
    """Node overhead (one frame in flight) and the sustained rate with a 10 Hz camera.

    The node's worker runs in this main thread, as in `objdepth_node`; a driver thread plays the camera.
    """
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from objdepth_ros.ros.factory import message_class, rclpy_builder
    from objdepth_ros.ros.node import PerceptionNode
    from objdepth_ros.ros.session import RosSession

    precision, cl = VARIANTS[variant]
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    b = rclpy_builder()
    # 4 executor threads: camera, listener and node share this process (with 2, callbacks queue behind each
    # other and add 40-170 ms to publish-to-receive; objdepth_node alone in its process uses 2)
    with RosSession(domain_id=domain, threads=4) as ros:
        node = PerceptionNode(context=ros.context, worker_thread=False, parameter_overrides=[
            Parameter("checkpoint", value=str(checkpoint)), Parameter("precision", value=precision),
            Parameter("memory_format", value="channels_last" if cl else "nchw"),
            Parameter("perception.objects", value=objects),
            Parameter("status_period_s", value=0.0), Parameter("publish.colormap", value=True)],
            cli_args=["--ros-args", "-r", "image:=/camera/image_raw", "-r", "camera_info:=/camera/camera_info"])
        ros.add(node)
        cam = ros.node("bench_camera")
        img_pub = cam.create_publisher(message_class("sensor_msgs/msg/Image"), "/camera/image_raw", qos)
        info_pub = cam.create_publisher(message_class("sensor_msgs/msg/CameraInfo"), "/camera/camera_info", qos)
        arrivals: dict[int, float] = {}
        done = threading.Event()

        def on_odom(msg):
            arrivals[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = time.perf_counter()
            done.set()

        ros.node("bench_listener").create_subscription(message_class("nav_msgs/msg/Odometry"), "/objdepth/odom",
                                                        on_odom, qos)

        def send(frame, stamp):
            header = b.header(stamp, frame.frame_id)
            msgs = (b.image(frame.image, "rgb8", header), b.camera_info(frame.K, *frame.size, header))
            t = time.perf_counter()
            img_pub.publish(msgs[0])
            info_pub.publish(msgs[1])
            return t

        result: dict = {"variant": variant, "objects": objects}

        def drive() -> None:
            try:
                while img_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0:
                    time.sleep(0.05)
                time.sleep(0.5)
                # overhead: one frame in flight
                sent: dict[int, float] = {}
                for k, frame in enumerate(frames * 2):
                    stamp = frames[0].stamp_ns + k * 10**8 + 10**12
                    done.clear()
                    sent[stamp] = send(frame, stamp)
                    done.wait(60.0)
                time.sleep(0.2)
                stage = dict(node.stage_ms)
                # inside the node: decode + pipeline + publish (latency_ms) minus the pipeline, per frame
                internal = [lat - st["total"] for lat, (_, st) in zip(node.latency_ms, node.stage_ms)][1:]
                overhead, e2e, pipeline = [], [], []
                for stamp, t in list(sent.items())[1:]:
                    if stamp in arrivals and stamp in stage:
                        e2e.append((arrivals[stamp] - t) * 1e3)
                        pipeline.append(stage[stamp]["total"])
                        overhead.append(e2e[-1] - pipeline[-1])
                # sustained: 10 Hz camera
                before = dict(node.counters)
                n_before = len(arrivals)
                t0 = time.perf_counter()
                k = 0
                while time.perf_counter() - t0 < seconds:
                    frame = frames[k % len(frames)]
                    send(frame, frames[0].stamp_ns + k * 10**8 + 2 * 10**12)
                    k += 1
                    time.sleep(max(0.0, t0 + k * 0.1 - time.perf_counter()))
                outputs = len(arrivals) - n_before
                time.sleep(1.0)  # frames still in the pipeline at the end are not counted
                result.update({
                    "e2e_ms_median": median(e2e), "pipeline_ms_median": median(pipeline),
                    "overhead_ms_median": median(overhead),
                    "node_internal_ms_median": median(internal),
                    "overhead_share": median(overhead) / median(pipeline) if pipeline else float("nan"),
                    "frames_measured": len(overhead),
                    "sustained_input_frames": k, "sustained_outputs": outputs,
                    "sustained_output_hz": outputs / seconds,
                    "sustained_dropped_queue": node.counters["dropped_queue"] - before["dropped_queue"],
                })
            finally:
                node.stop()

        driver = threading.Thread(target=drive, name="bench-camera")
        driver.start()
        node.run()
        driver.join()
        node.close()
        return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", choices=("paper", "lite"), default="paper")
    ap.add_argument("--size", default="640x192", help="camera image and network input size WxH")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=1, help="passes over the frames for the stage latency")
    ap.add_argument("--seconds", type=float, default=15.0, help="length of the 10 Hz run")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-node", action="store_true", help="stage latency only")
    ap.add_argument("--backends", nargs="+", default=[], choices=ONNX_VARIANTS,
                    help="also the stage latency on these backends (exported networks, fp32; needs the extras)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    w, h = (int(v) for v in args.size.split("x"))
    cfg = ModelConfig.from_yaml(f"config/model_{args.config}.yaml")
    cfg = dataclasses.replace(cfg, input_size=(w, h), objects=dataclasses.replace(cfg.objects, input_size=None))
    cfg.validate()
    frames = list(generate_drive(config_from_dict({"frames": args.frames, "camera": {"width": w, "height": h}}), 0))
    torch.manual_seed(0)
    models = build_models(cfg)
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in frames])
    result = {"config": args.config, "size": [w, h], "threads": args.threads, "torch": torch.__version__,
              "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg()}
    print(f"stage latency, {args.config} networks at {w}x{h}, {args.threads} threads ...", file=sys.stderr)
    result["stages_ms"] = stage_latency(models, frames, args.repeats, tuple(args.backends))
    print(json.dumps(result["stages_ms"], indent=1), file=sys.stderr)
    if not args.no_node:
        with tempfile.TemporaryDirectory() as tmp:
            ckpt = save_checkpoint(Path(tmp) / "bench.pt", models)
            result["node"] = {}
            for i, variant in enumerate(VARIANTS):
                print(f"node run, {variant} ...", file=sys.stderr)
                result["node"][variant] = node_runs(ckpt, frames, variant, args.seconds, (os.getpid() + i) % 200 + 20)
                print(json.dumps(result["node"][variant], indent=1), file=sys.stderr)
            variant = "bf16_channels_last"
            print(f"node run, {variant}, depth + pose only (perception.objects false) ...", file=sys.stderr)
            result["node"][f"{variant}_no_objects"] = node_runs(ckpt, frames, variant, args.seconds,
                                                                (os.getpid() + 7) % 200 + 20, objects=False)
            print(json.dumps(result["node"][f"{variant}_no_objects"], indent=1), file=sys.stderr)
    result["load_average_end"] = os.getloadavg()
    text = json.dumps(result, indent=1)
    if args.json:
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(text + "\n")
        os.replace(tmp, args.json)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
