"""The checks of settings and arguments: one clear line naming the field and range."""
from __future__ import annotations

import math
from typing import Any


def check_int(name: str, value: Any, lo: int = 0, note: str = "") -> int:
    """``value`` as an int, or a ValueError "<name> must be an integer >= lo<note>, got <value>"."""
    try:
        ok = not isinstance(value, bool) and int(value) == value and value >= lo
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"{name} must be an integer >= {lo}{note}, got {value}")
    return int(value)


def check_float(name: str, value: Any, lo: float | None = None, hi: float | None = None) -> float:
    """``value`` as a finite float in [lo, hi], or a ValueError naming ``name`` and the range."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) \
        and (lo is None or value >= lo) and (hi is None or value <= hi)
    if not ok:
        span = f" in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise ValueError(f"{name} must be a finite number{span}, got {value!r}")
    return float(value)


def check_theta(name: str, values: Any) -> list[float]:
    """``values`` as a list of finite floats, or a ValueError naming ``name``: nothing
    non-finite is ever written as theta (deploy files, theta.yaml, checkpoints, parameter files)."""
    try:
        if isinstance(values, (str, bytes)) or any(isinstance(v, (bool, str, bytes)) for v in values):
            raise TypeError("not numbers")  # float() would take True as 1.0 and '1' as 1.0
        out = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {values!r}: theta must be a list of finite numbers") from None
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} = {out}: theta must be finite numbers; nothing is written")
    return out
