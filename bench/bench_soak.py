"""Soak of the live node: latency percentiles, where the worst frames spent their time, and the RSS slope.

`objdepth_node` runs in its own process, as on a robot; this process is the independent camera client. It
publishes 640x192 synthetic frames (image + CameraInfo, sensor-data QoS, stamped with the wall clock at
publish time) at `--rate` Hz, with bursts at `--burst-rate` Hz for `--burst-s` seconds every
`--burst-every` seconds, and receives ~/odom and ~/depth/image (reliable, as RViz subscribes) and ~/status.

Reported (JSON to --json and a summary on stdout):
- frames sent, received on ~/odom, processed / dropped by the node's queue (its counters);
- end-to-end latency (receive wall time - image stamp) on ~/odom and ~/depth/image: p50, p90, p99, p99.9,
  max, and how many frames took longer than 1 s;
- the node's own latency (image arrival in the node -> last output published) from ~/status, and for the
  slowest frame of each status period its parts (pairing, queue, pipeline, publishing) and the longest
  garbage-collector pause; a worst end-to-end frame whose in-node time is small waited in transport (DDS);
- the node's RSS (from /proc) every `--rss-every` s, and its slope (MB/min) by least squares over the second
  half of the run, when start-up allocation is over.

    .venv/bin/python bench/bench_soak.py --minutes 30 --json docs/bench_soak.json
    .venv/bin/python bench/bench_soak.py --minutes 2.5    # a short look (what docs/node.md reports)

Networks have random weights (speed does not depend on them): the lite config at its 320x96 input, fp32.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import torch
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from objdepth_ros.model.checkpoint import save_checkpoint
from objdepth_ros.model.config import ModelConfig
from objdepth_ros.model.networks import build_models
from objdepth_ros.ros.factory import message_class, rclpy_builder
from objdepth_ros.ros.session import RosSession
from objdepth_ros.runtime.backends import resident_mb
from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.world import generate_drive

from scratch import scratch_folder

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def percentiles(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    a = np.asarray(values)
    return {"n": int(a.size), **{f"p{q:g}": float(np.percentile(a, q)) for q in (50, 90, 99, 99.9)},
            "max": float(a.max()), "over_1s": int((a > 1000).sum())}


def slope_mb_per_min(samples: list[tuple[float, float]]) -> float | None:
    half = [(t, m) for t, m in samples if t >= samples[-1][0] / 2] if samples else []
    if len(half) < 3:
        return None
    t, m = np.asarray(half).T
    return float(np.polyfit(t / 60.0, m, 1)[0])


def make_checkpoint(tmp: Path, frames) -> Path:
    torch.manual_seed(0)
    cfg = ModelConfig.from_yaml("config/model_lite.yaml")
    models = build_models(dataclasses.replace(cfg, precision="fp32").validate())
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in frames])
    return save_checkpoint(tmp / "lite.pt", models)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=10.0, help="camera rate (Hz)")
    ap.add_argument("--burst-rate", type=float, default=30.0)
    ap.add_argument("--burst-every", type=float, default=60.0, help="seconds between burst starts")
    ap.add_argument("--burst-s", type=float, default=10.0)
    ap.add_argument("--rss-every", type=float, default=10.0)
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the node")
    ap.add_argument("--checkpoint", type=Path, help="default: lite networks with random weights")
    ap.add_argument("--node-arg", action="append", default=[], metavar="-p NAME:=VALUE",
                    help="extra --ros-args for the node, e.g. --node-arg=-p --node-arg=output_reliability:=best_effort")
    ap.add_argument("--domain", type=int, default=(os.getpid() % 100) + 120)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()

    tmp = scratch_folder("soak-")
    frames = list(generate_drive(config_from_dict({"frames": 20, "camera": {"width": 640, "height": 192}}), 5))
    checkpoint = args.checkpoint or make_checkpoint(tmp, frames)
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), OMP_NUM_THREADS=str(args.threads))
    node_cmd = [sys.executable, "-m", "objdepth_ros.ros.main", "--ros-args", "-p", f"checkpoint:={checkpoint}",
                "-p", "precision:=fp32", "-p", f"threads:={args.threads}", "-p", "status_period_s:=2.0",
                "-r", "image:=/soak/image_raw", "-r", "camera_info:=/soak/camera_info", *args.node_arg]
    node = subprocess.Popen(node_cmd, env=env, stderr=subprocess.PIPE, text=True)
    log_lines: list[str] = []
    threading.Thread(target=lambda: log_lines.extend(node.stderr), daemon=True).start()
    lock = threading.Lock()
    sent: dict[int, float] = {}
    got = {"odom": [], "depth": []}
    statuses: list[dict] = []
    rss: list[tuple[float, float]] = []
    result: dict = {}
    try:
        with RosSession(domain_id=args.domain, threads=2) as ros:
            cam = ros.node("soak_camera")
            b = rclpy_builder()
            img_pub = cam.create_publisher(message_class("sensor_msgs/msg/Image"), "/soak/image_raw",
                                           qos_profile_sensor_data)
            info_pub = cam.create_publisher(message_class("sensor_msgs/msg/CameraInfo"), "/soak/camera_info",
                                            qos_profile_sensor_data)

            def on_out(key):
                def callback(msg):
                    now = time.time_ns()
                    stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                    with lock:
                        if stamp in sent:
                            got[key].append((stamp, (now - stamp) / 1e6))
                return callback

            listener = ros.node("soak_listener")
            listener.create_subscription(message_class("nav_msgs/msg/Odometry"), "/objdepth/odom", on_out("odom"),
                                         RELIABLE)
            listener.create_subscription(message_class("sensor_msgs/msg/Image"), "/objdepth/depth/image",
                                         on_out("depth"), RELIABLE)
            listener.create_subscription(message_class("std_msgs/msg/String"), "/objdepth/status",
                                         lambda m: statuses.append(json.loads(m.data)), RELIABLE)
            end = time.monotonic() + 120
            while not statuses:  # the node is up, warmed and its writers match ours
                if node.poll() is not None or time.monotonic() > end:
                    raise RuntimeError("the node did not start:\n" + "".join(log_lines[-20:]))
                time.sleep(0.1)
            while img_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0:
                time.sleep(0.05)
            time.sleep(1.0)
            print(f"soak: node pid {node.pid}, {args.minutes:g} min, {args.rate:g} Hz + {args.burst_rate:g} Hz "
                  f"bursts of {args.burst_s:g} s every {args.burst_every:g} s", flush=True)
            t0 = time.monotonic()
            duration = args.minutes * 60.0
            next_t, next_rss, k = t0, t0, 0
            while True:
                now = time.monotonic()
                if now - t0 >= duration:
                    break
                if now >= next_rss:
                    mb = resident_mb(node.pid)
                    if mb is not None:
                        rss.append((now - t0, mb))
                    next_rss += args.rss_every
                if now < next_t:
                    time.sleep(min(next_t - now, 0.01))
                    continue
                phase = (now - t0) % args.burst_every
                in_burst = phase >= args.burst_every - args.burst_s
                frame = frames[k % len(frames)]
                stamp = time.time_ns()
                header = b.header(stamp, frame.frame_id)
                with lock:
                    sent[stamp] = now
                img_pub.publish(b.image(frame.image, "rgb8", header))
                info_pub.publish(b.camera_info(frame.K, frame.size[0], frame.size[1], header))
                k += 1
                next_t += 1.0 / (args.burst_rate if in_burst else args.rate)
                if next_t < time.monotonic() - 1.0:  # the client itself fell behind: do not catch up in a rush
                    next_t = time.monotonic()
            time.sleep(3.0)  # the last outputs
            with lock:
                lat = {key: [ms for _, ms in v] for key, v in got.items()}
                worst = sorted(got["odom"], key=lambda x: -x[1])[:5]
            last = statuses[-1]
            slowest = [s["slowest"] for s in statuses if s.get("slowest")]
            result = {
                "minutes": args.minutes, "rate_hz": args.rate,
                "burst": [args.burst_rate, args.burst_s, args.burst_every],
                "sent": len(sent), "received_odom": len(lat["odom"]), "received_depth": len(lat["depth"]),
                "node": {key: last.get(key) for key in ("images", "processed", "dropped_queue", "bad_input", "errors")},
                "pairing": last.get("pairing"),
                "latency_ms_odom": percentiles(lat["odom"]), "latency_ms_depth": percentiles(lat["depth"]),
                "in_node_ms_max_per_period": percentiles([s["in_node_ms"] for s in slowest]),
                "slowest_in_node": max(slowest, key=lambda s: s["in_node_ms"]) if slowest else None,
                "gc_max_pause_ms": max((s.get("gc_max_pause_ms", 0.0) for s in statuses), default=None),
                "worst_odom_frames": [{"stamp_ns": s, "latency_ms": round(ms, 1),
                                       "in_node": next((x for x in slowest if x["stamp_ns"] == s), None)}
                                      for s, ms in worst],
                "rss_mb": {"first": rss[0][1] if rss else None, "last": rss[-1][1] if rss else None,
                           "slope_mb_per_min_second_half": slope_mb_per_min(rss), "samples": rss},
                "load_average": os.getloadavg(), "cpu_count": os.cpu_count(), "node_args": args.node_arg,
            }
    finally:
        if node.poll() is None:
            node.send_signal(signal.SIGINT)
            try:
                node.wait(timeout=60)
            except subprocess.TimeoutExpired:
                node.kill()
    if not result:
        return 1
    summary = {k: v for k, v in result.items() if k != "rss_mb"}
    summary["rss_mb"] = {k: v for k, v in result["rss_mb"].items() if k != "samples"}
    print(json.dumps(summary, indent=1))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
