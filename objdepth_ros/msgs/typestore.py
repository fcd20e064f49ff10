"""The rosbags type store for ROS 2 Jazzy, extended with the vision_msgs definitions shipped in the package.

rosbags knows the common ROS 2 message packages but not vision_msgs (which also has no pip wheel), so the
4.1.1 `.msg` files ship in `msgs/vision_msgs/msg/` and are registered here. Bags written with this store
embed the full definitions, so any ROS 2 tool can decode them without this project.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg
from rosbags.typesys import get_typestore as _rosbags_typestore
from rosbags.typesys.store import Typestore

MSG_DIR = Path(__file__).resolve().parent


@lru_cache(maxsize=1)
def get_typestore() -> Typestore:
    """Jazzy type store plus every message package under `msgs/` (built once, then shared)."""
    store = _rosbags_typestore(Stores.ROS2_JAZZY)
    extra: dict = {}
    for msg_file in sorted(MSG_DIR.glob("*/msg/*.msg")):
        package = msg_file.parent.parent.name
        extra.update(get_types_from_msg(msg_file.read_text(), f"{package}/msg/{msg_file.stem}"))
    if not extra:
        raise FileNotFoundError(f"no .msg files under {MSG_DIR}: the package install is incomplete; reinstall it")
    store.register(extra)
    return store
