"""The common interfaces of real robots, read and written by field path (the config-only driver).

A *field path* names one number in a message by its ROS field names, as ``ros2 topic echo``
prints them: ``position[hinge]`` (a JointState array indexed by joint name — the order of
``name[]`` may change between messages, so it is looked up in every message), ``data[3]``
(an array by index), ``pose.pose.position.x``, ``twist.twist.angular.z``, and for a quaternion
its components ``orientation.x`` ... ``orientation.w`` or its angles ``orientation.roll`` /
``pitch`` / ``yaw`` (radians, ZYX). A path is checked against the message type when the driver
is configured; joint names can only be checked on a real message (:class:`FieldMissing`).

Commands go out as ``std_msgs/Float64MultiArray`` (one value per output, the forward command
controllers), ``geometry_msgs/Twist`` or ``TwistStamped`` (each output to a field such as
``linear.x``), or a one-point ``trajectory_msgs/JointTrajectory`` (by joint name).
"""
from __future__ import annotations

import importlib
import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from geometry_msgs.msg import Twist
from trajectory_msgs.msg import JointTrajectoryPoint

from mcem_ros.interfaces.msgs import set_stamp, stamp_ns

#: the message types a state source may have, as the config names them
SOURCE_TYPES = ("sensor_msgs/msg/JointState", "sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry",
                "std_msgs/msg/Float64MultiArray", "geometry_msgs/msg/PoseStamped",
                "geometry_msgs/msg/TwistStamped")
#: the message types a command may have
COMMAND_TYPES = ("std_msgs/msg/Float64MultiArray", "geometry_msgs/msg/Twist",
                 "geometry_msgs/msg/TwistStamped", "trajectory_msgs/msg/JointTrajectory")
#: the service types a reset may call
RESET_TYPES = ("std_srvs/srv/Empty", "std_srvs/srv/Trigger", "mcem_msgs/srv/ResetEpisode")
#: the fields of a one-point JointTrajectory that a command may fill
TRAJECTORY_FIELDS = ("positions", "velocities", "accelerations", "effort")
#: angles a quaternion field offers besides x, y, z, w
EULER = ("roll", "pitch", "yaw")
#: a JointState array indexed by joint name
JOINT_ARRAYS = ("position", "velocity", "effort")

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[([^\[\]]+)\])?$")


class FieldMissing(ValueError):
    """A field path that a received message does not have (a joint not in name[], a short array)."""


def message_class(where: str, name: Any, allowed: Sequence[str], kind: str = "msg") -> Any:
    """The class of ``pkg/msg/Type`` (``pkg/Type`` too; ``kind`` 'srv' for a service), one of
    ``allowed``; ValueError naming ``where`` otherwise."""
    text = str(name).strip()
    parts = text.split("/")
    full = f"{parts[0]}/{kind}/{parts[1]}" if len(parts) == 2 else text
    if full not in allowed:
        raise ValueError(f"{where} = {name!r}: allowed: {', '.join(allowed)}")
    pkg, _, cls = full.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), cls)


def type_name(cls: Any) -> str:
    """'pkg/msg/Type' of a message class, 'pkg/srv/Type' of a service class."""
    pkg, kind = (cls.__module__.split(".") + ["msg"])[:2]
    return f"{pkg}/{kind}/{cls.__name__}"


def euler(q: Any) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of a geometry_msgs Quaternion (ZYX convention)."""
    x, y, z, w = q.x, q.y, q.z, q.w
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def _is_quaternion(obj: Any) -> bool:
    return type(obj).__name__ == "Quaternion" and hasattr(obj, "w")


def _is_sequence(obj: Any) -> bool:
    return hasattr(obj, "__len__") and not isinstance(obj, (str, bytes))


@dataclass(frozen=True)
class FieldPath:
    """One number of a message, by field path; :meth:`read` gives it from a message."""

    text: str
    steps: tuple[tuple[str, Any], ...]  #: ('attr', name) | ('index', i) | ('joint', name) | ('euler', k)

    def read(self, msg: Any) -> float:
        obj = msg
        for kind, key in self.steps:
            if kind == "attr":
                obj = getattr(obj, key)
            elif kind == "euler":
                obj = euler(obj)[EULER.index(key)]
            elif kind == "index":
                if key >= len(obj):
                    raise FieldMissing(f"'{self.text}': the message has {len(obj)} value(s) there")
                obj = obj[key]
            else:  # a joint: its place in this message's name[]
                names = list(msg.name)
                if key not in names:
                    raise FieldMissing(f"'{self.text}': no joint '{key}' in name[] (the message has: "
                                       f"{', '.join(names) or 'no names'})")
                i = names.index(key)
                if i >= len(obj):
                    raise FieldMissing(f"'{self.text}': {len(obj)} value(s) for {len(names)} joint names")
                obj = obj[i]
        return float(obj)


def field_path(where: str, text: Any, cls: Any) -> FieldPath:
    """``text`` parsed and checked against message class ``cls``; ValueError naming ``where``."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"{where} = {text!r}: expected a field path such as 'position[joint1]'")
    obj, steps = cls(), []
    tname = type_name(cls)
    for part in text.strip().split("."):
        m = _STEP.match(part)
        if m is None:
            raise ValueError(f"{where} = {text!r}: '{part}' is not a field name (optionally with [index])")
        name, index = m.group(1), m.group(2)
        if _is_quaternion(obj) and name in EULER and index is None:
            steps.append(("euler", name))
            obj = 0.0
            continue
        fields = list(obj.get_fields_and_field_types()) if hasattr(obj, "get_fields_and_field_types") else []
        if name not in fields:
            extra = f", {', '.join(EULER)}" if _is_quaternion(obj) else ""
            raise ValueError(f"{where} = {text!r}: {tname} has no field '{name}' there (fields: "
                             f"{', '.join(fields) or 'none: a number'}{extra})")
        steps.append(("attr", name))
        obj = getattr(obj, name)
        if index is not None:
            if not _is_sequence(obj):
                raise ValueError(f"{where} = {text!r}: '{name}' is not an array")
            index = index.strip()
            if index.isdigit():
                steps.append(("index", int(index)))
            elif tname == "sensor_msgs/msg/JointState" and name in JOINT_ARRAYS and len(steps) == 1:
                steps.append(("joint", index))
            else:
                raise ValueError(f"{where} = {text!r}: index '{index}' must be a whole number >= 0"
                                 f"{' (or a joint name for JointState position, velocity, effort)'}")
            obj = 0.0
        elif _is_sequence(obj):
            raise ValueError(f"{where} = {text!r}: '{name}' is an array: give an index, e.g. {name}[0]")
    if not isinstance(obj, (int, float)) or isinstance(obj, bool):
        raise ValueError(f"{where} = {text!r}: names a message, not a number (go on with a field, "
                         f"e.g. {text}.x)")
    return FieldPath(text.strip(), tuple(steps))


