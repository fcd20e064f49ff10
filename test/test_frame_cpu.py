"""CpuSample: where a frame's wall time went (objdepth_ros.ros.frame_cpu)."""

import sys
import threading
import time

import pytest

from objdepth_ros.ros.frame_cpu import CpuSample


def _spin(seconds: float) -> None:
    """Keep this thread on the CPU until it has used `seconds` of its own CPU time."""
    start = time.thread_time()
    while time.thread_time() - start < seconds:
        continue


def test_sleeping_is_off_the_cpu_and_working_is_on_it():
    before = CpuSample.take()
    time.sleep(0.05)
    slept = before.until(CpuSample.take())
    assert slept["thread_cpu_ms"] < 25.0  # 50 ms of sleep costs (almost) no CPU time

    before = CpuSample.take()
    _spin(0.03)  # 30 ms of this thread's own CPU time
    worked = before.until(CpuSample.take())
    assert worked["thread_cpu_ms"] >= 30.0
    assert worked["process_cpu_ms"] >= worked["thread_cpu_ms"] - 0.2


def test_the_thread_counts_only_its_own_cpu_time():
    done = threading.Event()

    def busy():
        _spin(0.1)
        done.set()

    before = CpuSample.take()
    threading.Thread(target=busy).start()
    assert done.wait(30.0)
    spent = before.until(CpuSample.take())
    assert spent["thread_cpu_ms"] < 25.0  # this thread only waited
    assert spent["process_cpu_ms"] >= 100.0 - 0.2  # the other thread's 100 ms are the process's


@pytest.mark.skipif(sys.platform != "linux", reason="getrusage(RUSAGE_THREAD) and /proc/stat are Linux")
def test_linux_gives_switches_faults_and_the_machines_steal_time():
    before = CpuSample.take()
    time.sleep(0.01)  # a sleep gives the CPU up: at least one voluntary switch
    got = before.until(CpuSample.take())
    assert got["voluntary_switches"] >= 1
    assert got["involuntary_switches"] >= 0 and got["minor_faults"] >= 0 and got["major_faults"] >= 0
    assert got["steal_ms"] >= 0 and got["iowait_ms"] >= 0
