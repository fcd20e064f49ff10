"""Soak of the live node: latency percentiles, where each frame's time goes, and the RSS slope.

`objdepth_node` runs in its own process, as on a robot; this process is the independent camera client. It
publishes frames (image + CameraInfo, sensor-data QoS, stamped with the wall clock at publish time) at
`--rate` Hz, with bursts at `--burst-rate` Hz for `--burst-s` seconds every `--burst-every` seconds, and
receives ~/odom and ~/depth/image (reliable, as RViz subscribes) and ~/status; with `--view` it also
subscribes to ~/depth_colormap and ~/objects/markers, which the node builds only while someone listens.

Frames: synthetic 640x192 renders by default; `--kitti ROOT` plays a real KITTI raw drive
(ROOT/YYYY_MM_DD/<drive>_sync/image_02, K from the day's calib_cam_to_cam.txt) forwards then backwards, so
the motion never jumps. `--size` resizes them (K rescaled with them) and `--transport jpeg|png` sends
`<image>/compressed` (the node with `image_transport: compressed`); the messages are built once per frame,
so the client's own CPU per frame is only the header and the publish. Several `--size` / `--transport`
values run one soak each, in a fresh node, one after the other.

Reported per run (JSON to --json and a summary on stdout):
- frames sent, received on ~/odom, processed / dropped by the node's queue (its counters), the output rate;
- end-to-end latency (receive wall time - image stamp) on ~/odom and ~/depth/image: p50, p90, p99, p99.9,
  max, and how many frames took longer than 1 s;
- where a frame's time goes in the node (~/status `stage_ms_p50`, medians over the status periods): decode,
  prepare (the resize), the networks, tracking, publish, and the node's own overhead (decode + resize +
  publish + the rest of the handling) as a share of the frame;
- the node's own latency (image arrival in the node -> last output published) from ~/status, and for the
  slowest frame of each status period its parts (pairing, queue, pipeline, publishing), where its time went
  (`cpu`: on the worker thread's CPU, preempted, or stolen by the hypervisor; every such frame over 1 s is
  kept in `slow_frames_in_node`) and the longest garbage-collector pause; a worst end-to-end frame whose
  in-node time is small waited in transport (DDS);
- the node's RSS (from /proc) every `--rss-every` s, and its slope (MB/min) by least squares over the second
  half of the run, when start-up allocation is over; with `--online` the fine-tuning's steps, rollbacks and
  swaps.

    .venv/bin/python bench/bench_soak.py --minutes 30 --json docs/bench_soak.json
    .venv/bin/python bench/bench_soak.py --minutes 2.5    # a short look (what docs/node.md reports)
    .venv/bin/python bench/bench_soak.py --kitti bags/kitti_real_raw --checkpoint MODEL.pt --minutes 1 \
        --burst-s 0 --size 1242x375 1280x720 1920x1080 --transport raw jpeg png --json runs/real_sizes.json
    .venv/bin/python bench/bench_soak.py --kitti bags/kitti_real_raw --checkpoint MODEL.pt --size 1242x375 \
        --burst-rate 30 --online --minutes 60 --json runs/soak_real_online.json

Without `--checkpoint` the networks have random weights (speed does not depend on them): the lite config at
its 320x96 input, fp32.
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

import cv2
import numpy as np
import torch
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from objdepth_ros.geometry.intrinsics import scale_intrinsics
from objdepth_ros.kitti.calib import read_raw_calibration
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
TRANSPORTS = ("raw", "jpeg", "png")


@dataclasses.dataclass
class CameraFrame:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    K: np.ndarray
    frame_id: str = "camera"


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


def latency_series(samples: list[tuple[int, float]], t0_ns: int, every_s: float) -> list[list[float]]:
    """[t_s, n, p50, p99, max] per `every_s` window of (image stamp ns, latency ms): the latency over the run."""
    windows: dict[int, list[float]] = {}
    for stamp, ms in samples:
        windows.setdefault(int((stamp - t0_ns) / 1e9 // every_s), []).append(ms)
    return [[k * every_s, len(v), *(round(float(np.percentile(v, q)), 1) for q in (50, 99)), round(max(v), 1)]
            for k, v in sorted(windows.items())]


def make_checkpoint(tmp: Path, frames) -> Path:
    torch.manual_seed(0)
    cfg = ModelConfig.from_yaml("config/model_lite.yaml")
    models = build_models(dataclasses.replace(cfg, precision="fp32").validate())
    models.objects.anchors.fit_anchors([(f.objects, f.K, f.size) for f in frames])
    return save_checkpoint(tmp / "lite.pt", models)


def kitti_frames(root: Path) -> list[CameraFrame]:
    """The image_02 frames of the one raw drive under `root`, played forwards then backwards."""
    drives = sorted(root.glob("*/*_sync"))
    if len(drives) != 1:
        raise SystemExit(f"--kitti {root}: expected exactly one ROOT/YYYY_MM_DD/<drive>_sync folder, "
                         f"found {len(drives)}")
    K = read_raw_calibration(drives[0].parent).P_rect[2][:, :3]
    paths = sorted((drives[0] / "image_02" / "data").glob("*.png"))
    if not paths:
        raise SystemExit(f"--kitti {root}: {drives[0]}/image_02/data has no PNG frames")
    frames = [CameraFrame(cv2.cvtColor(cv2.imread(str(q), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB), K.copy(),
                          "camera_color_left") for q in paths]
    return frames + frames[-2:0:-1]


def resized(frames: list[CameraFrame], size: tuple[int, int]) -> list[CameraFrame]:
    out = []
    for f in frames:
        h, w = f.image.shape[:2]
        if (w, h) == size:
            out.append(f)
            continue
        image = cv2.resize(f.image, size, interpolation=cv2.INTER_AREA if size[0] < w else cv2.INTER_LINEAR)
        out.append(CameraFrame(image, scale_intrinsics(f.K, size[0] / w, size[1] / h), f.frame_id))
    return out


def camera_messages(frames: list[CameraFrame], transport: str) -> list[tuple]:
    """(image message, CameraInfo message) per frame, built once; the client only sets their headers."""
    b = rclpy_builder()
    header = b.header(0, "camera")
    out = []
    for f in frames:
        h, w = f.image.shape[:2]
        image = (b.image(f.image, "rgb8", header) if transport == "raw"
                 else b.compressed_image(f.image, header, transport, jpeg_quality=90))
        out.append((image, b.camera_info(f.K, w, h, header), f.frame_id))
    return out


def run_soak(args, frames: list[CameraFrame], checkpoint: Path, tmp: Path, transport: str, domain: int) -> dict:
    """One soak: a fresh node process, the camera client in this process; the figures of the module docstring."""
    size = frames[0].image.shape[1::-1]
    messages = camera_messages(frames, transport)
    image_bytes = float(np.mean([len(m.data) for m, _, _ in messages]))
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), OMP_NUM_THREADS=str(args.threads))
    node_cmd = [sys.executable, "-m", "objdepth_ros.ros.main", "--ros-args", "-p", f"checkpoint:={checkpoint}",
                "-p", "precision:=fp32", "-p", f"threads:={args.threads}", "-p", "status_period_s:=2.0",
                "-p", f"image_transport:={'raw' if transport == 'raw' else 'compressed'}",
                "-r", "image:=/soak/image_raw", "-r", "camera_info:=/soak/camera_info"]
    if args.online:
        node_cmd += ["-p", "online_finetune.enabled:=true",
                     "-p", f"online_finetune.checkpoint_path:={tmp / f'finetuned_{domain}.pt'}"]
    node_cmd += args.node_arg
    node = subprocess.Popen(node_cmd, env=env, stderr=subprocess.PIPE, text=True)
    log_lines: list[str] = []
    threading.Thread(target=lambda: log_lines.extend(node.stderr), daemon=True).start()
    lock = threading.Lock()
    sent: dict[int, float] = {}
    got = {"odom": [], "depth": []}
    statuses: list[dict] = []
    rss: list[tuple[float, float]] = []
    result: dict = {}
    image_type = "sensor_msgs/msg/Image" if transport == "raw" else "sensor_msgs/msg/CompressedImage"
    image_topic = "/soak/image_raw" + ("" if transport == "raw" else "/compressed")
    try:
        with RosSession(domain_id=domain, threads=2) as ros:
            cam = ros.node("soak_camera")
            b = rclpy_builder()
            img_pub = cam.create_publisher(message_class(image_type), image_topic, qos_profile_sensor_data)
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
            if args.view:  # as RViz would: the node builds these only while someone subscribes
                for topic, msgtype in (("depth_colormap", "sensor_msgs/msg/Image"),
                                       ("objects/markers", "visualization_msgs/msg/MarkerArray")):
                    listener.create_subscription(message_class(msgtype), f"/objdepth/{topic}", lambda m: None, RELIABLE)
            end = time.monotonic() + 180
            while not statuses:  # the node is up, warmed and its writers match ours
                if node.poll() is not None or time.monotonic() > end:
                    raise RuntimeError("the node did not start:\n" + "".join(log_lines[-20:]))
                time.sleep(0.1)
            while img_pub.get_subscription_count() == 0 or info_pub.get_subscription_count() == 0:
                time.sleep(0.05)
            time.sleep(1.0)
            print(f"soak: node pid {node.pid}, {size[0]}x{size[1]} {transport} ({image_bytes / 1e3:.0f} kB a frame), "
                  f"{args.minutes:g} min, {args.rate:g} Hz + {args.burst_rate:g} Hz bursts of {args.burst_s:g} s "
                  f"every {args.burst_every:g} s{', online fine-tuning' if args.online else ''}", flush=True)
            first_status = len(statuses)
            t0, t0_wall = time.monotonic(), time.time_ns()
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
                in_burst = args.burst_s > 0 and phase >= args.burst_every - args.burst_s
                image_msg, info_msg, frame_id = messages[k % len(messages)]
                stamp = time.time_ns()
                header = b.header(stamp, frame_id)
                image_msg.header = header
                info_msg.header = header
                with lock:
                    sent[stamp] = now
                img_pub.publish(image_msg)
                info_pub.publish(info_msg)
                k += 1
                next_t += 1.0 / (args.burst_rate if in_burst else args.rate)
                if next_t < time.monotonic() - 1.0:  # the client itself fell behind: do not catch up in a rush
                    next_t = time.monotonic()
            sending_s = time.monotonic() - t0
            time.sleep(3.0)  # the last outputs
            with lock:
                lat = {key: [ms for _, ms in v] for key, v in got.items()}
                worst = sorted(got["odom"], key=lambda x: -x[1])[:5]
            last = statuses[-1]
            during = statuses[first_status:] or statuses[-1:]
            slowest = [s["slowest"] for s in statuses if s.get("slowest")]
            stage_names = sorted({n for s in during if s.get("stage_ms_p50") for n in s["stage_ms_p50"]})
            stages = {n: float(np.median([s["stage_ms_p50"][n] for s in during
                                          if s.get("stage_ms_p50") and n in s["stage_ms_p50"]]))
                      for n in stage_names}
            processed = last["processed"] - statuses[first_status - 1]["processed"]
            result = {
                "size": list(size), "transport": transport, "image_kB": round(image_bytes / 1e3, 1),
                "frames": "kitti" if args.kitti else "synthetic", "online_finetune": args.online, "viewed": args.view,
                "minutes": args.minutes, "rate_hz": args.rate,
                "burst": [args.burst_rate, args.burst_s, args.burst_every],
                "sent": len(sent), "received_odom": len(lat["odom"]), "received_depth": len(lat["depth"]),
                "output_hz": round(len(lat["odom"]) / sending_s, 3),
                "node": {key: last.get(key) for key in ("images", "processed", "dropped_queue", "bad_input", "errors")},
                "processed_during": processed,
                "pairing": last.get("pairing"),
                "stage_ms_p50": stages,
                "node_overhead_share": (stages["node"] / stages["frame"]) if stages.get("frame") else None,
                "latency_ms_odom": percentiles(lat["odom"]), "latency_ms_depth": percentiles(lat["depth"]),
                "in_node_ms_max_per_period": percentiles([s["in_node_ms"] for s in slowest]),
                "slowest_in_node": max(slowest, key=lambda s: s["in_node_ms"]) if slowest else None,
                "gc_max_pause_ms": max((s.get("gc_max_pause_ms", 0.0) for s in statuses), default=None),
                # every period's slowest frame over 1 s, stage by stage and where its time went (its "cpu")
                "slow_frames_in_node": [s for s in slowest if s["in_node_ms"] > 1000.0],
                "worst_odom_frames": [{"stamp_ns": s, "latency_ms": round(ms, 1),
                                       "in_node": next((x for x in slowest if x["stamp_ns"] == s), None)}
                                      for s, ms in worst],
                "latency_series_odom": latency_series(got["odom"], t0_wall, args.series_every),
                "finetune": last.get("finetune"),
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
        if result:
            result["exit_code"] = node.returncode
            result["node_log_errors"] = [line.strip() for line in log_lines if "ERROR" in line or "Traceback" in line]
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0, help="length of each soak")
    ap.add_argument("--rate", type=float, default=10.0, help="camera rate (Hz)")
    ap.add_argument("--burst-rate", type=float, default=30.0)
    ap.add_argument("--burst-every", type=float, default=60.0, help="seconds between burst starts")
    ap.add_argument("--burst-s", type=float, default=10.0, help="length of a burst (s); 0 = no bursts")
    ap.add_argument("--rss-every", type=float, default=10.0)
    ap.add_argument("--series-every", type=float, default=10.0, help="window of the latency series (s)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the node")
    ap.add_argument("--checkpoint", type=Path, help="default: lite networks with random weights")
    ap.add_argument("--kitti", type=Path, help="real frames: a KITTI raw root with one drive (default: synthetic)")
    ap.add_argument("--size", nargs="+", default=[], metavar="WxH",
                    help="camera image sizes, one soak each (default: the frames' own size)")
    ap.add_argument("--transport", nargs="+", default=["raw"], choices=TRANSPORTS,
                    help="raw Image, or CompressedImage jpeg / png; one soak each")
    ap.add_argument("--online", action="store_true", help="the node fine-tunes online (online_finetune.enabled)")
    ap.add_argument("--view", action="store_true",
                    help="also subscribe to ~/depth_colormap and ~/objects/markers, as RViz would (the node builds "
                         "them only for a subscriber)")
    ap.add_argument("--node-arg", action="append", default=[], metavar="-p NAME:=VALUE",
                    help="extra --ros-args for the node, e.g. --node-arg=-p --node-arg=output_reliability:=best_effort")
    ap.add_argument("--domain", type=int, default=(os.getpid() % 100) + 120)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    try:
        sizes = [tuple(int(v) for v in text.lower().split("x")) for text in args.size]
    except ValueError:
        raise SystemExit(f"--size takes WxH, e.g. 1242x375; got {args.size}") from None
    if args.checkpoint is not None and not args.checkpoint.is_file():
        raise SystemExit(f"--checkpoint {args.checkpoint}: no such file")

    tmp = scratch_folder("soak-")
    synthetic = list(generate_drive(config_from_dict({"frames": 20, "camera": {"width": 640, "height": 192}}), 5))
    checkpoint = args.checkpoint or make_checkpoint(tmp, synthetic)
    source = (kitti_frames(args.kitti) if args.kitti else
              [CameraFrame(f.image, f.K, f.frame_id) for f in synthetic])
    results = []
    for size in sizes or [source[0].image.shape[1::-1]]:
        frames = resized(source, tuple(size))
        for transport in args.transport:
            domain = args.domain + len(results)
            result = run_soak(args, frames, checkpoint, tmp, transport, domain)
            if not result:
                return 1
            summary = {k: v for k, v in result.items() if k not in ("rss_mb", "latency_series_odom")}
            summary["rss_mb"] = {k: v for k, v in result["rss_mb"].items() if k != "samples"}
            print(json.dumps(summary, indent=1), flush=True)
            results.append(result)
            if args.json:  # after each run, so a long matrix keeps what it measured
                out = results[0] if len(results) == 1 and len(sizes) <= 1 and len(args.transport) == 1 else results
                tmp_json = args.json.with_suffix(".tmp")
                tmp_json.write_text(json.dumps(out, indent=1))
                os.replace(tmp_json, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
