"""Task config files (`config/<task>.yaml`, ROS 2 parameter-file format), read without ROS."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import yaml

#: settings of `mcem run` itself live under this pseudo node, ignored by the nodes
RUN_SECTION = "mcem_run"


def load_config(path: str | Path) -> Dict[str, Dict[str, Any]]:
    """{node name: parameters}; the `/**` section is merged into every node's."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config {path}: no such file")
    doc = yaml.safe_load(path.read_text()) or {}
    if not isinstance(doc, dict):
        raise ValueError(f"config {path}: expected a mapping of node names")
    common = (doc.get("/**") or {}).get("ros__parameters", {}) or {}
    out: Dict[str, Dict[str, Any]] = {}
    for name, section in doc.items():
        if name == "/**":
            continue
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ValueError(f"config {path}: section {name!r} has no 'ros__parameters'")
        params = dict(common)
        params.update(section["ros__parameters"] or {})
        out[name.strip("/")] = params
    out.setdefault("_common", dict(common))
    return out


def node_params(cfg: Dict[str, Dict[str, Any]], node: str) -> Dict[str, Any]:
    """Parameters of ``node`` (with the common ones), or just the common ones."""
    return dict(cfg.get(node, cfg.get("_common", {})))


def coerce(params: Dict[str, Any]) -> Dict[str, Any]:
    """Lists of numbers become lists of floats (ROS parameters are typed)."""
    out = {}
    for k, v in params.items():
        if isinstance(v, list) and v and all(isinstance(e, (int, float)) and not isinstance(e, bool)
                                             for e in v):
            v = [float(e) for e in v]
        out[k] = v
    return out
