"""The managed (lifecycle) variant: configure loads the model, activate subscribes and publishes, deactivate stops
after the frame in hand, cleanup drops the model; transitions through the node's own lifecycle service too."""

from __future__ import annotations

import os
import time

import pytest
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.lifecycle import TransitionCallbackReturn
from test_ros_node import REMAPS, Camera, Listener, _ns, _overrides, checkpoint, drive  # noqa: F401 (fixtures)

from objdepth_ros.ros.lifecycle import LifecyclePerceptionNode
from objdepth_ros.ros.session import RosSession

DOMAIN = (os.getpid() + 6) % 200 + 20


def _wait(cond, what, timeout=30.0):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, what
        time.sleep(0.02)


def _call(node, srv_type, name, request):
    client = node.create_client(srv_type, name)
    assert client.wait_for_service(20.0), name
    future = client.call_async(request)
    _wait(future.done, f"no answer from {name}")
    return future.result()


def test_lifecycle_transitions_load_subscribe_stop_and_drop(checkpoint, drive, tmp_path):  # noqa: F811
    with RosSession(domain_id=DOMAIN, threads=4) as ros:
        node = LifecyclePerceptionNode(context=ros.context, cli_args=REMAPS,
                                       # reliable input: each step sends one frame just after the node subscribes,
                                       # and best effort may lose a sample sent before the reader has matched
                                       # (a clean-clone CI run on the 2-core VM lost the frame after re-activation)
                                       parameter_overrides=_overrides(checkpoint, input_reliability="reliable"))
        ros.add(node)
        camera, out = Camera(ros.node("camera")), Listener(ros.node("listener"))
        try:
            assert node.perception is None and camera.img.get_subscription_count() == 0  # unconfigured
            assert node.get_parameter("queue_size").value == 20  # parameters exist in every state
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert node.perception is not None and camera.img.get_subscription_count() == 0  # inactive
            client = ros.node("lifecycle_client")
            request = ChangeState.Request()
            request.transition.id = Transition.TRANSITION_ACTIVATE
            assert _call(client, ChangeState, "/objdepth/change_state", request).success  # as ros2 lifecycle set
            state = _call(client, GetState, "/objdepth/get_state", GetState.Request()).current_state
            assert state.label == "active"
            camera.wait_matched()
            camera.send(drive[0])
            assert _ns(out.wait("depth/image", 1)[0].header) == drive[0].stamp_ns
            assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
            _wait(lambda: camera.img.get_subscription_count() == 0, "deactivate kept the input")
            camera.send(drive[1])
            time.sleep(0.5)
            assert len(out.got["depth/image"]) == 1 and node.perception is not None  # inactive: model kept
            assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            camera.wait_matched()
            camera.send(drive[2])
            assert _ns(out.wait("depth/image", 2)[1].header) == drive[2].stamp_ns
            assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
            assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
            assert node.perception is None
        finally:
            node.close()


def test_a_bad_checkpoint_fails_configure_and_the_node_stays_unconfigured(tmp_path):
    with RosSession(domain_id=DOMAIN, threads=2) as ros:
        node = LifecyclePerceptionNode(context=ros.context, parameter_overrides=_overrides(tmp_path / "none.pt"))
        ros.add(node)
        try:
            assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
            assert node.perception is None
            client = ros.node("lifecycle_client")
            state = _call(client, GetState, "/objdepth/get_state", GetState.Request()).current_state
            assert state.label == "unconfigured"
        finally:
            node.close()


if __name__ == "__main__":
    pytest.main([__file__])
