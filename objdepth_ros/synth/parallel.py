"""Rendering a drive's frames in worker processes, handed back in frame order.

The renderer is single-threaded NumPy, so a second core helps only as a second process. That is safe for
the bytes: `SynthWorld.render(k)` is a pure function of the world built in its constructor (no random
numbers are drawn per frame, nothing is cached between frames), so every process renders frame k the same.
The workers share the caller's world (inherited by fork where the platform has it, pickled otherwise), the
caller receives the frames in order, and only a few are in flight at a time, so memory stays flat however
slowly the consumer (the bag writer) takes them.
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..records import Frame
    from .world import SynthWorld

_world: SynthWorld | None = None  # the drive a worker process renders, set by `_start`


def available_cores() -> int:
    """Cores this process may run on (its affinity mask where the platform has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def auto_workers() -> int:
    """The default number of render processes: two where two cores are available, else one (in-process).

    Two uses the project's 2-core machines fully without claiming every core of a bigger, shared one (each
    worker holds its own copy of the frame temporaries); pass more explicitly there. The main process's
    writing takes about a sixth of a frame's rendering time, so it stays ahead of a few more workers.
    """
    return min(2, available_cores())


def _start(world: SynthWorld) -> None:
    global _world
    import torch

    torch.set_num_threads(1)  # one core per worker process; no intra-op pool competing with the other workers
    _world = world


def _render(k: int) -> Frame:
    assert _world is not None, "worker not initialised"
    return _world.render(k)


def render_in_workers(world: SynthWorld, workers: int, in_flight: int = 2) -> Iterator[Frame]:
    """Frames 0 .. len(world) - 1 of `world`, rendered by `workers` processes, yielded in order.

    At most `in_flight` frames per worker are rendered ahead of the consumer. Closing the generator early
    cancels the frames not started, waits for the few being rendered and stops the workers. A
    `multiprocessing.Pool` would terminate them instead, and its terminate can hang for good when its task
    thread is mid-send (it did once in CI, in test_closing_a_parallel_drive_early_stops_its_workers).
    """
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
    context = multiprocessing.get_context(method)
    with ProcessPoolExecutor(workers, mp_context=context, initializer=_start, initargs=(world,)) as pool:
        pending: deque[Future] = deque()
        try:
            for k in range(len(world)):
                pending.append(pool.submit(_render, k))
                if len(pending) >= in_flight * workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for future in pending:
                future.cancel()
