"""A driver before a run: what `mcem run --driver external` waits for (:class:`DriverWait`),
what the ROS graph must show of it before the run starts (:func:`graph_problems`: the types on
its names, one driver per worker, compatible QoS; `mcem run` refuses a driver that breaks one),
and the verdict of `mcem check-driver` (:class:`DriverCheck`) on what it observed
(:class:`Observed`).

`mcem check-driver` does not judge the driver by rules of its own: it runs whole episodes with
the run's own objects (the controller's :class:`~mcem_ros.control.supervisor.EpisodeSupervisor`,
the learner's :class:`~mcem_ros.control.intake.EpisodeIntake` and learner), and each probed
episode comes out usable or with the cause the run would name (:class:`EpisodeSeen`). An item
FAILs when the run would not work (no probed episode usable, or :func:`graph_problems` refuses
the driver); it WARNs when something is odd but the run works. No ROS here; tested without
DDS in ``test/test_preflight.py``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mcem_ros.control.contract import CHECK, DOC, ITEMS, Qos, qos_mismatch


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
        self.missing: list[Need] = list(needs)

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


# -- what the graph shows of a driver --------------------------------------------------------------
#: the message (service) type of each contract name
TYPES = {"state": "mcem_msgs/msg/StateVector", "command": "mcem_msgs/msg/CommandVector",
         "reward": "mcem_msgs/msg/Reward", "reset": "mcem_msgs/srv/ResetEpisode"}
#: whether the driver publishes (True) or subscribes (False) each contract topic
DRIVER_PUBLISHES = {"state": True, "command": False, "reward": True}


@dataclass(frozen=True)
class Endpoint:
    """Another node's publisher or subscription on a topic, and its QoS."""

    node: str
    qos: Qos


@dataclass
class DriverGraph:
    """What the ROS graph shows of one worker's driver, per contract key ('state', 'command',
    'reward', 'reset'): its absolute name, the driver's endpoints there (the publishers of state
    and reward, the subscriptions of command; not the run's own nodes), the types the graph
    knows for that name, and the nodes that serve reset."""

    names: dict[str, str]
    endpoints: dict[str, list[Endpoint]] = field(default_factory=dict)
    types: dict[str, list[str]] = field(default_factory=dict)
    servers: list[str] = field(default_factory=list)
    remap: Mapping[str, str] = field(default_factory=dict)
    undiscovered: int = 0  #: endpoints on these names whose node the graph does not name yet


def graph_problems(g: DriverGraph, ours: Mapping[str, Qos]) -> dict[str, str]:
    """What makes a run with this driver impossible, per item ('types', 'drivers', 'qos'), one
    line each: a name whose type is not the contract's, more than one driver on a worker's
    names, an endpoint whose QoS never matches the stack's (``ours``: the stack's QoS per
    topic key). `mcem run` refuses to start on any of them, and `mcem check-driver` FAILs."""
    out: dict[str, str] = {}
    for key, want in TYPES.items():
        if key not in g.names:
            continue
        other = [t for t in g.types.get(key, []) if t != want]
        if other:
            name = g.names[key]
            how = (f"mcem_run.remap.{key}: {g.remap[key]}" if key in g.remap else
                   f"the contract name {key}; mcem_run.remap.{key} maps it to the driver's name")
            out["types"] = (f"{name} has type {other[0]}, but the run's {key} is {want} ({how}): map "
                            f"{key} to a name of type {want}")
            break
    for key, what in (("state", "publishers"),):
        nodes = sorted({e.node for e in g.endpoints.get(key, [])})
        if key in g.names and len(nodes) > 1:
            out["drivers"] = _two_drivers(g.names[key], what, nodes)
            break
    servers = sorted(set(g.servers))
    if "drivers" not in out and len(servers) > 1:
        out["drivers"] = _two_drivers(g.names.get("reset", "reset"), "servers", servers)
    for key, publishes in DRIVER_PUBLISHES.items():
        if key not in ours or key not in g.names:
            continue
        for e in g.endpoints.get(key, []):
            why = qos_mismatch(e.qos, ours[key]) if publishes else qos_mismatch(ours[key], e.qos)
            if why:
                out["qos"] = (f"incompatible QoS on {g.names[key]} with the "
                              f"{'publisher' if publishes else 'subscription'} of {e.node}: {why}; no "
                              f"messages pass between them — fix: {ITEMS['qos'].fix} ({DOC})")
                break
        if "qos" in out:
            break
    return out


def _two_drivers(name: str, what: str, nodes: Sequence[str]) -> str:
    return (f"{name} has {len(nodes)} {what}: {nodes[0]} and {', '.join(nodes[1:])} — one driver per "
            f"worker: stop {nodes[1]}, or give each driver a worker namespace of its own (--workers)")


# -- the verdict of mcem check-driver ----------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeSeen:
    """One probed episode as the run's objects judged it: ``cause`` '' (usable) or the category
    the learner's no-progress stop counts (:func:`mcem_ros.control.dispatch.category`), with
    ``detail`` the run's own words; its steps, how it ended (terminal state and its reason)."""

    episode_id: int
    cause: str = ""
    detail: str = ""
    steps: int = 0
    terminal: bool = False
    reason: str = ""

    @property
    def usable(self) -> bool:
        return not self.cause


