"""The one integer check of settings and arguments: one clear line naming the field and range."""
from __future__ import annotations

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
