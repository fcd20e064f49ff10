"""rclpy message classes for the shared builders in `msgs.builders`, so live topics and bags carry the same content.

`RclpyFactory` plugs into `msgs.builders.MessageBuilder`: it finds the rclpy class of a type name by import
and hands byte arrays over as `array.array('B')`, the one form the generated setters take without checking
every element (a `bytes` image of 640x192 would be checked value by value, tens of milliseconds).
Types without a pip wheel (vision_msgs, tf2_msgs) cannot be published live; asking for one raises
`LiveTypeUnavailableError`, which says so and points to recording them into a bag instead.
"""

from __future__ import annotations

import array
import importlib
from functools import cache

import numpy as np

from ..msgs.builders import ClassLookupFactory, MessageBuilder

# Message packages that rosbags can write into bags but that have no rclpy wheel for pip installs.
NO_WHEEL_PACKAGES = ("vision_msgs", "tf2_msgs")


class LiveTypeUnavailableError(LookupError):
    """A message type that rclpy cannot publish here because its Python package is not installed."""


@cache
def message_class(msgtype: str) -> type:
    """The rclpy class of 'pkg/msg/Name' (e.g. 'sensor_msgs/msg/Image')."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type {msgtype!r} is not of the form 'package/msg/Name'")
    pkg, sub, name = parts
    try:
        module = importlib.import_module(f"{pkg}.{sub}")
    except ImportError as exc:
        hint = (
            " (no pip wheel exists for it: it cannot be published live from this install; the node writes it "
            "into its MCAP recording instead)"
            if pkg in NO_WHEEL_PACKAGES
            else f" (install its Python package, e.g. ros-jazzy-{pkg.replace('_', '-')})"
        )
        raise LiveTypeUnavailableError(f"{msgtype}: Python package {pkg!r} is not installed{hint}") from exc
    try:
        return getattr(module, name)
    except AttributeError as exc:
        raise LiveTypeUnavailableError(f"{msgtype}: package {pkg!r} has no message {name!r}") from exc


def can_publish_live(msgtype: str) -> bool:
    """True when rclpy can build and publish `msgtype` in this install."""
    try:
        message_class(msgtype)
    except (LiveTypeUnavailableError, ValueError):
        return False
    return True


class RclpyFactory(ClassLookupFactory):
    """`MessageFactory` for rclpy messages (see module docstring)."""

    def __init__(self) -> None:
        super().__init__(message_class)

    def uint8_array(self, data: np.ndarray) -> array.array:
        out = array.array("B")
        out.frombytes(np.ascontiguousarray(data, dtype=np.uint8).tobytes())
        return out


def rclpy_builder() -> MessageBuilder:
    """A `MessageBuilder` that makes rclpy messages."""
    return MessageBuilder(RclpyFactory())
