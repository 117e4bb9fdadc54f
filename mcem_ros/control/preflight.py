"""A driver before a run: what `mcem run --driver external` waits for (:class:`DriverWait`),
and the contract checks of `mcem check-driver` (:class:`DriverCheck`), on what was observed of
the driver (:class:`Observed`). No ROS: the commands gather the observations, these classes
decide; tested without DDS in ``test/test_preflight.py``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from mcem_ros.control.contract import CHECK, DOC, ITEMS, Qos, qos_mismatch
from mcem_ros.control.repeats import stamp_text


# -- waiting for the driver -----------------------------------------------------------------------
@dataclass(frozen=True)
class Need:
    """One thing the driver must provide: ``kind`` 'publisher', 'subscription' or 'service' of
    the absolute ``name``."""

    kind: str
    name: str

    def text(self) -> str:
        return {"publisher": f"a publisher of {self.name}", "subscription": f"a subscription of {self.name}",
                "service": f"the service {self.name}"}[self.kind]

    def absent(self) -> str:
        return {"publisher": f"nothing publishes {self.name}", "subscription": f"nothing subscribes {self.name}",
                "service": f"nothing serves {self.name}"}[self.kind]


class DriverWait:
    """Until every :class:`Need` is present: one status line to show (refreshed), and after
    ``timeout`` seconds the error that ends the wait."""

    def __init__(self, needs: Sequence[Need], timeout: float, start: float, setting: str) -> None:
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"{setting} = {timeout!r}: must be > 0 [s]")
        self.needs, self.timeout, self.start, self.setting = list(needs), float(timeout), float(start), setting
        self.missing: List[Need] = list(needs)

    def update(self, present: Mapping[Need, bool]) -> bool:
        """Take what is present now; True once nothing is missing."""
        self.missing = [n for n in self.needs if not present.get(n, False)]
        return not self.missing

    def line(self, now: float) -> str:
        """What is awaited, and for how long yet."""
        what = ", ".join(n.text() for n in self.missing)
        return (f"waiting for the driver: {what} ({now - self.start:.0f} s of {self.timeout:g} s, "
                f"{self.setting})")

    def expired(self, now: float) -> bool:
        return bool(self.missing) and now - self.start >= self.timeout

    def error(self) -> str:
        """The line that ends a wait in vain."""
        what = ", ".join(n.absent() for n in self.missing)
        return (f"no driver within {self.timeout:g} s: {what} — start the driver with the names of "
                f"{DOC} (or map its names with mcem_run.remap), and {CHECK}")


# -- the contract checks ------------------------------------------------------------------------
@dataclass(frozen=True)
class StateSeen:
    """A `state` message as it arrived: stamp [ns], length, finite, terminal flag and reason,
    arrival time [s] and how many commands had been sent before it."""

    stamp: int
    size: int
    finite: bool
    terminal: bool = False
    reason: str = ""
    at: float = 0.0
    after: int = 0


@dataclass(frozen=True)
class Endpoint:
    """Another node's publisher or subscription on a topic, and its QoS."""

    node: str
    qos: Qos


@dataclass
class Observed:
    """Everything `mcem check-driver` saw: the reset (None = no answer), the states from the
    reset call on, the commands sent (their times), the rewards by stamp, and the driver's
    endpoints per contract name with their absolute names."""

    names: Dict[str, str]
    reset_found: bool = True
    reset_time: Optional[float] = None  #: seconds until the answer (None: no answer)
    reset_success: bool = False
    reset_message: str = ""
    reset_stamp: int = 0
    states: List[StateSeen] = field(default_factory=list)
    commands: List[float] = field(default_factory=list)
    rewards: Dict[int, float] = field(default_factory=dict)
    endpoints: Dict[str, List[Endpoint]] = field(default_factory=dict)


@dataclass(frozen=True)
class CheckSpec:
    """What the controller expects (the config's): mode, obs_dim, rate_hz, timeouts, whether
    the driver publishes the rewards (no reward node), whether negative rewards are mapped
    (learner.reward_transform), and the QoS the stack uses on each topic."""

    mode: str
    obs_dim: int
    rate_hz: float
    reset_timeout: float
    state_timeout: float
    reward_from_driver: bool
    negative_rewards_ok: bool = False
    state_qos: Qos = Qos()
    command_qos: Qos = Qos()
    reward_qos: Qos = Qos()


