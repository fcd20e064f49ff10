"""The objdepth node as a managed (lifecycle) node: `objdepth_lifecycle_node`, driven by `ros2 lifecycle set`.

Same parameters, inputs, outputs and behaviour as `ros.node.PerceptionNode` (both are `PerceptionCore`); the
steps happen on the transitions instead of at construction:

    unconfigured --configure--> inactive     parameters read, the model loaded and warmed up, the recorder
                                             opened, the mount set up (a bad checkpoint fails the transition,
                                             the node stays unconfigured and says why)
    inactive     --activate-->  active       outputs created, inputs subscribed, status and input-check timers
    active       --deactivate-> inactive     after the frame in hand: inputs, outputs and timers destroyed,
                                             waiting frames dropped; the model stays loaded
    inactive     --cleanup-->   unconfigured fine-tuning stopped (its last weights saved), recording finalised,
                                             the model dropped
    any          --shutdown-->  finalized    deactivate + cleanup

Parameters are declared at construction, so `ros2 param set` works in every state (live ones apply from the
next frame; read-only ones stay read-only: change them by restarting the node with other values).
"""

from __future__ import annotations

from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from ..model.checkpoint import CheckpointError
from ..runtime.perception import Perception
from .node import PerceptionCore
from .params import NODE_NAME


class LifecyclePerceptionNode(PerceptionCore, LifecycleNode):
    """See the module docstring. `perception` replaces the checkpoint's pipeline (tests)."""

    def __init__(self, perception: Perception | None = None, *, worker_thread: bool = True, **node_kwargs) -> None:
        LifecycleNode.__init__(self, NODE_NAME, **node_kwargs)
        self._setup()
        self._given = perception
        self._worker_thread = worker_thread

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._configure(self._given)
        except (CheckpointError, OSError, ValueError, RuntimeError) as exc:
            self.get_logger().error(f"configure failed: {exc}")
            self._cleanup()
            return TransitionCallbackReturn.FAILURE
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._activate(self._worker_thread)
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._deactivate()
        self._cleanup()
        return TransitionCallbackReturn.SUCCESS