@dataclass
class Observed:
    """Everything `mcem check-driver` saw: the graph, the probed episodes, the time each reset
    took to answer [s], the arrival times of the states of running episodes [s], and the
    warnings and errors the run's objects logged on the way."""

    graph: DriverGraph
    reset_found: bool = True
    episodes: list[EpisodeSeen] = field(default_factory=list)
    reset_times: list[float] = field(default_factory=list)
    state_times: list[list[float]] = field(default_factory=list)
    logs: list[str] = field(default_factory=list)
    finished: bool = True  #: every probed episode was judged before the probe's deadline

    @property
    def names(self) -> dict[str, str]:
        return self.graph.names


@dataclass(frozen=True)
class CheckSpec:
    """What the run expects (the config's): mode, obs_dim, rate_hz, timeouts, whether the driver
    publishes the rewards (no reward node), and the QoS the stack uses on each topic."""

    mode: str
    obs_dim: int
    rate_hz: float
    reset_timeout: float
    state_timeout: float
    reward_from_driver: bool
    state_qos: Qos = Qos()
    command_qos: Qos = Qos()
    reward_qos: Qos = Qos()

    def qos(self) -> dict[str, Qos]:
        """The stack's QoS per topic the driver uses."""
        out = {"state": self.state_qos, "command": self.command_qos}
        if self.reward_from_driver:
            out["reward"] = self.reward_qos
        return out


PASS, WARN, FAIL, SKIP = "pass", "WARN", "FAIL", "skip"


@dataclass(frozen=True)
class Line:
    """One contract item's result: ``mark`` pass, WARN (odd, the run works), FAIL (the run would
    not work) or skip (not checked)."""

    item: str
    mark: str
    detail: str
    fix: str = ""

    @property
    def ok(self) -> bool | None:
        """True (pass or WARN), False (FAIL), None (skip)."""
        return None if self.mark == SKIP else self.mark != FAIL

    def text(self) -> str:
        tail = f" — fix: {self.fix}" if self.mark in (FAIL, WARN) and self.fix else ""
        return f"{self.mark:<4}  {self.item:<8}  {self.detail}{tail}"


#: the item of docs/robot.md each cause of an unusable episode belongs to ('flow': lockstep or
#: rate, by the mode)
ITEM_OF = {"reset failed": "reset", "reset not answered": "reset", "stale state": "flow",
           "state reused": "rate", "missing steps": "flow", "state stamp not increasing": "stamps",
           "non-finite state": "state", "state has": "state", "state of another run": "state",
           "missing reward for t = 0": "reward", "missing rewards": "reward", "rejected": "reward",
           "terminal at the reset": "terminal"}
ORDER = ("types", "drivers", "qos", "reset", "lockstep", "rate", "stamps", "state", "reward", "terminal")


