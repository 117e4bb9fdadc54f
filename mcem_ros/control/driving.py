"""The rules of a driver of the stack (:class:`DriverRules`, no ROS): what the driver kit's node
(:class:`mcem_ros.driver.kit.Driver`) serves and refuses, and the stamps it gives.

- stamps unique and increasing: sim time in lockstep (:data:`FIRST_STAMP`, then ``dt`` more per
  state), the wall clock in realtime (never the same stamp twice);
- run identity: a reset of another run than the ``scope``'s is refused; a command of another run,
  or of another run than the episode's, is ignored;
- a command that is not ``action_dim`` finite values is rejected (counted), the others clipped;
- realtime: the held command, the safe one after ``command_timeout`` s without a command
  (:class:`mcem_ros.control.hold.CommandHold`);
- ``max_steps`` ends an episode with reason 'time limit'.

Every method takes the time it acts at, so that the rules run on any clock.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mcem_ros.control.hold import CommandHold
from mcem_ros.control.repeats import shown
from mcem_ros.core.runscope import RunScope
from mcem_ros.models.base import TIME_LIMIT

#: stamp of the first state in lockstep (sim time) [ns]
FIRST_STAMP = 1_000_000_000

#: what a driver's start and step return: (x, reward, terminal, reason[, native])
Result = Sequence[Any]


class DriverRules:
    """One driver's episode: its state, the run it serves, the command it applies and the stamp
    of its next state. ``saturate`` clips a command to the driver's limits; ``scope`` is the
    driver's `run_id` (:class:`mcem_ros.core.runscope.RunScope`)."""

    def __init__(self, *, obs_dim: int, action_dim: int, mode: str, dt: float, max_steps: int,
                 safe_u: np.ndarray, saturate: Callable[[np.ndarray], np.ndarray],
                 command_timeout: float, scope: RunScope) -> None:
        self.obs_dim, self.action_dim, self.mode, self.max_steps = obs_dim, action_dim, mode, int(max_steps)
        self.safe_u, self.saturate, self.scope = safe_u, saturate, scope
        self.dt_ns = int(round(dt * 1e9))
        self.now_ns = FIRST_STAMP  #: the stamp of the latest state [ns]
        self.serving = scope.own  #: run of the current episode
        self.x: np.ndarray | None = None  #: the latest observation (None: no episode)
        self.r, self.native = 0.0, math.nan  #: the rewards that arrived with it
        self.t = 0  #: steps of the episode
        self.terminal = False
        self.reason = ""
        self.hold = CommandHold(safe_u, float(command_timeout))  #: realtime: what is applied
        self.u = safe_u.copy()  #: the command held (realtime)
        self.rejected = 0  #: commands refused

    @property
    def running(self) -> bool:
        """An episode is on and has not ended."""
        return self.x is not None and not self.terminal

    def reset(self, run_id: str) -> str:
        """A reset request of ``run_id``: '' when it is served (the episode starts over on the
        safe command), else the answer's message."""
        if not self.scope.accepts(run_id, "reset"):
            return f"this system serves run '{self.scope.own}', not '{run_id}'"
        self.serving = run_id
        self.t = 0
        self.hold.reset()
        self.u = self.safe_u.copy()
        return ""

    def command(self, run_id: str, u: Sequence[float], now: float) -> tuple[np.ndarray | None, str]:
        """A command of ``run_id`` at ``now`` [s]: (the clipped command to step with at once, in
        lockstep; None in realtime, where it is held, or when it is not taken) and the line of
        a rejected command ('' otherwise)."""
        if not self.scope.accepts(run_id, "command") or (run_id and self.serving and run_id != self.serving):
            return None, ""
        v = np.asarray(u, dtype=float)
        if v.shape != (self.action_dim,) or not np.isfinite(v).all():
            self.rejected += 1
            return None, f"command rejected: u must be {self.action_dim} finite values, got {shown(u)}"
        v = self.saturate(v)
        if self.mode == "lockstep":
            return v, ""
        self.hold.take(v, now)
        self.u = v
        return None, ""

    def held(self, now: float) -> tuple[np.ndarray, bool]:
        """Realtime: the command to step with at ``now`` [s], and whether the held one has just
        timed out (the safe command from now on)."""
        was = self.hold.expired
        self.u = self.hold.current(now)
        return self.u, self.hold.expired and not was

    def set_state(self, result: Result) -> str:
        """The system is now in the state of ``result``; '' or the line of a state of the wrong
        length."""
        x, r, terminal, reason, *native = result
        self.x = np.asarray(x, dtype=float).ravel()
        self.r = float(r)
        self.native = float(native[0]) if native else math.nan
        self.terminal = bool(terminal)
        self.reason = (str(reason) or "terminal") if self.terminal else ""
        if self.x.size != self.obs_dim:
            return f"the driver gave a state of {self.x.size} values, obs_dim is {self.obs_dim}"
        return ""

    def stepped(self, result: Result) -> str:
        """One step arrived at the state of ``result`` (an episode at ``max_steps`` ends with
        reason 'time limit'); what :meth:`set_state` says."""
        self.t += 1
        problem = self.set_state(result)
        if not self.terminal and self.max_steps and self.t >= self.max_steps:
            self.terminal, self.reason = True, TIME_LIMIT
        return problem

    def failed(self) -> None:
        """The driver's own code failed: no episode (the controller aborts it)."""
        self.x = None

    def next_stamp(self, wall_ns: int) -> int:
        """The stamp of the next state: ``dt`` later in lockstep, ``wall_ns`` in realtime (but
        after the last one) [ns]."""
        if self.mode == "lockstep":
            self.now_ns += self.dt_ns
        else:
            self.now_ns = max(int(wall_ns), self.now_ns + 1)
        return self.now_ns


__all__ = ["FIRST_STAMP", "DriverRules", "Result"]
