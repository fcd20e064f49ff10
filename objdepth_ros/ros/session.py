"""An rclpy context with its own executor thread, shut down cleanly (no 'terminate called' at exit).

The commands (play, record, the node) and the tests all need the same thing: init a context (optionally
on a given domain, with `--ros-args`), create nodes, spin them in the background while the main thread
does the work, and on exit stop the executor, join its thread and destroy the nodes before shutting the
context down, in that order.
"""

from __future__ import annotations

import threading

import rclpy
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


class RosSession:
    """Context manager: `with RosSession(args) as ros: node = ros.node('name')`.

    `signal_handlers=False` leaves SIGINT to Python (tests; commands that catch KeyboardInterrupt).
    `threads` > 1 uses a MultiThreadedExecutor so slow callbacks do not hold up others.
    """

    def __init__(
        self,
        args: list[str] | None = None,
        *,
        domain_id: int | None = None,
        signal_handlers: bool = False,
        threads: int = 2,
    ) -> None:
        self.context = rclpy.Context()
        options = SignalHandlerOptions.ALL if signal_handlers else SignalHandlerOptions.NO
        rclpy.init(args=args, context=self.context, domain_id=domain_id, signal_handler_options=options)
        if threads > 1:
            self.executor = MultiThreadedExecutor(num_threads=threads, context=self.context)
        else:
            self.executor = SingleThreadedExecutor(context=self.context)
        self._nodes: list[Node] = []
        self._closing = False
        self._thread = threading.Thread(target=self._spin, name="rclpy-executor", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # noqa: BLE001 - nodes removed or context shut down under the executor while closing
            if not self._closing and self.context.ok():
                raise

    def node(self, name: str, **kwargs) -> Node:
        """A node in this context, spun by the session's executor."""
        node = Node(name, context=self.context, **kwargs)
        self.add(node)
        return node

    def add(self, node: Node) -> Node:
        """Spin a node built elsewhere (it must use this session's `context`)."""
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self) -> None:
        self._closing = True
        for node in self._nodes:  # no new callbacks on nodes about to be destroyed
            self.executor.remove_node(node)
        self.executor.shutdown(timeout_sec=2.0)
        self._thread.join(timeout=5.0)
        for node in self._nodes:
            node.destroy_node()
        self._nodes.clear()
        if self.context.ok():
            rclpy.shutdown(context=self.context)

    def __enter__(self) -> RosSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
