"""Message types of the bags: mcem_msgs (from their .msg text) plus the std/sensor types used."""
from __future__ import annotations

import re
import sys
from functools import lru_cache
from importlib import import_module
from pathlib import Path
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

PACKAGE = "mcem_msgs"
#: the custom messages of the contract, in msg_defs/msg/
MCEM_TYPES = ("StateVector", "CommandVector", "Step", "Reward", "EpisodeEvent", "PolicyParams",
              "IterationStats")

#: relative topic name -> message type (the contract topics the recorder knows by default)
TOPIC_TYPES: dict[str, str] = {
    "state": "mcem_msgs/msg/StateVector",
    "command": "mcem_msgs/msg/CommandVector",
    "steps": "mcem_msgs/msg/Step",
    "reward": "mcem_msgs/msg/Reward",
    "episode": "mcem_msgs/msg/EpisodeEvent",
    "policy": "mcem_msgs/msg/PolicyParams",
    "assignments": "mcem_msgs/msg/PolicyParams",
    "stats": "mcem_msgs/msg/IterationStats",
    "imu": "sensor_msgs/msg/Imu",
    "joint_states": "sensor_msgs/msg/JointState",
}


def msg_dir() -> Path:
    """Directory of the mcem_msgs .msg files: the installed share/, else the source msg_defs/."""
    try:
        from ament_index_python.packages import get_package_share_directory  # optional: the installed share/

        share = Path(get_package_share_directory(PACKAGE)) / "msg"
        if share.is_dir():
            return share
    except Exception:  # package index not set up: try this interpreter's prefix
        pass
    prefixed = Path(sys.prefix) / "share" / PACKAGE / "msg"
    if prefixed.is_dir():
        return prefixed
    src = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
    if not src.is_dir():
        raise ValueError(f"mcem_msgs .msg files not found (tried share/{PACKAGE}/msg and {src})")
    return src


def msg_text(name: str) -> str:
    """The .msg text of ``mcem_msgs/msg/<name>``."""
    if name not in MCEM_TYPES:
        raise ValueError(f"msg type {name!r} is not one of mcem_msgs {MCEM_TYPES}")
    return (msg_dir() / f"{name}.msg").read_text("utf8")


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """A Kilted typestore with the mcem_msgs types registered (std/sensor/builtin types built in)."""
    store = get_typestore(Stores.ROS2_KILTED)
    types: dict[str, Any] = {}
    for name in MCEM_TYPES:
        types.update(get_types_from_msg(msg_text(name), f"{PACKAGE}/msg/{name}"))
    store.register(types)
    return store


def normalize_msgdef(text: str) -> str:
    """Field lines of a .msg text without comments or blank lines (for schema comparison)."""
    lines = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            lines.append(re.sub(r"\s+", " ", line))
    return "\n".join(lines)


def schema_main_part(schema_text: str) -> str:
    """The top-level definition of a ros2msg schema (before the first '====' separator)."""
    return re.split(r"^={10,}$", schema_text, maxsplit=1, flags=re.M)[0]


def python_class(msgtype: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name`` (for rclpy deserialization)."""
    parts = msgtype.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ValueError(f"msgtype {msgtype!r}: expected 'package/msg/Name'")
    try:
        return getattr(import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError) as err:
        raise ValueError(f"msgtype {msgtype!r}: no python message class installed") from err


def installed_msgdef(msgtype: str) -> str | None:
    """Normalized installed definition of an mcem_msgs type, None for other packages."""
    pkg, _, name = msgtype.partition("/msg/")
    if pkg != PACKAGE:
        return None
    if name not in MCEM_TYPES:
        return ""
    return normalize_msgdef(msg_text(name))
