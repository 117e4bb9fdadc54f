"""Rate-limited reports of a problem that repeats: the first occurrence of each kind is
reported at once, the next ones at most every :data:`EVERY` seconds with how many came since
the last report, so that a driver (or a publisher) that gets something wrong on every message
costs a line every few seconds, not one per message; and the short forms of vectors and stamps
these lines show."""
from __future__ import annotations

from collections.abc import Sequence

#: after a report of a kind, the next one comes this many seconds later at the earliest
EVERY = 10.0


class Repeats:
    """Counts occurrences per kind and says which ones to report (on an injected clock)."""

    def __init__(self, every: float = EVERY) -> None:
        self.every = float(every)
        self.counts: dict[str, int] = {}
        self._reported: dict[str, tuple[float, int]] = {}  #: kind -> (when, count) of its last report

    def note(self, kind: str, now: float) -> tuple[int, int] | None:
        """Count one occurrence of ``kind`` at ``now`` [s]; (how many since the last report, this
        one included, how many in all) when it is to be reported, else None."""
        n = self.counts[kind] = self.counts.get(kind, 0) + 1
        last = self._reported.get(kind)
        if last is not None and now - last[0] < self.every:
            return None
        self._reported[kind] = (now, n)
        return n - (last[1] if last is not None else 0), n

    def line(self, kind: str, text: str, now: float) -> str:
        """Count ``kind``; ``text`` (with the counts after its first report) when it is to be
        reported, else ''."""
        due = self.note(kind, now)
        if due is None:
            return ""
        since, n = due
        return text if n == 1 else f"{text} ({since} since the last line, {n} in all)"


def shown(x: Sequence[float], k: int = 6) -> str:
    """A vector for a log line: at most ``k`` values, then how many there are."""
    vals = [float(v) for v in list(x[:k])]
    text = "[" + ", ".join(f"{v:g}" for v in vals)
    return text + (f", ... ({len(x)} values)]" if len(x) > k else "]")


NS = 1_000_000_000


def stamp_text(ns: int) -> str:
    """A stamp [ns] as seconds, exactly: '12.030000000 s'."""
    return f"{ns // NS}.{ns % NS:09d} s"
