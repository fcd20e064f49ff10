"""DepthNet, PoseNet and ObjectNet at the same time, each on its share of the cores (perception.parallel_networks).

Why: where one network does not use two cores well (PyTorch's kernels on a 2-core AVX2 EPYC gain 1.1-1.5x
from the second thread), two networks side by side on one core each finish sooner than one after the other
on both, and a one-thread network has no thread pool to wake or spin. A frame's networks are independent
(PoseNet needs only the previous frame's image), so they run in `lanes`: worker threads that each run
their networks in turn with their own intra-op thread count, while PyTorch, ONNX Runtime and OpenVINO
release the GIL inside the network. Each network computes what it computes one after the other: the
outputs are the same.

The lanes: DepthNet then PoseNet on one, ObjectNet on the other; without ObjectNet, DepthNet on one and
PoseNet on the other. Their loads are uneven (DepthNet ~2x PoseNet), so where a runtime uses the second
thread well (ONNX Runtime and OpenVINO there: 1.6-1.8x) side by side can lose: `auto` measures it
(docs/node.md, "Networks side by side and int8").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import torch

PARALLEL_CHOICES = ("auto", "on", "off")


@dataclass(frozen=True)
class LanePlan:
    """Which networks each lane runs (in order), and with how many intra-op threads."""

    lanes: tuple[tuple[str, ...], ...]
    threads: tuple[int, ...]

    def network_threads(self) -> dict[str, int]:
        """Intra-op threads of each network: the threads of its lane."""
        return {name: n for lane, n in zip(self.lanes, self.threads) for name in lane}


def plan_lanes(threads: int, objects: bool) -> LanePlan:
    """Two lanes sharing `threads` (the first gets the odd one; each at least one thread)."""
    lanes = (("depth", "pose"), ("objects",)) if objects else (("depth",), ("pose",))
    first = max(1, threads - threads // 2)
    return LanePlan(lanes, (first, max(1, threads - first)))


def resolve_parallel(mode: str, device: torch.device, threads: int) -> tuple[bool | None, str]:
    """Whether the networks run in lanes, and why; None: time both at start-up (runtime.backend_select).
    `auto` is off on a GPU (one network at a time already fills it) and with 1 thread, and timed on a CPU
    with more: side by side wins where a network scales poorly with threads (PyTorch here) and can lose
    where it scales well (OpenVINO int8 here: docs/node.md, "Networks side by side and int8")."""
    if mode not in PARALLEL_CHOICES:
        raise ValueError(f"parallel_networks must be one of {PARALLEL_CHOICES}, got {mode!r}")
    if mode != "auto":
        return mode == "on", "as configured"
    if device.type != "cpu":
        return False, f"auto: the networks run on {device}"
    if threads < 2:
        return False, "auto: 1 thread (nothing to share)"
    return None, f"auto: {threads} threads on the CPU, timed at start-up"


def set_own_threads(n: int) -> None:
    """This thread's intra-op thread count (call it in the thread; the caller of a new thread that does so
    puts its own count back afterwards: see Lanes)."""
    torch.get_num_threads()  # PyTorch sets a thread's OpenMP count on its first use: let it happen first,
    torch.set_num_threads(n)  # then this thread's own count (OpenMP and MKL keep one per thread)


class Lanes:
    """One worker thread per lane, its PyTorch intra-op threads set once when it starts.

    torch.set_num_threads in a worker also changes the count that threads started later take on their
    first use, so the creating thread's count is put back once the workers have theirs.
    """

    def __init__(self, plan: LanePlan) -> None:
        self.plan = plan
        own = torch.get_num_threads()
        self._workers = [ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"objdepth_lane{i}")
                         for i in range(len(plan.lanes))]
        for worker, n in zip(self._workers, plan.threads):
            worker.submit(set_own_threads, n).result()
        torch.set_num_threads(own)

    def run(self, jobs: dict[str, Callable[[], Any]], timings: dict[str, float]) -> dict[str, Any]:
        """Each job's result by name, the jobs of a lane in its order (a name without a job is skipped);
        `timings[name]` gets each job's milliseconds in its lane. A job's exception is raised here."""

        def lane(names: tuple[str, ...]) -> dict[str, tuple[Any, float]]:
            out = {}
            for name in names:
                if name in jobs:
                    t0 = time.perf_counter()
                    out[name] = (jobs[name](), (time.perf_counter() - t0) * 1e3)
            return out

        unplanned = set(jobs) - {name for names in self.plan.lanes for name in names}
        if unplanned:
            raise ValueError(f"no lane runs {sorted(unplanned)} (lanes {self.plan.lanes})")
        futures = [w.submit(lane, names) for w, names in zip(self._workers, self.plan.lanes)]
        results: dict[str, Any] = {}
        for future in futures:
            for name, (value, ms) in future.result().items():
                results[name] = value
                timings[name] = ms
        return results

    def close(self) -> None:
        for worker in self._workers:
            worker.shutdown(wait=False)
