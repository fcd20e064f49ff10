"""Where a slow frame's wall time went: on the CPU, preempted, or taken by the hypervisor.

A frame that takes seconds instead of 300 ms can be slow work (the worker thread was on a CPU the whole
time), a wait (it was off the CPU: preempted by other runnable threads, or waiting for its intra-op
partner), or a virtual machine's host running something else (steal time). `CpuSample.take()` at the
start and end of a frame tells these apart, cheaply enough for every frame (~20 us: two clock reads, one
getrusage, one line of /proc/stat):

- `thread_cpu_ms`: the calling thread's own CPU time;
- `process_cpu_ms`: every thread of the process (intra-op workers, fine-tuning, DDS);
- `involuntary_switches` / `voluntary_switches`: the calling thread was preempted / gave the CPU up
  (waited on a lock, a futex, I/O);
- `minor_faults` / `major_faults`: the calling thread's page faults (major: read from disk);
- `steal_ms` / `iowait_ms`: the whole machine's steal and I/O-wait time over the frame, summed over its
  CPUs (Linux /proc/stat; absent elsewhere).
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass

_TICK_MS = 1e3 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 10.0
_RUSAGE_THREAD = getattr(resource, "RUSAGE_THREAD", None)  # Linux


def _machine_ticks() -> tuple[int, int] | None:
    """(steal, iowait) of the aggregate "cpu" line of /proc/stat, in clock ticks; None where it is absent."""
    try:
        with open("/proc/stat", "rb") as fh:
            fields = fh.readline().split()
        return int(fields[8]), int(fields[5])
    except (OSError, IndexError, ValueError):
        return None


@dataclass(frozen=True)
class CpuSample:
    """One moment's CPU counters of the calling thread, its process and the machine."""

    thread_s: float
    process_s: float
    usage: resource.struct_rusage | None
    machine: tuple[int, int] | None

    @classmethod
    def take(cls) -> CpuSample:
        usage = resource.getrusage(_RUSAGE_THREAD) if _RUSAGE_THREAD is not None else None
        return cls(time.thread_time(), time.process_time(), usage, _machine_ticks())

    def until(self, later: CpuSample) -> dict[str, float]:
        """The counters from this sample to `later` (taken on the same thread), by name (module docstring)."""
        out = {"thread_cpu_ms": round((later.thread_s - self.thread_s) * 1e3, 1),
               "process_cpu_ms": round((later.process_s - self.process_s) * 1e3, 1)}
        if self.usage is not None and later.usage is not None:
            out.update(involuntary_switches=later.usage.ru_nivcsw - self.usage.ru_nivcsw,
                       voluntary_switches=later.usage.ru_nvcsw - self.usage.ru_nvcsw,
                       minor_faults=later.usage.ru_minflt - self.usage.ru_minflt,
                       major_faults=later.usage.ru_majflt - self.usage.ru_majflt)
        if self.machine is not None and later.machine is not None:
            out.update(steal_ms=round((later.machine[0] - self.machine[0]) * _TICK_MS, 1),
                       iowait_ms=round((later.machine[1] - self.machine[1]) * _TICK_MS, 1))
        return out
