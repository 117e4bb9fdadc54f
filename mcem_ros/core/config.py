"""Task config files (`config/<task>.yaml`, ROS 2 parameter-file format), read without ROS.

Sections name nodes (``learner:``, ``controller:``, a simulator, ...), ``/**`` holds parameters
of every node, and ``mcem_run:`` the settings of `mcem run` itself. A section or key that nothing
reads is an error (with a "did you mean"), never silently ignored; the nodes reject unknown
parameters of their own sections when they start. `mcem run` refuses a --set for a node the run
does not start, and a section for a node it could not start (a section of an optional node, such
as the tilt_estimator or the task's simulator with an external driver, is the node's parameter
file for `ros2 run`).
"""
from __future__ import annotations

import difflib
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from mcem_ros.core.checks import check_int

#: settings of `mcem run` itself live under this pseudo node, ignored by the nodes
RUN_SECTION = "mcem_run"

#: every node `mcem run` can start (the sections a config may have besides /** and mcem_run)
NODE_NAMES = ("learner", "controller", "reward", "recorder", "tilt_estimator", "mdp2d_sim",
              "helicopter_sim", "robba_sim", "gym_sim", "topics_driver")

#: keys of the mcem_run section, and of its evaluation entry
RUN_KEYS = ("iterations", "evaluation", "model_params", "reward_node", "sim", "extra_nodes", "driver",
            "remap", "workers", "driver_timeout")
EVALUATION_KEYS = ("runs", "horizon", "gamma")
#: the nodes mcem_run.extra_nodes may add to each worker (the others `mcem run` starts itself)
EXTRA_NODES = ("tilt_estimator",)


class ConfigError(ValueError):
    """A config file (or --set) that cannot be used; the message names the file, section and key."""


class StrictLoader(yaml.SafeLoader):
    """YAML as people write it, without surprises: ``1e-3``, ``1e300`` and ``5e0`` are numbers
    (YAML 1.1 reads an exponent without a dot as a string), and a key given twice in one
    mapping (a parameter, or a whole section) is an error, not "the last one wins"."""


_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$")
StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT, list("-+0123456789"))


def _mapping(loader: StrictLoader, node: yaml.MappingNode) -> Any:
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=True)
        try:
            first = seen.get(key)
        except TypeError:  # an unhashable key: the constructor names it
            continue
        if first is not None:
            raise yaml.constructor.ConstructorError(
                None, None, f"key {key!r} is given twice (lines {first + 1} and {key_node.start_mark.line + 1}); "
                f"keep one", None)
        seen[key] = key_node.start_mark.line
    return loader.construct_yaml_map(node)


StrictLoader.add_constructor("tag:yaml.org,2002:map", _mapping)

#: how deep a YAML document may nest (deeper is refused, not a RecursionError)
MAX_DEPTH = 100


def read_yaml(text: str) -> Any:
    """``text`` read with :class:`StrictLoader`; yaml.YAMLError for what it refuses, a document
    nested deeper than MAX_DEPTH included."""
    loader = StrictLoader(text)
    try:
        node = loader.get_single_node()
        if node is not None and _depth(node) > MAX_DEPTH:
            raise yaml.YAMLError(f"nested more than {MAX_DEPTH} levels deep")
        return None if node is None else loader.construct_document(node)
    except RecursionError:
        raise yaml.YAMLError(f"nested more than {MAX_DEPTH} levels deep") from None
    finally:
        loader.dispose()


def _depth(node: Any) -> int:
    """Nesting depth of a composed YAML node (iterative; aliases counted once)."""
    deepest, stack, seen = 0, [(node, 1)], set()
    while stack:
        n, d = stack.pop()
        if id(n) in seen:
            continue
        seen.add(id(n))
        deepest = max(deepest, d)
        if deepest > MAX_DEPTH:
            return deepest
        if isinstance(n, yaml.SequenceNode):
            stack.extend((c, d + 1) for c in n.value)
        elif isinstance(n, yaml.MappingNode):
            stack.extend((c, d + 1) for kv in n.value for c in kv)
    return deepest


def did_you_mean(name: str, choices: Iterable[str]) -> str:
    """'; did you mean 'x'?' when a choice is close to ``name``, else ''."""
    close = difflib.get_close_matches(str(name), list(choices), n=1)
    return f"; did you mean '{close[0]}'?" if close else ""


def check_keys(where: str, keys: Iterable[str], allowed: Iterable[str]) -> None:
    """ConfigError naming the first key of ``keys`` not in ``allowed``."""
    allowed = list(allowed)
    for k in keys:
        if k not in allowed:
            raise ConfigError(f"{where}: unknown key '{k}'{did_you_mean(k, allowed)} "
                              f"(allowed: {', '.join(allowed)})")


