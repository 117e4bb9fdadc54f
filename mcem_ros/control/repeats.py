"""Rate-limited reports of a problem that repeats: the first occurrence of each kind is
reported, then the 10th, 100th, 1000th, ... with the count, so that a driver that gets something
wrong on every message costs a handful of log lines, not one per message; and the short forms of
vectors and stamps these lines show."""
from __future__ import annotations

from typing import Dict, Sequence


class Repeats:
    """Counts occurrences per kind and says which ones to report."""

    def __init__(self) -> None:
        self.counts: Dict[str, int] = {}

    def note(self, kind: str) -> int:
        """Count one occurrence of ``kind``; its count when it is to be reported (1, 10, 100,
        ...), else 0."""
        n = self.counts.get(kind, 0) + 1
        self.counts[kind] = n
        return n if _decade(n) else 0

    def line(self, kind: str, text: str) -> str:
        """Count ``kind``; ``text`` with the count when it is to be reported, else ''."""
        n = self.note(kind)
        if not n:
            return ""
        return text if n == 1 else f"{text} ({n} times so far)"


def _decade(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


def shown(x: Sequence[float], k: int = 6) -> str:
    """A vector for a log line: at most ``k`` values, then how many there are."""
    vals = [float(v) for v in list(x[:k])]
    text = "[" + ", ".join(f"{v:g}" for v in vals)
    return text + (f", ... ({len(x)} values)]" if len(x) > k else "]")


NS = 1_000_000_000


def stamp_text(ns: int) -> str:
    """A stamp [ns] as seconds, exactly: '12.030000000 s'."""
    return f"{ns // NS}.{ns % NS:09d} s"
