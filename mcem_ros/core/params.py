"""One table form for every setting of a node or of the learner: a :class:`Field` per row (name,
type, default, range or choices, description), a :data:`Table` of rows owned by the module that
uses them, and the one check of a value against its row. ROS-free: the nodes declare a table
with :func:`mcem_ros.nodes.common.declare_fields`, `mcem run` and the learner check a config
section with the same rows, and the docs' parameter tables are generated from them
(:func:`table_markdown`)."""
from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: the types a row can have
TYPES = ("str", "float", "int", "bool", "float_list", "int_list", "str_list")
#: types whose value is a list
LIST_TYPES = ("float_list", "int_list", "str_list")


@dataclass(frozen=True)
class Field:
    """One setting: ``name`` (dotted for a nested one, e.g. ``reward.expression``), ``type`` (one
    of :data:`TYPES`), ``default``, range (``lo``, ``hi``; None = open; ``lo_open`` / ``hi_open``
    exclude the bound) or ``choices``, and a one-line ``description``.

    ``default`` may be a callable: it gets the node's context and the values of the rows before
    it (a mapping) and returns the default, e.g. ``1 / dt`` of the task's model; ``doc_default``
    says in words what it gives, for the docs. ``read_only``: refused by set_parameters at run
    time."""

    name: str
    type: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()
    lo_open: bool = False
    hi_open: bool = False
    read_only: bool = False
    doc_default: str = ""

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"Field {self.name}: type {self.type!r} not one of {TYPES}")
        object.__setattr__(self, "choices", tuple(self.choices))

    def allowed(self) -> str:
        if self.choices:
            return f"one of {list(self.choices)}"
        if self.lo is None and self.hi is None:
            return "any finite value"
        lb = "(" if self.lo_open else "["
        hb = ")" if self.hi_open else "]"
        return f"in {lb}{'-inf' if self.lo is None else self.lo}, {'inf' if self.hi is None else self.hi}{hb}"

    def check(self, value: Any, where: str = "") -> Any:
        """``value`` as this field's type, in its range; else ValueError naming the field."""
        return _check(self, value, where)

    def default_for(self, context: Mapping[str, Any]) -> Any:
        """The default, a callable one evaluated on ``context``."""
        return self.default(context) if callable(self.default) else self.default

    def as_row(self) -> dict[str, Any]:
        rng = list(self.choices) if self.choices else [self.lo, self.hi]
        return {"name": self.name, "type": self.type, "default": self.default, "range": rng,
                "description": self.description}


#: the rows of one node, module or config section, in declaration order
Table = tuple[Field, ...]


def quote_mapping_overrides(argv: Iterable[str]) -> list[str]:
    """``argv`` with each ROS parameter override whose value is a YAML flow mapping
    (``-p env_kwargs:={reset_noise_scale: 0.05}``, as a shell passes it) turned into that
    mapping's text, quoted (``env_kwargs:='{reset_noise_scale: 0.05}'``): rcl's parser refuses a
    mapping value, and the parameters that take one (gym's ``env_kwargs``) are strings that hold
    its YAML."""
    out: list[str] = []
    ros = override = False
    for arg in argv:
        if ros and override:
            name, sep, value = arg.partition(":=")
            if sep and value.lstrip().startswith("{"):
                arg = f"{name}:='" + value.replace("'", "''") + "'"
        if arg in ("--ros-args", "--"):
            ros = arg == "--ros-args"
        override = ros and arg in ("-p", "--param")
        out.append(arg)
    return out


def by_name(table: Iterable[Field]) -> dict[str, Field]:
    """{name: row} of a table."""
    return {f.name: f for f in table}


