"""The `objdepth_node` and `objdepth_lifecycle_node` console scripts: parse the ROS arguments, start the node
in a `RosSession` and run its worker in the main thread until Ctrl-C / SIGTERM.

Imports nothing heavy at module load: OpenMP's wait policy must be set before torch is imported, and
`objdepth` imports this module for `raise_interrupt`. (`python -m objdepth_ros.ros.main [--lifecycle]
--ros-args ...` runs the node without the console scripts installed.)
"""

from __future__ import annotations

import gc
import os
import signal
import sys


def raise_interrupt(signum, frame) -> None:
    """Signal handler: turn SIGTERM into KeyboardInterrupt (the clean-shutdown path)."""
    raise KeyboardInterrupt


OMP_WAIT_POLICY = "PASSIVE"


def _passive_openmp() -> str | None:
    """Make OpenMP wait passively unless the environment says otherwise; a warning if it is too late for that."""
    if "torch" not in sys.modules:
        os.environ.setdefault("OMP_WAIT_POLICY", OMP_WAIT_POLICY)
        return None
    if os.environ.get("OMP_WAIT_POLICY", "").upper() != OMP_WAIT_POLICY:
        return ("torch was imported before objdepth_node could set OMP_WAIT_POLICY=PASSIVE: under CPU load frames may "
                "take seconds (set OMP_WAIT_POLICY=PASSIVE in the environment)")
    return None


def node_main(argv: list[str] | None = None, *, lifecycle: bool = False) -> int:
    """The `objdepth_node` console script: `objdepth_node --ros-args --params-file config/objdepth_node.yaml`.

    With `lifecycle` (the `objdepth_lifecycle_node` script) the node is a managed node that starts
    unconfigured (`ros2 lifecycle set /objdepth configure`, then `activate`; ros.lifecycle).
    """
    omp_warning = _passive_openmp()
    from ..model.checkpoint import CheckpointError
    from .session import RosSession

    if lifecycle:
        from .lifecycle import LifecyclePerceptionNode as NodeClass
    else:
        from .node import PerceptionNode as NodeClass

    args = sys.argv[1:] if argv is None else argv
    own = args[: args.index("--ros-args")] if "--ros-args" in args else args
    if "-h" in own or "--help" in own:
        from .params import PARAMS

        print("usage: objdepth_node --ros-args [--params-file config/objdepth_node.yaml] [-p NAME:=VALUE ...]\n"
              "                     [-r image:=/camera/image_raw] [-r camera_info:=/camera/camera_info]\n\n"
              "The objdepth ROS 2 node (docs/node.md). Inputs: 'image' and 'camera_info' (relative names: remap "
              "them with -r).\nParameters (default: meaning; [live] ones change with ros2 param set):")
        for p in PARAMS:
            print(f"  {p.name} ({p.default!r}){' [live]' if p.live else ''}: {p.description}")
        return 0
    signal.signal(signal.SIGTERM, raise_interrupt)
    with RosSession([sys.argv[0], *args], threads=2) as ros:
        try:
            node = NodeClass(context=ros.context, worker_thread=False)
        except (CheckpointError, FileNotFoundError, FileExistsError, ValueError, RuntimeError) as exc:
            print(f"objdepth_node: {exc}", file=sys.stderr)
            return 2
        ros.add(node)
        # What is loaded now (torch, rclpy, the networks: ~10^6 objects) stays for the process's life: out of the
        # collector's generations, a full collection no longer walks it (gen-2 pauses of 0.1-0.3 s under load
        # were seen in the soak). Only here: a process that makes several nodes (tests) must not freeze garbage.
        gc.collect()
        gc.freeze()
        if omp_warning:
            node.get_logger().warning(omp_warning)
        node.get_logger().info(f"OpenMP wait policy {os.environ.get('OMP_WAIT_POLICY', 'default (active)')}")

        def finish_frame_then_stop(signum, frame) -> None:  # Ctrl-C never cuts a frame (or its recording) in two
            node.get_logger().info("shutting down")
            node.stop()

        signal.signal(signal.SIGINT, finish_frame_then_stop)
        signal.signal(signal.SIGTERM, finish_frame_then_stop)
        try:
            node.run()  # inference in the main thread (see ros.node)
        finally:
            node.close()
    return 0


def lifecycle_main(argv: list[str] | None = None) -> int:
    """The `objdepth_lifecycle_node` console script (see `node_main`)."""
    return node_main(argv, lifecycle=True)


if __name__ == "__main__":  # python -m objdepth_ros.ros.main [--lifecycle] --ros-args ...
    if sys.argv[1:2] == ["--lifecycle"]:
        sys.exit(lifecycle_main(sys.argv[2:]))
    sys.exit(node_main())