@dataclass(frozen=True)
class Line:
    """One contract item's result: ``ok`` True (pass), False (fail) or None (not checked)."""

    item: str
    ok: Optional[bool]
    detail: str
    fix: str = ""

    def text(self) -> str:
        mark = {True: "pass", False: "FAIL", None: "skip"}[self.ok]
        tail = f" — fix: {self.fix}" if self.ok is False and self.fix else ""
        return f"{mark}  {self.item:<8}  {self.detail}{tail}"


class DriverCheck:
    """The contract of docs/robot.md, item by item, on what was observed of a driver."""

    #: realtime: the measured state rate may differ from rate_hz by this fraction
    RATE_TOLERANCE = 0.2

    def __init__(self, spec: CheckSpec) -> None:
        self.spec = spec

    def lines(self, obs: Observed) -> List[Line]:
        """One :class:`Line` per contract item, in the order of docs/robot.md."""
        reset = self._reset(obs)
        started = reset.ok is True
        return [reset, self._flow(obs, started), self._stamps(obs, started), self._state(obs, started),
                self._reward(obs, started), self._qos(obs), self._terminal(obs, started)]

    @staticmethod
    def passed(lines: Sequence[Line]) -> bool:
        return all(ln.ok is not False for ln in lines)

    def _line(self, key: str, ok: Optional[bool], detail: str) -> Line:
        return Line(key, ok, detail, ITEMS[key].fix)

    @staticmethod
    def _skipped(key: str, why: str = "the reset did not start an episode") -> Line:
        return Line(key, None, f"not checked: {why}")

    def _reset(self, obs: Observed) -> Line:
        name = obs.names.get("reset", "reset")
        if not obs.reset_found:
            return self._line("reset", False, f"no service {name}")
        if obs.reset_time is None:
            return self._line("reset", False, f"{name} did not answer within reset_timeout = "
                                              f"{self.spec.reset_timeout:g} s")
        if not obs.reset_success:
            return self._line("reset", False, f"{name} answered success: false ({obs.reset_message or 'no message'})")
        if not any(s.stamp >= obs.reset_stamp for s in obs.states):
            return self._line("reset", False, f"answered in {obs.reset_time:.3f} s, but no state stamped "
                                              f"{stamp_text(obs.reset_stamp)} (the answer's) or later followed")
        return self._line("reset", True, f"answered in {obs.reset_time:.3f} s with success: true")

    def _flow(self, obs: Observed, started: bool) -> Line:
        key = "lockstep" if self.spec.mode == "lockstep" else "rate"
        if not started:
            return self._skipped(key)
        if key == "lockstep":
            answered = {s.after for s in obs.states}
            n = len(obs.commands)
            for i in range(1, n + 1):
                if i not in answered:
                    return self._line(key, False, f"no new state after command {i} of {n} (waited "
                                                  f"state_timeout = {self.spec.state_timeout:g} s)")
            return self._line(key, True, f"a new state after each of {n} commands")
        times = np.array([s.at for s in obs.states if s.stamp >= obs.reset_stamp])
        if times.size < 3:
            return self._line(key, False, f"{times.size} states in {self._span(obs):.1f} s, expected "
                                          f"{self.spec.rate_hz:g} Hz")
        gaps = np.diff(times)
        rate, longest = 1.0 / max(float(np.median(gaps)), 1e-9), float(gaps.max())
        ok = abs(rate - self.spec.rate_hz) <= self.RATE_TOLERANCE * self.spec.rate_hz and \
            longest <= self.spec.state_timeout
        return self._line(key, ok, f"states at {rate:.1f} Hz (rate_hz {self.spec.rate_hz:g}), longest "
                                   f"gap {longest:.3f} s (state_timeout {self.spec.state_timeout:g} s)")

    @staticmethod
    def _span(obs: Observed) -> float:
        return (obs.commands[-1] - obs.commands[0]) if len(obs.commands) > 1 else 0.0

    def _stamps(self, obs: Observed, started: bool) -> Line:
        if not obs.states:
            return self._skipped("stamps", "no state arrived")
        n = len(obs.states)
        unset = [s for s in obs.states if s.stamp <= 0]
        if unset:
            return self._line("stamps", False, f"{len(unset)} of {n} states have stamp 0 (header.stamp not set)")
        for prev, s in zip(obs.states, obs.states[1:]):
            if s.stamp == prev.stamp:
                k = sum(1 for a, b in zip(obs.states, obs.states[1:]) if a.stamp == b.stamp)
                return self._line("stamps", False, f"repeated stamp {stamp_text(s.stamp)} ({k} of {n} "
                                                   f"states repeat the stamp before them)")
            if s.stamp < prev.stamp:
                return self._line("stamps", False, f"stamp went back: {stamp_text(s.stamp)} after "
                                                   f"{stamp_text(prev.stamp)}")
        return self._line("stamps", True, f"{n} states, stamps unique and increasing")

    def _state(self, obs: Observed, started: bool) -> Line:
        if not obs.states:
            return self._skipped("state", "no state arrived")
        n, dim = len(obs.states), self.spec.obs_dim
        wrong = [s for s in obs.states if s.size != dim]
        if wrong:
            sizes = sorted({s.size for s in wrong})
            return self._line("state", False, f"{len(wrong)} of {n} states have {', '.join(map(str, sizes))} "
                                              f"values, obs_dim is {dim}")
        bad = [s for s in obs.states if not s.finite]
        if bad:
            return self._line("state", False, f"{len(bad)} of {n} states have NaN or inf in x")
        return self._line("state", True, f"{n} states of {dim} finite values (obs_dim {dim})")

    def _reward(self, obs: Observed, started: bool) -> Line:
        if not self.spec.reward_from_driver:
            return Line("reward", None, "not checked: the reward node computes the rewards")
        if not started:
            return self._skipped("reward")
        states = [s for s in obs.states if s.stamp >= obs.reset_stamp]
        if not states:
            return self._skipped("reward", "no state arrived")
        missing = [t for t, s in enumerate(states) if s.stamp not in obs.rewards]
        if missing:
            t = missing[0]
            which = ("the reset state (t = 0)" if t == 0 else
                     "the terminal state" if states[t].terminal else f"t = {t}")
            return self._line("reward", False, f"no reward for {which}; {len(missing)} of {len(states)} "
                                               f"states have none (a reward carries its state's stamp)")
        values = [obs.rewards[s.stamp] for s in states]
        if not all(math.isfinite(v) for v in values):
            return self._line("reward", False, "a reward is NaN or inf")
        if not self.spec.negative_rewards_ok and min(values) < 0:
            return self._line("reward", False, f"a reward is {min(values):g} < 0 and learner.reward_transform "
                                               f"is none")
        return self._line("reward", True, f"a reward with the stamp of each of {len(states)} states, the reset "
                                          f"state included")

    def _qos(self, obs: Observed) -> Line:
        topics: List[Tuple[str, bool, Qos]] = [("state", True, self.spec.state_qos),
                                               ("command", False, self.spec.command_qos)]
        if self.spec.reward_from_driver:
            topics.append(("reward", True, self.spec.reward_qos))
        seen = []
        for key, driver_publishes, ours in topics:
            name = obs.names.get(key, key)
            ends = obs.endpoints.get(key, [])
            if not ends:
                side = "publisher" if driver_publishes else "subscription"
                return self._line("qos", False, f"no {side} of {name} (is the driver running, with these "
                                                f"names? mcem_run.remap maps yours)")
            for e in ends:
                why = qos_mismatch(e.qos, ours) if driver_publishes else qos_mismatch(ours, e.qos)
                if why:
                    return self._line("qos", False, f"{name} of {e.node}: {why}")
            seen.append(f"{name} ({len(ends)} {'publisher' if driver_publishes else 'subscription'}"
                        f"{'s' if len(ends) > 1 else ''})")
        return self._line("qos", True, f"compatible on {', '.join(seen)}")

    def _terminal(self, obs: Observed, started: bool) -> Line:
        if not started:
            return self._skipped("terminal")
        ends = [s for s in obs.states if s.terminal]
        if not ends:
            return Line("terminal", None, f"no terminal state in {len(obs.commands)} commands (run "
                                          f"longer with --steps N to see one)")
        if not ends[0].reason:
            return self._line("terminal", False, "a terminal state has no reason")
        return self._line("terminal", True, f"terminal after {ends[0].after} commands: {ends[0].reason}")