class DriverCheck:
    """The verdict on what was observed: one line per item of docs/robot.md."""

    #: realtime: a measured state rate this far (a fraction) from rate_hz is worth a warning
    RATE_TOLERANCE = 0.2
    #: a reset answered later than this fraction of reset_timeout is worth a warning
    SLOW_RESET = 0.5

    def __init__(self, spec: CheckSpec) -> None:
        self.spec = spec

    @property
    def flow(self) -> str:
        return "lockstep" if self.spec.mode == "lockstep" else "rate"

    def lines(self, obs: Observed) -> list[Line]:
        """One :class:`Line` per item, in the order of docs/robot.md, and the episodes' line."""
        marks: dict[str, Line] = {}
        for item, text in graph_problems(obs.graph, self.spec.qos()).items():
            marks[item] = self._line(item, FAIL, text, fix=False)
        if not obs.reset_found:
            marks.setdefault("reset", self._line("reset", FAIL, f"no service {obs.names.get('reset', 'reset')}"))
        elif obs.episodes:
            self._episodes(obs, marks)
        for item, line in self._warnings(obs).items():
            marks.setdefault(item, line)
        probed = bool(obs.episodes)
        for item in ORDER:
            if item in marks:
                continue
            if item in ("lockstep", "rate") and item != self.flow:
                continue
            if item in ("types", "drivers", "qos"):
                marks[item] = Line(item, PASS, self._graph_pass(obs, item))
            elif probed and obs.reset_found:
                marks[item] = Line(item, PASS, self._pass(obs, item))
            else:
                marks[item] = Line(item, SKIP, "not checked: no episode was probed")
        if not self.spec.reward_from_driver and marks["reward"].mark == PASS:
            marks["reward"] = Line("reward", PASS, "the reward node computes the rewards")
        out = [marks[k] for k in ORDER if k in marks]
        n, ok = len(obs.episodes), sum(e.usable for e in obs.episodes)
        if n:
            mark = PASS if ok == n else WARN if ok else FAIL
            detail = f"{ok} of {n} probed episodes usable, as the run's controller and learner judge them"
            if not obs.finished:
                mark, detail = FAIL, detail + "; the probe ran out of time before the others ended"
            out.append(Line("episodes", mark, detail))
        return out

    @staticmethod
    def passed(lines: Sequence[Line]) -> bool:
        return all(ln.mark != FAIL for ln in lines)

    def _line(self, item: str, mark: str, detail: str, fix: bool = True) -> Line:
        key = self.flow if item == "flow" else item
        return Line(key, mark, detail, ITEMS[key].fix if fix and key in ITEMS else "")

    def _episodes(self, obs: Observed, marks: dict[str, Line]) -> None:
        """An item with unusable episodes FAILs when none was usable (the run stops after
        max_unusable of them in a row), and WARNs when some were."""
        n, ok = len(obs.episodes), sum(e.usable for e in obs.episodes)
        by: dict[str, list[EpisodeSeen]] = {}
        for e in obs.episodes:
            if not e.usable:
                by.setdefault(ITEM_OF.get(e.cause, "flow"), []).append(e)
        for item, eps in by.items():
            key = self.flow if item == "flow" else item
            if key in marks:
                continue
            last = eps[-1]
            what = f"{len(eps)} of {n} episodes unusable: {last.detail or last.cause}"
            marks[key] = self._line(item, WARN if ok else FAIL,
                                    what + ("" if not ok else " (the others were usable: the run works)"))

    def _warnings(self, obs: Observed) -> dict[str, Line]:
        """What is odd although the episodes were usable."""
        out: dict[str, Line] = {}
        slow = [t for t in obs.reset_times if t > self.SLOW_RESET * self.spec.reset_timeout]
        if slow:
            out["reset"] = self._line("reset", WARN, f"answered in {max(slow):.2f} s, close to reset_timeout = "
                                                     f"{self.spec.reset_timeout:g} s (later, and the run "
                                                     f"aborts the episode)")
        stamps = [ln for ln in obs.logs if "state stamp not increasing" in ln]
        if stamps:
            out["stamps"] = self._line("stamps", WARN, f"states dropped: {stamps[-1]}")
        ends = [e for e in obs.episodes if e.usable and e.terminal and not e.reason]
        if ends:
            out["terminal"] = Line("terminal", WARN, f"{len(ends)} terminal states without a reason (the run "
                                                     f"works; a reason says why an episode ended)",
                                   ITEMS["terminal"].fix)
        if self.spec.mode == "realtime":
            gaps = np.concatenate([np.diff(t) for t in obs.state_times if len(t) > 1] or [np.zeros(0)])
            if gaps.size >= 2:
                rate = 1.0 / max(float(np.median(gaps)), 1e-9)
                if abs(rate - self.spec.rate_hz) > self.RATE_TOLERANCE * self.spec.rate_hz:
                    out["rate"] = self._line("rate", WARN, f"states at {rate:.1f} Hz, rate_hz is "
                                                           f"{self.spec.rate_hz:g}")
        reused = [ln for ln in obs.logs if "used for another command" in ln]
        if reused and "rate" not in out:
            out["rate"] = self._line("rate", WARN, reused[-1])
        return out

    def _graph_pass(self, obs: Observed, item: str) -> str:
        g = obs.graph
        if item == "types":
            return "the types on " + ", ".join(g.names[k] for k in TYPES if k in g.names) + " are the contract's"
        if item == "drivers":
            return "one driver: " + (", ".join(sorted({e.node for es in g.endpoints.values() for e in es}
                                                      | set(g.servers))) or "none seen")
        seen = [f"{g.names[k]} ({len(g.endpoints.get(k, []))} "
                f"{'publisher' if p else 'subscription'}{'s' if len(g.endpoints.get(k, [])) != 1 else ''})"
                for k, p in DRIVER_PUBLISHES.items() if k in self.spec.qos()]
        return "compatible on " + ", ".join(seen)

    def _pass(self, obs: Observed, item: str) -> str:
        eps = obs.episodes
        if item == "reset":
            return (f"{len(obs.reset_times)} resets answered, the slowest in "
                    f"{max(obs.reset_times, default=0.0):.3f} s (reset_timeout {self.spec.reset_timeout:g} s)")
        if item == "lockstep":
            return f"a new state after each command, {sum(e.steps for e in eps)} steps"
        if item == "rate":
            return f"a new state for each command at rate_hz {self.spec.rate_hz:g}"
        if item == "stamps":
            return "every state stamped anew, increasing"
        if item == "state":
            return f"every state of {self.spec.obs_dim} finite values (obs_dim {self.spec.obs_dim})"
        if item == "reward":
            return "a usable reward with the stamp of every state, the reset state included"
        ends = [e for e in eps if e.terminal]
        if ends:
            return f"terminal after {ends[-1].steps - 1} commands: {ends[-1].reason or 'no reason'}"
        return f"episodes ran to their horizon ({max(e.steps for e in eps)} steps) without a terminal state"
