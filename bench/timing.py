"""The benches' one timing helper: wall and CPU seconds per named variant, and interleaved rounds.

Interleaving (round i of every variant, then round i + 1) makes machine load hit all variants alike, so
the ratios within one run are the figures to compare. The bench scripts import it as `from timing import
...`: Python puts a script's own folder (bench/) first on sys.path.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager


class Timings:
    """Wall and CPU seconds of each timed call, by variant name."""

    def __init__(self, names: Iterable[str] = ()) -> None:
        self.wall: dict[str, list[float]] = {n: [] for n in names}
        self.cpu: dict[str, list[float]] = {n: [] for n in self.wall}

    @contextmanager
    def time(self, name: str, sync: Callable[[], None] | None = None) -> Iterator[None]:
        """Time the block under `name` (`sync`, e.g. torch.cuda.synchronize, before and after it)."""
        if sync is not None:
            sync()
        w, c = time.perf_counter(), time.process_time()
        yield
        if sync is not None:
            sync()
        self.wall.setdefault(name, []).append(time.perf_counter() - w)
        self.cpu.setdefault(name, []).append(time.process_time() - c)

    def total(self, name: str) -> float:
        return sum(self.wall[name])

    def cpu_total(self, name: str) -> float:
        return sum(self.cpu[name])

    def median(self, name: str) -> float:
        return statistics.median(self.wall[name])

    def min(self, name: str) -> float:
        return min(self.wall[name])


def timed(fn: Callable[[], object]) -> float:
    """Wall seconds of one call."""
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def interleaved(variants: dict[str, Callable[[int], object]], rounds: int, *, warmup: int = 0,
                sync: Callable[[], None] | None = None, prepare: Callable[[str, int], object] | None = None,
                after_round: Callable[[int], None] | None = None) -> Timings:
    """Run every variant once per round, in turn, for `warmup + rounds` rounds; the timings of the last
    `rounds`. A variant is called with the round index, or with `prepare(name, round)`'s result when
    `prepare` is given (prepared outside the timed part, e.g. a batch)."""
    t = Timings(variants)
    for i in range(warmup + rounds):
        for name, fn in variants.items():
            arg = prepare(name, i) if prepare is not None else i
            if i < warmup:
                fn(arg)
                continue
            with t.time(name, sync):
                fn(arg)
        if after_round is not None:
            after_round(i)
    return t
