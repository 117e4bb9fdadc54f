"""The controller's episode logic without ROS: phases, safety rules, de-duplication.

:class:`EpisodeSupervisor` takes the controller's inputs (an assignment, a state, the estop flag,
a reset answer, a timer tick), each with the time ``now`` [s, monotonic] passed in, and returns
what the controller must do as a list of actions (:class:`Command`, :class:`SafeCommand`,
:class:`SendReset`, :class:`PublishStep`, :class:`Event`, :class:`Later`, :class:`Log`). The
per-step math u = (theta + eps)^T phi(x) is :class:`mcem_ros.control.EpisodeRunner`'s.

Phases: idle -> resetting (reset sent, waiting for the start state) -> running -> idle.
Rules: theta changes only at episode boundaries; an assignment seen before (the latched
`policy` topic re-delivers its latest message, the learner re-publishes an assignment that has
not started) is ignored; a new assignment supersedes the running episode; estop holds the safe
command and aborts; no state for ``state_timeout`` -> safe command and abort; non-finite theta or
state is rejected; an assignment whose block_sizes differ from the features is rejected, and so is
one outside ``bounds`` (theta_bounds, max_theta_step from the last accepted theta, sigma within
half the box: :mod:`mcem_ros.learning.bounds`), whoever published it; a rejection is logged the
first time of its kind and then at most every :data:`REJECTION_LOG_EVERY` seconds with its count;
a reset answered by a system of another run is sent again; only this run's messages are acted on.

A driver that gets something wrong over and over: a state of the wrong length, non-finite, or
whose stamp is not after the last state's (repeated, going back, never set) is rejected and
reported like a rejected assignment (:class:`mcem_ros.control.repeats.Repeats`); an episode
whose states all had such stamps is aborted naming them, not as a plain stale state. After a
reset that failed or was not answered, the next one waits ``reset_backoff`` seconds, doubling
with each further failure up to ``reset_backoff_max``.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mcem_ros.control.repeats import EVERY as REJECTION_LOG_EVERY
from mcem_ros.control.repeats import Repeats, shown, stamp_text
from mcem_ros.control.runner import Assignment, EpisodeRunner, Rejection, check_assignment
from mcem_ros.control.supervisor_io import (
    ABORT,
    END,
    START,
    Action,
    Command,
    Event,
    Later,
    Log,
    PublishStep,
    ResetAnswer,
    SafeCommand,
    SendReset,
    StateIn,
)
from mcem_ros.core.episode import AbortCause
from mcem_ros.core.runscope import RunScope
from mcem_ros.learning.bounds import ThetaBounds

__all__ = ["REJECTION_LOG_EVERY", "ABORT", "END", "START", "IDLE", "RESETTING", "RUNNING", "Action", "Command",
           "EpisodeSupervisor", "Event", "Later", "Log", "PublishStep", "ResetAnswer", "SafeCommand", "SendReset",
           "StateIn"]

IDLE, RESETTING, RUNNING = "idle", "resetting", "running"
#: realtime: an episode is aborted once more than half of at least this many of its commands
#: were computed on a state already used (the driver publishes slower than rate_hz)
REUSE_MIN = 8

#: a rejected assignment of a kind already logged is logged again at most this often [s], with
#: the count since the last line


#: the timing modes: lockstep (one command per state, as it arrives) or realtime (a wall timer)
MODES = ("lockstep", "realtime")


class EpisodeSupervisor:
    """Decides, per input, what the controller does (see the module docstring).

    ``mode``: 'lockstep' (one command per state, acted on as it arrives) or 'realtime' (one
    command per tick on the latest state). ``reset_ready()`` tells whether the reset service is
    available. ``deploy_theta``: run that theta with sigma 0 in episodes of ``deploy_horizon``
    steps without a learner. ``bounds``: theta_bounds / max_theta_step every assignment (the
    deployed theta too) must keep (None: unbounded). ``reset_backoff`` / ``reset_backoff_max``:
    the wait before the reset after a failed one, doubled per further failure up to the maximum [s].
    """

    def __init__(self, runner: EpisodeRunner, *, mode: str = "lockstep", state_timeout: float = 1.0,
                 reset_timeout: float = 10.0, run_id: str = "",
                 reset_ready: Callable[[], bool] = lambda: True,
                 deploy_theta: np.ndarray | None = None, deploy_horizon: int = 2**31 - 1,
                 bounds: ThetaBounds | None = None, reset_backoff: float = 0.1,
                 reset_backoff_max: float = 2.0, rate_hz: float = 0.0) -> None:
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r}, allowed: 'lockstep', 'realtime'")
        for name, v in (("state_timeout", state_timeout), ("reset_timeout", reset_timeout),
                        ("reset_backoff", reset_backoff)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}, allowed: a finite value > 0 [s]")
        if not (isinstance(reset_backoff_max, (int, float)) and math.isfinite(reset_backoff_max)
                and reset_backoff_max >= reset_backoff):
            raise ValueError(f"reset_backoff_max = {reset_backoff_max!r}, allowed: a finite value "
                             f">= reset_backoff = {reset_backoff} [s]")
        self.runner = runner
        self.policy = runner.policy
        self.mode = mode
        self.lockstep = mode == "lockstep"
        self.state_timeout = float(state_timeout)
        self.reset_timeout = float(reset_timeout)
        self.reset_backoff, self.reset_backoff_max = float(reset_backoff), float(reset_backoff_max)
        self.reset_ready = reset_ready
        self.rate_hz = float(rate_hz)
        self.repeats = Repeats()  #: problems (and rejected assignments) reported per kind, with counts
        self._out: list[Action] = []
        self.scope = RunScope(run_id, adopt=True, warn=lambda text: self._log("warning", text))
        if bounds is not None and bounds.n != self.policy.n_theta:
            raise ValueError(f"theta_bounds are for {bounds.n} parameters, the controller's "
                             f"features need {self.policy.n_theta}")
        self.bounds = bounds
        if deploy_theta is not None:
            t = np.asarray(deploy_theta, dtype=float)
            problem = check_assignment(Assignment(0, 0, 0, 0, t, np.zeros_like(t)), self.policy.n_theta,
                                       bounds)
            if problem:
                raise ValueError(f"theta = {np.asarray(deploy_theta).tolist()} (deploy): {problem}")
            deploy_theta = t
        if not (isinstance(deploy_horizon, int) and 0 <= deploy_horizon <= 2**31 - 1):
            raise ValueError(f"deploy_horizon = {deploy_horizon!r}, allowed: an integer in [0, 2^31 - 1]")
        self.deploy_theta = deploy_theta
        self.deploy_horizon = deploy_horizon
        self.deploy_next = 0
        self.phase = IDLE
        self.estop = False
        self.pending: Any | None = None
        #: (episode id, assignment stamp) of the pending, running and last ended assignment
        self.pending_key: Any = None
        self.current_key: Any = None
        self.ended_key: Any = None
        self.current: Any | None = None
        self.last_theta: np.ndarray | None = None  #: theta of the last episode started
        #: theta of the last assignment accepted (max_theta_step is measured from it)
        self.accepted_theta: np.ndarray | None = deploy_theta
        self.latest: StateIn | None = None
        self.latest_time = 0.0
        self.reset_stamp = 0
        self.reset_sent = 0.0
        self.used_stamp = -1
        self.rejected_states = 0
        #: states since the last accepted one whose stamp was not after it, and the last such
        self.bad_stamps = 0
        self.bad_stamp_text = ""
        #: the last state rejected since the last accepted one: (cause, detail, stamp)
        self.refused: tuple[AbortCause, str, int] | None = None
        #: states of another run since the last accepted one, and that run's id
        self.foreign_states, self.foreign_run = 0, ""
        #: realtime: this episode's commands, and those computed on a state already used
        self.ep_commands = self.ep_reused = 0
        self.failed_resets = 0  #: resets in a row that failed or were not answered
        self.start_after = 0.0  #: no episode starts before this time (reset back-off)
        self._start_later = False  #: a Later(('start',)) is on its way

    # -- inputs -----------------------------------------------------------------------------
    def on_start(self, now: float) -> list[Action]:
        """After construction: starts the first deployment episode in deploy mode."""
        if self.deploy_theta is not None:
            self._try_start(now)
        return self._flush()

    def on_assignment(self, a: Any, stamp: int, now: float, *, run_id: str = "",
                      block_sizes: Sequence[int] = ()) -> list[Action]:
        """An assignment (an Assignment / EpisodeSpec) published at ``stamp`` [ns]."""
        if not self.scope.accepts(run_id, "policy"):
            return self._flush()
        key = (int(a.episode_id), int(stamp))
        problem = check_assignment(a, self.policy.n_theta, self.bounds, self.accepted_theta)
        if problem is None and len(block_sizes) and \
                tuple(int(b) for b in block_sizes) != tuple(self.policy.block_sizes):
            problem = Rejection("block_sizes", f"block_sizes {list(block_sizes)} differ from this "
                                               f"controller's features {list(self.policy.block_sizes)}")
        if problem:
            self._rejected(int(a.episode_id), problem, now)
            return self._flush()
        if key in (self.ended_key, self.current_key, self.pending_key):
            return self._flush()  # the same assignment delivered again
        self.accepted_theta = np.array(a.theta, dtype=float)
        self.pending, self.pending_key = a, key
        if self.phase == RUNNING:
            self._abort(AbortCause.SUPERSEDED, " by a new assignment", now)
        self._try_start(now)
        return self._flush()

    def on_state(self, s: StateIn, now: float) -> list[Action]:
        """A state of the system."""
        if s.run_id and not self.scope.accepts(s.run_id, "state"):
            self.foreign_states, self.foreign_run = self.foreign_states + 1, s.run_id
            return self._flush()
        bad = self._state_problem(s)
        if bad is not None:
            cause, detail = bad
            self.rejected_states += 1
            self.refused = (cause, detail, int(s.stamp))
            self._report("error", cause.value, f"state rejected: {cause.value}{detail}", now)
            # a state of the running episode (or the start state of the one resetting) ends it
            if self.phase == RUNNING or (self.phase == RESETTING and 0 < self.reset_stamp <= s.stamp):
                self._abort(cause, detail, now)
            return self._flush()
        if s.stamp <= 0 or (self.latest is not None and s.stamp <= self.latest.stamp):
            self._stamp_not_increasing(s, now)
            return self._flush()
        self.latest, self.latest_time = s, now
        self.bad_stamps = 0
        self.refused, self.foreign_states = None, 0
        if self.phase == RESETTING and s.stamp >= self.reset_stamp > 0:
            self._begin_running(now)
        if self.phase == RUNNING and self.lockstep:
            self._act(now)
        return self._flush()

    def on_estop(self, flag: bool, now: float) -> list[Action]:
        """The latched estop flag."""
        was, self.estop = self.estop, bool(flag)
        if self.estop and not was:
            self._log("warning", "estop: holding the safe command")
            self._out.append(SafeCommand())
            if self.phase != IDLE:
                self._abort(AbortCause.ESTOP, "", now)
        elif was and not self.estop:
            self._log("info", "estop cleared")
            self._try_start(now)
        return self._flush()

    def on_tick(self, now: float) -> list[Action]:
        """The controller's timer (realtime: one control period; lockstep: the watchdog)."""
        if self.estop:
            self._out.append(SafeCommand())
            return self._flush()
        if self.phase == RESETTING and now - self.reset_sent > self.reset_timeout:
            if self.bad_stamps:
                self._abort(AbortCause.STAMPS, self._bad_stamp_detail(), now)
            elif self._why_no_state(now):
                pass
            elif self.reset_stamp:
                self._abort(AbortCause.STALE_STATE, f": reset answered, but no state stamped "
                            f"{stamp_text(self.reset_stamp)} or later within {self.reset_timeout} s", now)
            else:
                self._abort(AbortCause.RESET_TIMEOUT, f" within {self.reset_timeout} s", now)
        elif self.phase == RUNNING:
            if now - self.latest_time > self.state_timeout:
                self._out.append(SafeCommand())
                if self.bad_stamps:
                    self._abort(AbortCause.STAMPS, self._bad_stamp_detail(), now)
                elif not self._why_no_state(now):
                    self._abort(AbortCause.STALE_STATE, f": none for {self.state_timeout} s", now)
            elif not self.lockstep:
                self._act(now)
        elif not self.lockstep:
            self._out.append(SafeCommand())
        return self._flush()

    def on_reset_answer(self, episode_id: int, answer: ResetAnswer | None, now: float) -> list[Action]:
        """The reset service answered the reset of ``episode_id`` (None: no response)."""
        if self.phase != RESETTING or self.current is None or self.current.episode_id != episode_id:
            return self._flush()
        if answer is not None and not answer.success and answer.run_id and answer.run_id != self.scope.own:
            # a system of another run on the same service name answered first: ask again
            # (resetting an episode twice gives the same start state)
            self._out.append(Later(0.01, ("reset", episode_id)))
            return self._flush()
        if answer is None or not answer.success:
            self._abort(AbortCause.RESET_FAILED,
                        f": {answer.message if answer is not None else 'no response'}", now)
            return self._flush()
        self.reset_stamp = max(1, int(answer.stamp))
        if self.refused is not None and self.refused[2] >= self.reset_stamp:
            self._abort(self.refused[0], self.refused[1], now)  # the start state itself is unusable
            return self._flush()
        if self.latest is not None and self.latest.stamp >= self.reset_stamp:
            self._begin_running(now)
            if self.lockstep:
                self._act(now)
        return self._flush()

    def on_retry(self, what: tuple[Any, ...], now: float) -> list[Action]:
        """A :class:`Later` came due."""
        if what[0] == "start":
            self._start_later = False
            self._try_start(now)
        elif what[0] == "reset":
            if self.phase == RESETTING and self.current is not None and self.current.episode_id == what[1]:
                self._send_reset()
        else:
            raise ValueError(f"retry {what!r}: allowed ('start',), ('reset', episode_id)")
        return self._flush()

    # -- episode life cycle -----------------------------------------------------------------
    def _try_start(self, now: float) -> None:
        if self.pending is None and self.deploy_theta is not None and self.phase == IDLE:
            a = Assignment(self.deploy_next, 0, self.deploy_horizon, 0, self.deploy_theta,
                           np.zeros_like(self.deploy_theta))
            self.deploy_next += 1
            self.pending, self.pending_key = a, ("deploy", a.episode_id)
        if self.phase != IDLE or self.estop or self.pending is None:
            return
        if now < self.start_after:  # back-off after failed resets
            if not self._start_later:
                self._start_later = True
                self._out.append(Later(self.start_after - now, ("start",)))
            return
        if not self.reset_ready():
            self._log("info", "waiting for the reset service", 5.0)
            self._out.append(Later(0.1, ("start",)))
            return
        self.current, self.pending = self.pending, None
        self.current_key, self.pending_key = self.pending_key, None
        self.phase, self.reset_sent, self.reset_stamp = RESETTING, now, 0
        # stamps must increase within an episode: a driver restarted between episodes may
        # start its clock again
        self.latest, self.bad_stamps = None, 0
        self._event(START, 0, False, "")
        self._send_reset()

    def _send_reset(self) -> None:
        c = self.current
        assert c is not None  # only sent while an episode is current
        self._out.append(SendReset(int(c.episode_id), int(c.run_seed), self.scope.own))

    def _begin_running(self, now: float) -> None:
        assert self.current is not None  # RESETTING always has a current episode
        self.runner.start(self.current)
        self.last_theta = self.current.theta
        self.phase, self.used_stamp = RUNNING, -1
        self.ep_commands = self.ep_reused = 0
        self.latest_time = now
        self.failed_resets, self.start_after = 0, 0.0

    def _act(self, now: float) -> None:
        """One control step on the latest state."""
        s = self.latest
        assert s is not None  # RUNNING is entered only after a state arrived
        if self.lockstep and s.stamp <= self.used_stamp:
            return  # each state is used once in lockstep
        if not self.lockstep and self._reused(s, now):
            return
        self.used_stamp = s.stamp
        out = self.runner.step(np.asarray(s.x, dtype=float))
        self._out.append(PublishStep(out, s, self.current, self.scope.own))
        if s.terminal and self.runner.t == 1:
            # the start state ends the episode: not one command applied, nothing to learn from
            self._abort(AbortCause.TERMINAL_AT_RESET, f": the state the reset started from is terminal "
                        f"({s.reason or 'no reason'}); no command was applied", now)
            return
        if s.terminal or out.last:
            self._event(END, self.runner.t, s.terminal, s.reason if s.terminal else "")
            self._end_episode(now)
            return
        self._out.append(Command(out.u_applied, s.stamp))

    def _reused(self, s: StateIn, now: float) -> bool:
        """Realtime: count this tick's command, and whether its state was used before; True
        (the episode is aborted) once more than half of at least REUSE_MIN commands were."""
        self.ep_commands += 1
        if s.stamp > self.used_stamp:
            return False
        self.ep_reused += 1
        n, k = self.ep_commands, self.ep_reused
        rate = f" = {self.rate_hz:g} Hz" if self.rate_hz else ""
        self._report("warning", "state reused", f"state {stamp_text(s.stamp)} used for another command: no "
                     f"new state within the control period (rate_hz{rate})", now)
        if n >= REUSE_MIN and 2 * k > n:
            self._abort(AbortCause.STATE_REUSED, f": {k} of {n} commands on a state already used (the driver "
                        f"publishes state slower than rate_hz{rate}: publish at rate_hz, or set "
                        f"controller.rate_hz to the driver's rate)", now)
            return True
        return False

    def _why_no_state(self, now: float) -> bool:
        """No usable state came: abort naming why when states did arrive but were refused (of
        another run, wrong length, not finite); False when none arrived at all."""
        if self.foreign_states:
            self._abort(AbortCause.FOREIGN_RUN, f": {self.foreign_states} states of run '{self.foreign_run}', "
                        f"none of this run ('{self.scope.own}') — a driver must put the run_id of the "
                        f"reset request on its states, or leave it empty", now)
        elif self.refused is not None:
            self._abort(self.refused[0], self.refused[1], now)
        else:
            return False
        return True

    def _abort(self, cause: AbortCause, detail: str, now: float) -> None:
        reason = cause.value + detail
        later = ""
        if cause in (AbortCause.RESET_FAILED, AbortCause.RESET_TIMEOUT):
            self.failed_resets += 1
            delay = min(self.reset_backoff_max, self.reset_backoff * 2.0 ** (self.failed_resets - 1))
            self.start_after = now + delay
            later = f"; the next reset in {delay:g} s"
        self._report("warning", "abort " + cause.value, f"episode {self.current.episode_id if self.current else '-'} "
                                                        f"aborted: {reason}{later}", now)
        if self.current is not None:
            self._event(ABORT, self.runner.t if self.phase == RUNNING else 0, False, reason)
        self._out.append(SafeCommand())
        self._end_episode(now)

    def _end_episode(self, now: float) -> None:
        if self.current is not None:
            self.ended_key = self.current_key
        self.runner.stop()
        self.phase, self.current = IDLE, None
        self._try_start(now)

    @property
    def rejections(self) -> dict[str, int]:
        """Rejected assignments per kind."""
        return {k[len("policy "):]: n for k, n in self.repeats.counts.items() if k.startswith("policy ")}

    @property
    def rejected_policies(self) -> int:
        """Assignments rejected so far, of every kind."""
        return sum(self.rejections.values())

    def _rejected(self, episode_id: int, problem: Rejection, now: float) -> None:
        """Count a rejected assignment; log the first of its kind, then at most every
        REJECTION_LOG_EVERY seconds with the count since the last line."""
        due = self.repeats.note("policy " + problem.kind, now)
        if due is None:
            return
        since, n = due
        count = "" if n == 1 else (f" ({since} policies rejected as '{problem.kind}' since the "
                                   f"last line, {n} in all)")
        self._log("error", f"policy for episode {episode_id} rejected ({problem}); keeping the "
                           f"last good theta{count}")

    # -- what is wrong with a state ----------------------------------------------------------
    def _state_problem(self, s: StateIn) -> tuple[AbortCause, str] | None:
        """(cause, detail) when ``s`` cannot be used: wrong length or not finite."""
        n = self.policy.obs_dim
        if len(s.x) != n:
            return AbortCause.STATE_SIZE, f" {len(s.x)} values, expected obs_dim = {n}"
        if not all(math.isfinite(v) for v in s.x):
            return AbortCause.NON_FINITE, f": x = {shown(s.x)}"
        return None

    def _stamp_not_increasing(self, s: StateIn, now: float) -> None:
        """A state whose stamp is not after the last accepted one: dropped, counted, reported."""
        self.bad_stamps += 1
        if s.stamp <= 0:
            kind, self.bad_stamp_text = "unset", "got 0 (header.stamp not set)"
        else:
            assert self.latest is not None  # a positive stamp is only refused after an accepted one
            kind = "repeated" if s.stamp == self.latest.stamp else "backwards"
            self.bad_stamp_text = f"got {stamp_text(s.stamp)}, last {stamp_text(self.latest.stamp)}"
        self._report("warning", "stamp " + kind, f"{AbortCause.STAMPS.value}: {self.bad_stamp_text} "
                                                 f"({kind}); the state is dropped", now)

    def _bad_stamp_detail(self) -> str:
        return f": {self.bad_stamp_text} ({self.bad_stamps} states since the last new one)"

    # -- output -----------------------------------------------------------------------------
    def _report(self, level: str, kind: str, text: str, now: float) -> None:
        """Log ``text`` the first time a problem of ``kind`` happens, then at most every
        REJECTION_LOG_EVERY seconds with the counts."""
        line = self.repeats.line(kind, text, now)
        if line:
            self._log(level, line)

    def _event(self, kind: int, steps: int, terminal: bool, reason: str) -> None:
        self._out.append(Event(kind, self.current, steps, terminal, reason, self.scope.own))

    def _log(self, level: str, text: str, throttle: float = 0.0) -> None:
        self._out.append(Log(level, text, throttle))

    def _flush(self) -> list[Action]:
        out, self._out = self._out, []
        return out
