"""The message types a recording of the layout is written and read with."""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from rosbags.typesys import Stores, TypesysError, get_types_from_msg, get_typestore


def typestore_with(msg_texts: dict[str, str], ros1: bool = False) -> Any:
    """ROS 2 Humble's (or, with ``ros1``, ROS 1 Noetic's) standard types plus the given
    custom definitions (and tf2_msgs/TFMessage where the store lacks it): what the
    simulator writes with, and the fallback for recordings that embed no message
    definitions (older ROS 2 sqlite3 bags)."""
    return _typestore(tuple(sorted(msg_texts.items())), ros1)


@lru_cache(maxsize=8)
def _typestore(msg_texts: tuple[tuple[str, str], ...], ros1: bool) -> Any:
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types: dict[str, Any] = {}
    for name, text in msg_texts:
        types.update(
            get_types_from_msg(text.replace("Header header", "std_msgs/Header header"), name)
        )
    if "tf2_msgs/msg/TFMessage" not in store.types:  # not in every ROS 1 store
        tf = "geometry_msgs/TransformStamped[] transforms"
        types.update(get_types_from_msg(tf, "tf2_msgs/msg/TFMessage"))
    store.register(types)
    return store


LEGACY_NAMES = {"tf/msg/tfMessage": "tf2_msgs/msg/TFMessage"}  # the same definition


@lru_cache(maxsize=64)
def standard_digest(msgtype: str, ros1: bool) -> str | None:
    """The digest of a type's standard definition: its ROS 1 MD5 sum (ROS 1 Noetic's
    definitions), or its ROS 2 RIHS01 hash (Humble's); None for a type the stores lack."""
    store = typestore_with({}, ros1)
    name = LEGACY_NAMES.get(msgtype, msgtype)
    try:
        return str(store.generate_msgdef(name)[1] if ros1 else store.hash_rihs01(name))
    except (TypesysError, KeyError):
        return None