def _check(f: Field, v: Any, where: str) -> Any:
    bad = f"{where}{f.name} = {v!r}: must be "
    if f.type == "str":
        if not isinstance(v, str) or (f.choices and v not in f.choices):
            raise ValueError(bad + (f.allowed() if f.choices else "a string"))
        return v
    if f.type == "bool":
        if not isinstance(v, (bool, np.bool_)):
            raise ValueError(bad + "true or false")
        return bool(v)
    if f.type in LIST_TYPES:
        return _check_list(f, v, bad)
    return _check_number(f, v, bad)


def _check_list(f: Field, v: Any, bad: str) -> list[Any]:
    if f.type == "str_list":
        vals = [v] if isinstance(v, str) else v
        if not isinstance(vals, (list, tuple)) or not all(isinstance(x, str) for x in vals):
            raise ValueError(bad + "a list of strings")
        if f.choices and any(x not in f.choices for x in vals):
            raise ValueError(bad + f"a list of {f.allowed()}")
        return list(vals)
    vals = [v] if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) else v
    what = "integers" if f.type == "int_list" else "finite numbers"
    try:
        if any(isinstance(x, bool) for x in vals):
            raise TypeError
        arr = [float(x) for x in vals]
    except (TypeError, ValueError):
        raise ValueError(bad + f"a list of {what}") from None
    if not all(np.isfinite(arr)):
        raise ValueError(bad + f"a list of {what}")
    if f.type == "int_list":
        if any(int(x) != x for x in arr):
            raise ValueError(bad + "a list of integers")
        out: list[Any] = [int(x) for x in arr]
    else:
        out = arr
    if any(_outside(f, x) for x in out):
        raise ValueError(bad + f"a list of values {f.allowed()}")
    return out


def _check_number(f: Field, v: Any, bad: str) -> Any:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(bad + f"a number {f.allowed()}")
    if f.type == "int":
        if int(v) != v:
            raise ValueError(bad + f"an integer {f.allowed()}")
        v = int(v)
    else:
        v = float(v)
        if not np.isfinite(v):
            raise ValueError(bad + f"finite, {f.allowed()}")
    if _outside(f, v):
        raise ValueError(bad + f.allowed())
    return v


def _outside(f: Field, v: float) -> bool:
    lo_bad = f.lo is not None and (v <= f.lo if f.lo_open else v < f.lo)
    hi_bad = f.hi is not None and (v >= f.hi if f.hi_open else v > f.hi)
    return bool(lo_bad or hi_bad)


def check_values(table: Iterable[Field], values: Mapping[str, Any], where: str = "") -> dict[str, Any]:
    """Every row's value from ``values`` (missing: its default, which must not be a callable),
    checked: {name: value}; ValueError naming the first bad one."""
    out: dict[str, Any] = {}
    for f in table:
        v = values[f.name] if f.name in values else f.default_for(out)
        out[f.name] = f.check(v, where)
    return out


def _cell(v: Any) -> str:
    return str(v).replace("|", "\\|")


def _allowed_text(f: Field) -> str:
    if f.choices:
        return f.allowed()
    if f.type in ("str", "bool", "str_list"):
        return ""
    if f.lo is None and f.hi is None:
        return "finite"
    return f.allowed()


def table_markdown(table: Iterable[Field]) -> str:
    """A Markdown table of ``table``: name, type, default, allowed, description."""
    lines = ["| name | type | default | allowed | description |", "|---|---|---|---|---|"]
    for f in table:
        if callable(f.default):
            default = f.doc_default or "set by the node"
        else:
            default = f"`{f.default!r}`" if f.default != "" else "`''`"
        allowed = _allowed_text(f)
        lines.append(f"| `{f.name}` | {f.type} | {_cell(default)} | {_cell(allowed)} | "
                     f"{_cell(f.description)} |")
    return "\n".join(lines) + "\n"


#: a default evaluated on the node's context (see :attr:`Field.default`)
Default = Callable[[Mapping[str, Any]], Any]

__all__ = ["Field", "Table", "TYPES", "LIST_TYPES", "Default", "by_name", "check_values", "quote_mapping_overrides",
           "table_markdown"]
