"""Replay of a rosbag2 / MCAP bag onto live ROS 2 topics (pip installs have no `ros2 bag play`).

Messages go out as the recorded CDR bytes (rclpy publishes `bytes` raw), so nothing is decoded and every
field, header stamps included, is exactly what was recorded. Pacing follows the recorded log times divided
by the rate factor; `/clock` (rosgraph_msgs/Clock) carries the bag time for nodes with `use_sim_time`.
Topics whose types have no Python message package (vision_msgs, tf2_msgs: no pip wheels) are skipped.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader

from .factory import can_publish_live, message_class

CLOCK_PERIOD_S = 0.025  # /clock ticks at 40 Hz while waiting between messages, like `ros2 bag play`


@dataclass
class PlayStats:
    """What one `play()` call published."""

    published: Counter = field(default_factory=Counter)  # topic -> messages
    loops: int = 0
    max_lag_s: float = 0.0  # worst delay of a message behind its scheduled wall time
    span_s: float = 0.0  # wall time from the first to the last message published (of the last loop)
    stopped: bool = False  # True when the stop event ended playback early


class BagPlayer:
    """Publishes a bag's messages on a node's publishers with the recorded timing.

    `topics` limits playback to those topics (all playable ones by default); `skipped` maps topics that
    cannot be published live to their message type. Publishers are reliable (a reliable publisher matches
    reliable and best-effort subscribers) with the recorded durability (transient-local topics stay latched).
    """

    def __init__(
        self,
        node: Node,
        bag: str | Path,
        *,
        rate: float = 1.0,
        topics: list[str] | None = None,
        clock: bool = False,
        qos_depth: int = 10,
    ) -> None:
        if not rate > 0:
            raise ValueError(f"rate must be a positive factor (1.0 = recorded speed), got {rate}")
        self.node = node
        self.bag = Path(bag)
        self.rate = float(rate)
        if not self.bag.exists():
            raise FileNotFoundError(f"bag {self.bag} does not exist (give a rosbag2 folder or a .mcap file)")
        self._reader = Reader(self.bag)
        self._reader.open()
        by_topic = {c.topic: c for c in self._reader.connections}
        if topics:
            missing = [t for t in topics if t not in by_topic]
            if missing:
                self.close()
                raise ValueError(
                    f"topics {missing} are not in bag {self.bag}; it has {sorted(by_topic)}"
                )
        wanted = [c for c in self._reader.connections if not topics or c.topic in topics]
        self.skipped: dict[str, str] = {}
        self._connections = []
        self._publishers = {}
        for conn in wanted:
            if not can_publish_live(conn.msgtype):
                self.skipped[conn.topic] = conn.msgtype
                continue
            cls = message_class(conn.msgtype)
            qos = QoSProfile(depth=qos_depth, reliability=ReliabilityPolicy.RELIABLE)
            if _latched(conn):
                qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
            if conn.topic not in self._publishers:
                self._publishers[conn.topic] = node.create_publisher(cls, conn.topic, qos)
            self._connections.append(conn)
        self._clock_pub = None
        if clock:
            from rosgraph_msgs.msg import Clock

            self._clock_pub = node.create_publisher(Clock, "/clock", QoSProfile(depth=10))
            self._clock_msg = Clock()

    @property
    def topics(self) -> list[str]:
        return sorted(self._publishers)

    @property
    def message_count(self) -> int:
        return sum(c.msgcount for c in self._connections)

    def wait_for_subscribers(self, timeout_s: float, topics: list[str] | None = None, settle_s: float = 0.5) -> bool:
        """Wait until each of `topics` (default: any played topic) has a matched subscriber, then `settle_s`.

        Discovery is not symmetric in time: this side may see the subscriber before the subscriber's side
        has matched this publisher, and a best-effort subscriber (e.g. sensor-data QoS) drops what arrives
        before that; the settle time lets the first messages through. Returns False when `timeout_s`
        passed first; playback may start anyway.
        """
        if topics:
            unknown = [t for t in topics if t not in self._publishers]
            if unknown:
                raise ValueError(f"cannot wait for {unknown}: not played from this bag (played: {self.topics})")
        deadline = time.monotonic() + timeout_s
        while True:
            counts = {t: p.get_subscription_count() for t, p in self._publishers.items()}
            ok = all(counts[t] > 0 for t in topics) if topics else any(counts.values())
            if ok:
                time.sleep(settle_s)
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)

    def play(self, loop: bool = False, stop: threading.Event | None = None) -> PlayStats:
        """Publish every selected message in log-time order; with `loop`, repeat until `stop` is set."""
        stop = stop or threading.Event()
        stats = PlayStats()
        if not self._connections:
            return stats
        while not stop.is_set():
            self._play_once(stop, stats)
            if stop.is_set():
                stats.stopped = True
                break
            stats.loops += 1
            if not loop:
                break
        self.wait_for_acks()
        return stats

    def wait_for_acks(self, timeout_s: float = 5.0) -> bool:
        """Wait until reliable subscribers acknowledged everything published (so exiting loses nothing)."""
        deadline = time.monotonic() + timeout_s
        return all(
            p.wait_for_all_acked(Duration(nanoseconds=int(max(0.0, deadline - time.monotonic()) * 1e9)))
            for p in self._publishers.values()
        )

    def _play_once(self, stop: threading.Event, stats: PlayStats) -> None:
        wall0 = bag0 = None
        for conn, t_ns, raw in self._reader.messages(connections=self._connections):
            if wall0 is None:
                wall0, bag0 = time.monotonic(), t_ns
            due = wall0 + (t_ns - bag0) / 1e9 / self.rate
            while (left := due - time.monotonic()) > 0:
                if self._clock_pub is not None:
                    now_bag = bag0 + int((time.monotonic() - wall0) * self.rate * 1e9)
                    self._publish_clock(min(now_bag, t_ns))
                if stop.wait(min(left, CLOCK_PERIOD_S) if self._clock_pub is not None else left):
                    return
            if stop.is_set():
                return
            stats.max_lag_s = max(stats.max_lag_s, time.monotonic() - due)
            if self._clock_pub is not None:
                self._publish_clock(t_ns)
            self._publishers[conn.topic].publish(bytes(raw))
            stats.published[conn.topic] += 1
            stats.span_s = time.monotonic() - wall0

    def _publish_clock(self, t_ns: int) -> None:
        self._clock_msg.clock.sec, self._clock_msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(self._clock_msg)

    def close(self) -> None:
        self._reader.close()


def _latched(conn) -> bool:
    profiles = getattr(conn.ext, "offered_qos_profiles", None) or []
    return bool(profiles) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in profiles)
