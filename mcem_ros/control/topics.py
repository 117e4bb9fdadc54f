"""The rules of the config-only driver (mcem_ros.driver.topics), as plain objects on a given clock.

- :class:`StateAssembler`: the state x from the newest message of each source, at each tick.
  Sources may arrive at different rates: a tick uses the newest message of each (a slower
  source's value is held while it is younger than its ``max_age``), and gives a new state only
  when at least one source has a message it has not used yet, so that the controller never
  gets the same observation under two stamps. A source older than its ``max_age`` makes the
  state stale, with the source named.
- :class:`Settle`: when a reset is over — the first new state (``none``), a state inside a box
  (``box``), or a state that moved less than a tolerance for ``still_time`` s (``still``) —
  within a timeout.
- :class:`HomeLaw`: the command that drives the system home, u = clip(u0 + K (x_home - x)).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mcem_ros.control.preflight import Need
from mcem_ros.core.names import resolve

#: how a settle rule decides that a reset is over
SETTLE_KINDS = ("none", "box", "still")
#: where a source's age is measured from
STAMP_KINDS = ("header", "arrival")
#: extra seconds the controller's reset deadline gets beyond the driver's own reset timeout
RESET_MARGIN = 5.0
#: the controller's reset deadline for an operator reset (a person may take long) [s]
OPERATOR_RESET_TIMEOUT = 3600.0
#: a header stamp this far [s] from this machine's clock is taken as another clock's
CLOCK_MISMATCH = 3600.0


@dataclass(frozen=True)
class SourceSpec:
    """One state source: its name, topic, message class, max age [s] and stamp kind."""

    name: str
    topic: str
    cls: Any
    max_age: float
    stamp: str = "header"


@dataclass(frozen=True)
class Element:
    """One element of x: a source's field."""

    source: str
    path: Any  #: a field path (mcem_ros.interfaces.standard.FieldPath): ``.text``, ``.read(msg)``

    @property
    def text(self) -> str:
        return f"{self.source}.{self.path.text}"


@dataclass
class _Latest:
    msg: Any = None
    stamp: int = 0  #: header stamp or arrival [ns] of the newest message
    arrival: int = 0
    count: int = 0  #: messages received
    used: int = 0  #: count at the last state taken


@dataclass(frozen=True)
class Take:
    """What a tick gives: a new state x, or None with the reason (``problem`` empty: no new
    message since the last state, which is no fault)."""

    x: np.ndarray | None
    problem: str = ""
    stamp: int = 0  #: newest source stamp used [ns]


class StateAssembler:
    """x assembled from ``elements`` over the newest messages of ``sources``."""

    def __init__(self, sources: Sequence[SourceSpec], elements: Sequence[Element]) -> None:
        self.sources = {s.name: s for s in sources}
        self.elements = list(elements)
        self.latest: dict[str, _Latest] = {s.name: _Latest() for s in sources}

    def on_message(self, source: str, msg: Any, arrival_ns: int, header_ns: int = 0) -> None:
        """A message of ``source`` arrived at ``arrival_ns`` (its header stamp, 0 = none)."""
        slot = self.latest[source]
        use_header = self.sources[source].stamp == "header" and header_ns > 0
        slot.msg, slot.arrival, slot.count = msg, arrival_ns, slot.count + 1
        slot.stamp = header_ns if use_header else arrival_ns

    def missing(self) -> list[str]:
        """The sources that never sent a message, as 'name (topic)'."""
        return [f"{n} ({self.sources[n].topic})" for n, s in self.latest.items() if s.count == 0]

    def take(self, now_ns: int) -> Take:
        """The state at ``now_ns``, or why there is none."""
        missing = self.missing()
        if missing:
            return Take(None, f"no message yet from source {', '.join(missing)}")
        for name, slot in self.latest.items():
            spec = self.sources[name]
            age = (now_ns - slot.stamp) / 1e9
            if abs(age) > CLOCK_MISMATCH and spec.stamp == "header":
                return Take(None, f"source {name} ({spec.topic}): its header stamp is {age:.3g} s "
                                  f"from this machine's clock (stamped by another clock, e.g. sim "
                                  f"time?): set {name}.stamp: arrival")
            if age > spec.max_age:
                return Take(None, f"stale state: source {name} ({spec.topic}): newest message "
                                  f"{age:.3g} s old > max_age {spec.max_age:g} s")
        if all(slot.used == slot.count for slot in self.latest.values()):
            return Take(None)
        try:
            x = np.array([e.path.read(self.latest[e.source].msg) for e in self.elements], dtype=float)
        except ValueError as exc:  # a field the message lacks (FieldMissing)
            which = next(e for e in self.elements if e.path.text in str(exc))
            return Take(None, f"source {which.source} ({self.sources[which.source].topic}): {exc}")
        self.mark_used()
        return Take(x, stamp=max(s.stamp for s in self.latest.values()))

    def mark_used(self) -> None:
        """Every message received so far counts as used: the next state needs a newer one."""
        for slot in self.latest.values():
            slot.used = slot.count

    def newest(self) -> np.ndarray | None:
        """x from the newest messages, used or not (None: a source is missing or lacks a field)."""
        if self.missing():
            return None
        try:
            return np.array([e.path.read(self.latest[e.source].msg) for e in self.elements], dtype=float)
        except ValueError:
            return None


