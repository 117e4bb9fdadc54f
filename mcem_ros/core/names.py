"""ROS 2 names as `mcem run` and `mcem check-driver` take them from a user: worker namespaces,
and remaps of the driver's topic and service names (pure string rules, no ROS)."""
from __future__ import annotations

import re
from typing import Dict, List, Mapping, Sequence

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


def namespaces(where: str, values: Sequence[str]) -> List[str]:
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


def check_remap(where: str, remap: Mapping[str, str], workers: int) -> Dict[str, str]:
    """``remap`` ({contract name: driver's name}) checked: known keys, valid names, and no
    absolute name shared by several workers."""
    if not isinstance(remap, Mapping):
        raise ValueError(f"{where} = {remap!r}: expected a mapping such as {{state: /my_robot/obs}}")
    out: Dict[str, str] = {}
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


def remap_rules(remap: Mapping[str, str], workers: Sequence[str]) -> List[str]:
    """ROS remap rules ('from:=to', both absolute) of ``remap`` for every worker namespace, so
    that a node in any namespace (the learner at the root, a controller in /robot1) maps the
    same names."""
    return [f"{resolve(ns, key)}:={resolve(ns, value)}" for ns in workers for key, value in remap.items()]


def driver_name(key: str, ns: str, remap: Mapping[str, str]) -> str:
    """The absolute name the driver of worker ``ns`` uses for contract name ``key``."""
    return resolve(ns, remap.get(key, key))
