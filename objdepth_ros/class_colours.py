"""One colour per object class, shared by the pictures (`viz`) and the RViz markers (`msgs.builders`), so a
class looks the same in a rendered panel and in RViz / Foxglove.

Colours are RGB, 0-255. Unknown classes get a stable colour from a hash of the name.
"""

from __future__ import annotations

import zlib

CLASS_COLOURS: dict[str, tuple[int, int, int]] = {
    "Car": (255, 140, 0),
    "Van": (255, 215, 0),
    "Truck": (200, 90, 255),
    "Pedestrian": (0, 190, 255),
    "Person_sitting": (0, 120, 255),
    "Cyclist": (60, 220, 60),
    "Tram": (255, 90, 160),
    "Misc": (170, 170, 170),
}


def class_colour(name: str) -> tuple[int, int, int]:
    """Fixed RGB colour (0-255) of a class; unknown classes get a stable colour from a hash of the name."""
    if name in CLASS_COLOURS:
        return CLASS_COLOURS[name]
    h = zlib.crc32(name.encode())
    return (80 + h % 176, 80 + (h >> 8) % 176, 80 + (h >> 16) % 176)


def class_colour_unit(name: str) -> tuple[float, float, float]:
    """The same colour as (r, g, b) in [0, 1] (std_msgs/ColorRGBA)."""
    return tuple(c / 255.0 for c in class_colour(name))  # type: ignore[return-value]
