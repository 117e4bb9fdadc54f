"""ROS 2 names as `mcem run` and `mcem check-driver` take them from a user: worker namespaces,
and remaps of the driver's topic and service names (pure string rules, no ROS)."""
from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

_TOKEN = r"[A-Za-z_][A-Za-z0-9_]*"
_NAMESPACE = re.compile(rf"^(/{_TOKEN})+$")
_NAME = re.compile(rf"^/?{_TOKEN}(/{_TOKEN})*$")

#: the names a driver provides or serves, which `mcem_run.remap` may map to the driver's own
DRIVER_NAMES = ("state", "command", "reset", "reward", "estop", "imu", "joint_states")


def namespace(where: str, ns: str) -> str:
    """``ns`` as an absolute namespace ('/robot1'; '' and '/' are the root, ''), or a
    ValueError naming ``where``."""
    if not isinstance(ns, str):
        raise ValueError(f"{where} = {ns!r}: expected a namespace such as /robot1")
    text = ns.strip()
    if text in ("", "/"):
        return ""
    text = "/" + text.strip("/") if not text.startswith("/") else text.rstrip("/")
    if not _NAMESPACE.match(text):
        raise ValueError(f"{where} = {ns!r}: a namespace is /name[/name...], each name letters, "
                         f"digits and _ and not starting with a digit, e.g. /robot1")
    return text


def namespaces(where: str, values: Sequence[str]) -> list[str]:
    """Distinct worker namespaces (at least one, at most 64)."""
    if isinstance(values, str) or not isinstance(values, (list, tuple)) or not 1 <= len(values) <= 64:
        raise ValueError(f"{where} = {values!r}: expected a list of 1..64 namespaces, e.g. [/robot1, /robot2]")
    out = [namespace(f"{where}[{i}]", v) for i, v in enumerate(values)]
    if len(set(out)) != len(out):
        raise ValueError(f"{where} = {values!r}: each namespace once")
    if len(out) > 1 and "" in out:
        raise ValueError(f"{where} = {values!r}: with several workers each needs a namespace of its own")
    return out


def resolve(ns: str, name: str) -> str:
    """The absolute name of ``name`` in namespace ``ns``."""
    return name if name.startswith("/") else f"{ns.rstrip('/')}/{name}"


def check_remap(where: str, remap: Mapping[str, str], workers: int) -> dict[str, str]:
    """``remap`` ({contract name: driver's name}) checked: known keys, valid names, and no
    absolute name shared by several workers."""
    if not isinstance(remap, Mapping):
        raise ValueError(f"{where} = {remap!r}: expected a mapping such as {{state: /my_robot/obs}}")
    out: dict[str, str] = {}
    for key, value in remap.items():
        if key not in DRIVER_NAMES:
            raise ValueError(f"{where}: '{key}' cannot be remapped (allowed: {', '.join(DRIVER_NAMES)})")
        if not isinstance(value, str) or not _NAME.match(value):
            raise ValueError(f"{where}.{key} = {value!r}: expected a topic or service name such as "
                             f"obs or /my_robot/obs")
        if value.startswith("/") and workers > 1:
            raise ValueError(f"{where}.{key} = {value!r} is absolute: with several workers use a name "
                             f"relative to each worker's namespace, e.g. {value.rsplit('/', 1)[-1]}")
        out[str(key)] = value
    return out


#: the type of each name a driver provides (a service's type for reset)
DRIVER_TYPES = {"state": "mcem_msgs/msg/StateVector", "command": "mcem_msgs/msg/CommandVector",
                "reset": "mcem_msgs/srv/ResetEpisode", "reward": "mcem_msgs/msg/Reward",
                "estop": "std_msgs/msg/Bool", "imu": "sensor_msgs/msg/Imu",
                "joint_states": "sensor_msgs/msg/JointState"}
#: the run's own topics: in each worker's namespace, and at the root (absolute)
RUN_TOPICS = {"policy": "mcem_msgs/msg/PolicyParams", "assignments": "mcem_msgs/msg/PolicyParams",
              "steps": "mcem_msgs/msg/Step", "episode": "mcem_msgs/msg/EpisodeEvent",
              "recorded": "mcem_msgs/msg/EpisodeEvent"}
ROOT_TOPICS = {"/stats": "mcem_msgs/msg/IterationStats", "/rosout": "rcl_interfaces/msg/Log",
               "/parameter_events": "rcl_interfaces/msg/ParameterEvent"}


def remap_type_clash(where: str, remap: Mapping[str, str], workers: Sequence[str]) -> str:
    """The one line for a remap that maps a driver's name onto a name that has another type in
    the run (one of the run's own topics, or another driver name mapped there), '' when none
    does: such a name could never carry the contract's messages."""
    for ns in workers or [""]:
        taken = dict(ROOT_TOPICS)
        taken.update({resolve(ns, k): t for k, t in RUN_TOPICS.items()})
        for key in DRIVER_NAMES:
            if key not in remap:
                taken.setdefault(resolve(ns, key), DRIVER_TYPES[key])
        for key in DRIVER_NAMES:
            if key not in remap:
                continue
            name = resolve(ns, remap[key])
            if name in taken and taken[name] != DRIVER_TYPES[key]:
                return (f"{where}.{key}: {remap[key]} maps {key} ({DRIVER_TYPES[key]}) onto {name}, which "
                        f"carries {taken[name]}: map {key} to a name of its own")
            taken.setdefault(name, DRIVER_TYPES[key])
    return ""


def remap_rules(remap: Mapping[str, str], workers: Sequence[str]) -> list[str]:
    """ROS remap rules ('from:=to', both absolute) of ``remap`` for every worker namespace, so
    that a node in any namespace (the learner at the root, a controller in /robot1) maps the
    same names."""
    return [f"{resolve(ns, key)}:={resolve(ns, value)}" for ns in workers for key, value in remap.items()]


def driver_name(key: str, ns: str, remap: Mapping[str, str]) -> str:
    """The absolute name the driver of worker ``ns`` uses for contract name ``key``."""
    return resolve(ns, remap.get(key, key))
