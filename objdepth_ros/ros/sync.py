"""Pairing of images with their CameraInfo by stamp, without message_filters (no pip wheel exists).

Drivers and the bag schema stamp an image and its CameraInfo identically, so an exact stamp match is the
normal case and pairs at once, in either arrival order. Drivers that stamp the two a little apart are paired
with the nearest CameraInfo within `slop_ns`, decided as soon as no better partner can come: once a
CameraInfo stamped at or after the image has arrived (each topic arrives in stamp order), so an image never
takes the previous frame's CameraInfo while its own is still on the way. Both caches are bounded, so memory
stays flat when one topic stops; counters say what was dropped and why. No rclpy here: payloads are opaque.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Pair:
    """An image and the CameraInfo paired with it; `info_stamp_ns` differs from `stamp_ns` by <= slop."""

    stamp_ns: int
    image: Any
    info: Any
    info_stamp_ns: int

    @property
    def exact(self) -> bool:
        return self.info_stamp_ns == self.stamp_ns


@dataclass
class PairCounters:
    """What happened to the messages so far (for logs and the node's status)."""

    images: int = 0
    infos: int = 0
    paired_exact: int = 0
    paired_slop: int = 0
    images_unpaired: int = 0  # evicted from the waiting cache without a CameraInfo within the slop
    infos_unused: int = 0  # evicted from the cache without ever being paired
    duplicate_images: int = 0  # a second image with a stamp already waiting: the older one is replaced

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class _Info:
    msg: Any
    used: bool = False


@dataclass
class StampPairer:
    """Pairs images with CameraInfo messages by stamp (integer nanoseconds).

    `add_image` / `add_info` return the pairs that the new message completes (oldest image first).
    `max_images` bounds the images waiting for a CameraInfo, `max_infos` the CameraInfos kept for
    later images; the oldest stamp is evicted first and counted.
    """

    slop_ns: int = 5_000_000
    max_images: int = 10
    max_infos: int = 50
    counters: PairCounters = field(default_factory=PairCounters)

    def __post_init__(self) -> None:
        if self.slop_ns < 0:
            raise ValueError(f"slop_ns must be >= 0 nanoseconds, got {self.slop_ns}")
        if self.max_images < 1 or self.max_infos < 1:
            raise ValueError(
                f"max_images and max_infos must be >= 1, got {self.max_images} and {self.max_infos}"
            )
        self._images: dict[int, Any] = {}
        self._infos: dict[int, _Info] = {}

    @property
    def waiting_images(self) -> int:
        return len(self._images)

    def reset(self) -> None:
        """Forget everything cached (the counters stay): used when time jumps backwards."""
        self._images.clear()
        self._infos.clear()

    def add_image(self, stamp_ns: int, image: Any) -> list[Pair]:
        self.counters.images += 1
        stamp_ns = int(stamp_ns)
        if stamp_ns in self._infos:
            return [self._pair(stamp_ns, image, stamp_ns)]
        if self._infos and max(self._infos) >= stamp_ns:
            best = self._nearest_info(stamp_ns)
            if best is not None:
                return [self._pair(stamp_ns, image, best)]
        if stamp_ns in self._images:
            self.counters.duplicate_images += 1
        self._images[stamp_ns] = image
        while len(self._images) > self.max_images:
            del self._images[min(self._images)]
            self.counters.images_unpaired += 1
        return []

    def add_info(self, stamp_ns: int, info: Any) -> list[Pair]:
        self.counters.infos += 1
        stamp_ns = int(stamp_ns)
        old = self._infos.pop(stamp_ns, None)
        if old is not None and not old.used:
            self.counters.infos_unused += 1
        self._infos[stamp_ns] = _Info(info)
        while len(self._infos) > self.max_infos:
            oldest = min(self._infos)
            if not self._infos.pop(oldest).used:
                self.counters.infos_unused += 1
        pairs = []
        # images up to this stamp now know every candidate they can get; later images may still get their own
        for s in sorted(s for s in self._images if s <= stamp_ns):
            best = self._nearest_info(s)
            if best is not None:
                pairs.append(self._pair(s, self._images.pop(s), best))
        return pairs

    def _nearest_info(self, stamp_ns: int) -> int | None:
        if stamp_ns in self._infos:
            return stamp_ns
        best = min(self._infos, key=lambda s: (abs(s - stamp_ns), s), default=None)
        if best is None or abs(best - stamp_ns) > self.slop_ns:
            return None
        return best

    def _pair(self, stamp_ns: int, image: Any, info_stamp_ns: int) -> Pair:
        entry = self._infos[info_stamp_ns]
        entry.used = True
        if info_stamp_ns == stamp_ns:
            self.counters.paired_exact += 1
        else:
            self.counters.paired_slop += 1
        return Pair(stamp_ns, image, entry.msg, info_stamp_ns)
