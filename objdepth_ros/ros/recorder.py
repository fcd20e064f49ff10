"""Recording of live topics into a rosbag2 MCAP bag (pip installs have no `ros2 bag record`).

Subscriptions are raw, so messages are stored as the CDR bytes that arrived; message definitions come
from the rosbags typestore and are embedded in the bag. Topics are picked up as they are discovered.
Each subscription takes the QoS its publishers offer (reliable only if all of them are, transient-local
only if all of them are), as `ros2 bag record` does. The bag is written under a hidden temporary folder
and moved into place when it is finalised, so a crash never leaves a half-written bag under the name.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
from collections import Counter
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import StoragePlugin, Writer

from ..msgs.typestore import get_typestore
from .factory import can_publish_live, message_class

IGNORED_TOPICS = ("/rosout", "/parameter_events")


class BagRecorder:
    """Records `topics` (all discovered topics but /rosout and /parameter_events when None) to `out`.

    `out` ending in `.mcap` gives a bare MCAP file, anything else a rosbag2 folder (metadata.yaml + MCAP).
    Call `discover()` periodically (the recorder's own timer does, every `discover_period_s`) and `close()`
    at the end; `counts` says how many messages each topic got.
    """

    def __init__(
        self,
        node: Node,
        out: str | Path,
        topics: list[str] | None = None,
        *,
        typestore=None,
        discover_period_s: float = 0.2,
    ) -> None:
        self.node = node
        self.out = Path(out)
        if self.out.exists():
            raise FileExistsError(f"{self.out} exists already; choose another name or remove it first")
        if not self.out.parent.is_dir():
            raise FileNotFoundError(f"folder {self.out.parent} for the recording does not exist")
        self.topics = list(topics) if topics else None
        self.store = typestore or get_typestore()
        self.counts: Counter = Counter()
        self.skipped: dict[str, str] = {}
        self._lock = threading.Lock()
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.", suffix=".partial", dir=self.out.parent))
        stem = self.out.stem if self.out.suffix == ".mcap" else self.out.name
        self._bagdir = self._tmp / stem
        self._writer = Writer(self._bagdir, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self._subscriptions = {}
        self._closed = False
        self.discover()
        self._timer = node.create_timer(discover_period_s, self.discover)

    def discover(self) -> None:
        """Subscribe to the wanted topics that have appeared on the graph since the last call."""
        if self._closed:
            return
        for topic, types in self.node.get_topic_names_and_types():
            if topic in self._subscriptions or topic in self.skipped:
                continue
            if self.topics is not None and topic not in self.topics:
                continue
            if self.topics is None and topic in IGNORED_TOPICS:
                continue
            msgtype = types[0]
            if not can_publish_live(msgtype) or msgtype not in self.store.fielddefs:
                self.skipped[topic] = msgtype
                self.node.get_logger().warning(
                    f"not recording {topic}: type {msgtype} has no Python message package or definition"
                )
                continue
            qos = self._qos_for(topic)
            if qos is None:  # seen only through subscribers so far: wait for a publisher
                continue
            with self._lock:
                self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.store)
            self._subscriptions[topic] = self.node.create_subscription(
                message_class(msgtype), topic, lambda raw, t=topic: self._on_message(t, raw), qos, raw=True
            )

    def _qos_for(self, topic: str) -> QoSProfile | None:
        pubs = self.node.get_publishers_info_by_topic(topic)
        if not pubs:
            return None
        reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE for p in pubs)
        latched = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in pubs)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=100,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )

    def subscribed(self, topics: list[str]) -> bool:
        """True when every topic in `topics` has a recording subscription."""
        return all(t in self._subscriptions for t in topics)

    def _on_message(self, topic: str, raw: bytes) -> None:
        t_ns = self.node.get_clock().now().nanoseconds
        with self._lock:
            if self._closed:
                return
            self._writer.write(self._connections[topic], t_ns, raw)
            self.counts[topic] += 1

    def close(self) -> Path:
        """Stop recording, finalise the bag and move it to `out`; returns `out`."""
        with self._lock:
            if self._closed:
                return self.out
            self._closed = True
        self.node.destroy_timer(self._timer)
        for sub in self._subscriptions.values():
            self.node.destroy_subscription(sub)
        with self._lock:
            self._writer.close()
        try:
            if self.out.suffix == ".mcap":
                (mcap,) = self._bagdir.glob("*.mcap")
                mcap.replace(self.out)
            else:
                self._bagdir.replace(self.out)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)
        return self.out