def header_stamp(msg: Any) -> int:
    """The header stamp [ns] of a message (0: it has no header, or the stamp is not set)."""
    header = getattr(msg, "header", None)
    return stamp_ns(header.stamp) if header is not None else 0


@dataclass(frozen=True)
class CommandOut:
    """How u becomes a command message: the class and ``make(u, stamp_ns) -> message``."""

    cls: Any
    make: Callable[[Any, int], Any]  #: (u, stamp [ns]) -> message


def command_out(where: str, type_: Any, action_dim: int, fields: Sequence[str], joints: Sequence[str],
                trajectory_field: str, time_from_start: float) -> CommandOut:
    """The command message of ``type_`` for ``action_dim`` outputs; ValueError naming the field."""
    cls = message_class(f"{where}.type", type_, COMMAND_TYPES)
    name = type_name(cls)
    if name == "std_msgs/msg/Float64MultiArray":
        def make_array(u: Sequence[float], stamp: int) -> Any:
            m = cls()
            m.data = [float(v) for v in u]
            return m
        return CommandOut(cls, make_array)
    if name == "trajectory_msgs/msg/JointTrajectory":
        return _trajectory_out(where, cls, action_dim, joints, trajectory_field, time_from_start)
    stamped = name.endswith("TwistStamped")
    if len(fields) != action_dim:
        raise ValueError(f"{where}.fields = {list(fields)}: {name} needs one field per output "
                         f"({action_dim}), e.g. ['linear.x', 'angular.z']")
    # the field paths are the Twist's in both forms
    paths = [field_path(f"{where}.fields[{i}]", f, Twist) for i, f in enumerate(fields)]
    if len({p.text for p in paths}) != len(paths):
        raise ValueError(f"{where}.fields = {list(fields)}: a field is named twice")

    def make_twist(u: Sequence[float], stamp: int) -> Any:
        m = cls()
        twist = m.twist if stamped else m
        for p, v in zip(paths, u):
            setattr(getattr(twist, p.steps[0][1]), p.steps[1][1], float(v))
        if stamped:
            set_stamp(m.header, stamp)
        return m
    return CommandOut(cls, make_twist)


def _trajectory_out(where: str, cls: Any, action_dim: int, joints: Sequence[str], field: str,
                    time_from_start: float) -> CommandOut:
    if len(joints) != action_dim or len(set(joints)) != len(joints) or not all(
            isinstance(j, str) and j for j in joints):
        raise ValueError(f"{where}.joints = {list(joints)}: a JointTrajectory needs {action_dim} "
                         f"distinct joint names, one per output")
    if field not in TRAJECTORY_FIELDS:
        raise ValueError(f"{where}.trajectory_field = {field!r}: allowed: {', '.join(TRAJECTORY_FIELDS)}")
    if not (math.isfinite(time_from_start) and 0.0 <= time_from_start <= 3600.0):
        raise ValueError(f"{where}.time_from_start = {time_from_start!r}: must be in [0, 3600] s")
    sec, nsec = divmod(int(round(time_from_start * 1e9)), 1_000_000_000)

    def make_trajectory(u: Sequence[float], stamp: int) -> Any:
        m = cls()
        m.joint_names = list(joints)
        p = JointTrajectoryPoint()
        setattr(p, field, [float(v) for v in u])
        p.time_from_start.sec, p.time_from_start.nanosec = sec, nsec
        m.points = [p]
        set_stamp(m.header, stamp)
        return m
    return CommandOut(cls, make_trajectory)


def reset_service_class(where: str, name: Any) -> tuple[Any, Callable[[Any], tuple[bool, str]] | None]:
    """The service class of a reset (std_srvs/srv/Empty or Trigger, mcem_msgs/srv/ResetEpisode)
    and how its answer reads as (success, message) (None: Empty, which always succeeds)."""
    cls = message_class(where, name, RESET_TYPES, kind="srv")
    if cls.__name__ == "Empty":
        return cls, None
    return cls, lambda resp: (bool(resp.success), str(resp.message))


def values(paths: Sequence[FieldPath], msg: Any) -> list[float]:
    """The numbers of ``paths`` in ``msg`` (FieldMissing naming the first that it lacks)."""
    return [p.read(msg) for p in paths]


__all__ = ["COMMAND_TYPES", "CommandOut", "FieldMissing", "FieldPath", "SOURCE_TYPES", "command_out",
           "euler", "field_path", "header_stamp", "message_class", "reset_service_class", "type_name",
           "values"]