@dataclass
class Settle:
    """Whether a reset is over: ``kind`` none / box / still, within ``timeout`` [s]."""

    kind: str = "none"
    box: Sequence[float] = ()  #: [lo_0, hi_0, lo_1, hi_1, ...] (box), one pair per element of x
    still_time: float = 0.5  #: [s] (still)
    tolerance: Sequence[float] = ()  #: largest move per element while still (one value = all)
    timeout: float = 10.0
    _began: float = field(default=math.nan, init=False)
    _ref: np.ndarray | None = field(default=None, init=False)
    _since: float = field(default=math.nan, init=False)

    def begin(self, now: float) -> None:
        self._began, self._ref, self._since = now, None, math.nan

    def on_state(self, x: np.ndarray, now: float) -> bool:
        """True once ``x`` (a new state after the reset began) shows the reset is over."""
        if self.kind == "none":
            return True
        if self.kind == "box":
            b = np.asarray(self.box, dtype=float).reshape(-1, 2)
            return bool(np.all((x >= b[:, 0]) & (x <= b[:, 1])))
        tol = np.broadcast_to(np.asarray(self.tolerance or [1e-3], dtype=float), x.shape)
        if self._ref is None or np.any(np.abs(x - self._ref) > tol):
            self._ref, self._since = x.copy(), now
            return False
        return now - self._since >= self.still_time

    def timed_out(self, now: float) -> bool:
        return now - self._began > self.timeout

    def describe(self) -> str:
        if self.kind == "box":
            return f"no state inside the settle box within {self.timeout:g} s"
        if self.kind == "still":
            return f"the state did not keep still for {self.still_time:g} s within {self.timeout:g} s"
        return f"no new state within {self.timeout:g} s"


@dataclass(frozen=True)
class HomeLaw:
    """u = clip(u0 + K (x_home - x), lo, hi), K of shape (action_dim, obs_dim)."""

    home: np.ndarray
    gain: np.ndarray
    u0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip(self.u0 + self.gain @ (self.home - x), self.lo, self.hi)


def home_command(law: HomeLaw, take: Take, newest: np.ndarray | None, safe: np.ndarray) -> np.ndarray:
    """A drive-home tick's command: the home law on the newest state (``take``'s new one, else
    the ``newest`` one held), but the safe command while a source is stale or missing — never a
    drive on a frozen pose."""
    if take.problem:
        return safe
    x = take.x if take.x is not None else newest
    return safe if x is None else law(x)


def home_law(where: str, home: Sequence[float], gain: Sequence[float], u0: Sequence[float],
             obs_dim: int, lo: np.ndarray, hi: np.ndarray) -> HomeLaw:
    """The home law of the config's lists; ValueError naming the field."""
    h = np.asarray(home, dtype=float)
    if h.shape != (obs_dim,):
        raise ValueError(f"{where}.home = {list(home)}: expected {obs_dim} values (one per element of x)")
    a = lo.size
    k = np.zeros((a, obs_dim)) if len(gain) == 0 else np.asarray(gain, dtype=float)
    if k.size != a * obs_dim:
        raise ValueError(f"{where}.home_gain: expected {a} x {obs_dim} = {a * obs_dim} values "
                         f"(row by row: output j's gains on each element of x), got {len(gain)}")
    c = np.zeros(a) if len(u0) == 0 else np.asarray(u0, dtype=float)
    if c.shape != (a,):
        raise ValueError(f"{where}.home_command = {list(u0)}: expected {a} values (one per output)")
    if not (np.all(np.isfinite(h)) and np.all(np.isfinite(k)) and np.all(np.isfinite(c))):
        raise ValueError(f"{where}: home, home_gain and home_command must be finite")
    return HomeLaw(h, k.reshape(a, obs_dim), c, lo, hi)


def parse_element(where: str, text: Any, classes: dict[str, Any]) -> tuple[str, str]:
    """'SOURCE.FIELD_PATH' split at its first dot; ValueError naming ``where``."""
    if not isinstance(text, str) or "." not in text:
        raise ValueError(f"{where} = {text!r}: expected 'SOURCE.FIELD', e.g. 'joints.position[hinge]' "
                         f"(sources: {', '.join(classes) or 'none configured'})")
    source, _, path = text.strip().partition(".")
    if source not in classes:
        raise ValueError(f"{where} = {text!r}: no source '{source}' (sources: {', '.join(classes)})")
    return source, path


def controller_reset_timeout(params: dict[str, Any]) -> float:
    """The controller's reset deadline [s] that a config-only driver of ``params`` (dotted
    names) needs: its own reset timeout and a margin, or an hour for a person."""
    if params.get("reset.kind", "service") == "operator":
        return OPERATOR_RESET_TIMEOUT
    timeout = params.get("reset.timeout", 10.0)
    ok = isinstance(timeout, (int, float)) and not isinstance(timeout, bool) and math.isfinite(timeout)
    return min(OPERATOR_RESET_TIMEOUT, (float(timeout) if ok else 10.0) + RESET_MARGIN)


def topics_needs(params: dict[str, Any], ns: str) -> list[Need]:
    """What the robot of worker ``ns`` must offer a config-only driver of ``params`` before a run:
    a publisher of each source topic, a subscription of the command topic, the reset service."""
    def name(key: str) -> str:
        value = params.get(key)
        return resolve(ns, value) if isinstance(value, str) and value else ""
    sources = params.get("sources") or []
    needs = [Need("publisher", name(f"{s}.topic")) for s in sources if isinstance(s, str)]
    needs.append(Need("subscription", name("command.topic")))
    if params.get("reset.kind", "service") == "service":
        needs.append(Need("service", name("reset.service")))
    return [n for n in needs if n.name]


__all__ = ["CLOCK_MISMATCH", "Element", "HomeLaw", "OPERATOR_RESET_TIMEOUT", "RESET_MARGIN", "SETTLE_KINDS",
           "STAMP_KINDS", "Settle", "SourceSpec", "StateAssembler", "Take", "controller_reset_timeout", "home_command",
           "home_law", "parse_element", "topics_needs"]