def load_config(path: str | Path) -> dict[str, dict[str, Any]]:
    """{node name: parameters}; the `/**` section is merged into every node's."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"config {path}: is a folder (expected a YAML file such as config/mdp2d.yaml)")
    if path.exists() and not path.is_file():
        raise ConfigError(f"config {path}: is not a regular file (a device, FIFO or socket); expected "
                          "a YAML file")
    if not path.is_file():
        raise FileNotFoundError(f"config {path}: no such file")
    try:
        doc = read_yaml(path.read_text("utf8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config {path}: not a text file (UTF-8 YAML expected; byte {exc.start} "
                          f"is not UTF-8)") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config {path}: not valid YAML: {' '.join(str(exc).split())}") from None
    if doc is None:
        raise ConfigError(f"config {path}: the file is empty (expected sections such as "
                          f"'learner: ros__parameters: ...')")
    if not isinstance(doc, dict):
        raise ConfigError(f"config {path}: expected a mapping of node names")
    sections = ("/**",) + NODE_NAMES + (RUN_SECTION,)
    out: dict[str, dict[str, Any]] = {}
    for name, section in doc.items():
        key = str(name).strip("/") if name != "/**" else "/**"
        if key not in sections:
            raise ConfigError(f"config {path}: unknown section '{name}'{did_you_mean(key, sections)} "
                              f"(allowed: {', '.join(sections)})")
        if not isinstance(section, dict) or "ros__parameters" not in section:
            raise ConfigError(f"config {path}: section '{name}' has no 'ros__parameters'")
        check_keys(f"config {path}: section '{name}'", section, ("ros__parameters",))
        params = section["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ConfigError(f"config {path}: section '{name}': ros__parameters must be a mapping")
        out[key] = dict(params)
    common = out.pop("/**", {})
    merged = {name: dict(common, **params) for name, params in out.items()}
    merged["_common"] = dict(common)
    if RUN_SECTION in out:
        check_run_section(f"config {path}: section '{RUN_SECTION}'", out[RUN_SECTION])
    return merged


def check_run_section(where: str, run: dict[str, Any]) -> None:
    """The mcem_run section's keys and values."""
    check_keys(where, [k for k in run if k != "task"], RUN_KEYS)
    if "iterations" in run:
        check_int(f"{where}: 'iterations'", run["iterations"], 1)
    ev = run.get("evaluation")
    if ev is not None:
        if not isinstance(ev, dict):
            raise ConfigError(f"{where}: 'evaluation' must be a mapping, e.g. {{runs: 500, horizon: 300}}")
        check_keys(f"{where}: 'evaluation'", ev, EVALUATION_KEYS)
    extra = run.get("extra_nodes") or []
    if not isinstance(extra, list):
        raise ConfigError(f"{where}: 'extra_nodes' must be a list of node names")
    for n in extra:
        if n not in NODE_NAMES:
            raise ConfigError(f"{where}: 'extra_nodes' entry '{n}' is not a node"
                              f"{did_you_mean(n, NODE_NAMES)} (allowed: {', '.join(EXTRA_NODES)})")
        if n not in EXTRA_NODES:
            raise ConfigError(f"{where}: 'extra_nodes' entry '{n}': `mcem run` starts it itself "
                              f"(allowed: {', '.join(EXTRA_NODES)})")
    params = run.get("model_params") or []
    if not isinstance(params, list) or not all(isinstance(p, str) for p in params):
        raise ConfigError(f"{where}: 'model_params' must be a list of the simulator's parameter "
                          f"names, got {params!r}")
    sim = run.get("sim")
    if sim is not None and sim not in NODE_NAMES:
        raise ConfigError(f"{where}: 'sim' = '{sim}' is not a node{did_you_mean(sim, NODE_NAMES)}")


def node_params(cfg: dict[str, dict[str, Any]], node: str) -> dict[str, Any]:
    """Parameters of ``node`` (with the common ones), or just the common ones."""
    return dict(cfg.get(node, cfg.get("_common", {})))


def set_param(cfg: dict[str, dict[str, Any]], item: str) -> None:
    """Apply one ``--set NODE.PARAM=VALUE`` to ``cfg``."""
    key, sep, value = item.partition("=")
    node, dot, param = key.partition(".")
    if not sep or not dot or not param:
        raise ConfigError(f"--set {item!r}: expected NODE.PARAM=VALUE")
    sections = NODE_NAMES + (RUN_SECTION,)
    if node not in sections:
        raise ConfigError(f"--set {item!r}: unknown node '{node}'{did_you_mean(node, sections)}")
    try:
        parsed: Any | None = read_yaml(value)
    except yaml.YAMLError as exc:
        raise ConfigError(f"--set {item!r}: value is not valid YAML ({' '.join(str(exc).split())})") from None
    cfg.setdefault(node, dict(cfg.get("_common", {})))[param] = parsed
    if node == RUN_SECTION:  # its own keys (the '/**' ones merged into every section are the nodes')
        common = cfg.get("_common", {})
        check_run_section(f"--set {item!r}", {k: v for k, v in cfg[node].items() if k == param or k not in common})


def flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings as ROS parameter names with dots ({reward: {kind: alive}} ->
    {'reward.kind': 'alive'}), as a ROS 2 parameter file nests them."""
    out: dict[str, Any] = {}
    for k, v in params.items():
        if isinstance(v, dict):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


#: string parameters that hold a YAML mapping (a config may give the mapping itself)
MAPPING_TEXT = ("env_kwargs",)


def coerce(params: dict[str, Any]) -> dict[str, Any]:
    """Lists of numbers become lists of floats (ROS parameters are typed); a mapping given for
    a parameter of :data:`MAPPING_TEXT` becomes its YAML text."""
    out = {}
    for k, v in params.items():
        if k in MAPPING_TEXT and isinstance(v, dict):
            v = yaml.safe_dump(v, default_flow_style=True, width=10**6).strip()
        if isinstance(v, list) and v and all(isinstance(e, (int, float)) and not isinstance(e, bool)
                                             for e in v):
            v = [float(e) for e in v]
        out[k] = v
    return out
