"""The episodes `mcem check-driver` runs, with the run's own objects and no ROS.

A :class:`Probe` is a run of one worker in miniature: the controller's
:class:`~mcem_ros.control.supervisor.EpisodeSupervisor` drives the episodes (the same reset
requests, episode commands with ``safe: false``, the safe command only where the controller
sends it, the same timeouts and state checks), and the learner's
:class:`~mcem_ros.control.intake.EpisodeIntake`, :class:`~mcem_ros.control.dispatch.Dispatcher`
and learner judge each episode as the run would: usable, or unusable with the cause the run's
no-progress stop names. The command feeds it what arrives and carries out the actions it returns
(:class:`~mcem_ros.control.supervisor_io.Command`, ``SafeCommand``, ``SendReset``, ``Later``);
the verdict is :class:`mcem_ros.control.preflight.DriverCheck`'s on :attr:`Probe.seen`.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from mcem_ros.control.assembly import StepRecord
from mcem_ros.control.dispatch import Assign, Dispatcher, Links, category
from mcem_ros.control.intake import EpisodeIntake
from mcem_ros.control.preflight import EpisodeSeen
from mcem_ros.control.supervisor import ABORT, START, EpisodeSupervisor, Event, Log, PublishStep, SendReset
from mcem_ros.control.supervisor_io import Action, ResetAnswer, StateIn
from mcem_ros.core.episode import Episode
from mcem_ros.core.runscope import RunScope


class _Judged:
    """The learner, as the dispatcher sees it, noting what became of each episode it is told."""

    def __init__(self, learner: Any, out: list[EpisodeSeen], ends: dict[int, Any]) -> None:
        self.learner, self.out, self.ends = learner, out, ends

    @property
    def iteration(self) -> int:
        return int(self.learner.iteration)

    @iteration.setter
    def iteration(self, value: int) -> None:
        self.learner.iteration = value

    def ask(self) -> Any:
        return self.learner.ask()

    def tell(self, episode: Episode) -> object:
        steps, terminal, reason = self.ends.get(int(episode.episode_id), (len(episode.r), False, ""))
        try:
            told = self.learner.tell(episode)
        except ValueError as exc:
            self.out.append(EpisodeSeen(int(episode.episode_id), "rejected", str(exc), steps, terminal, reason))
            raise
        self.out.append(EpisodeSeen(int(episode.episode_id), "", "", steps, terminal, reason))
        return told

    def retry(self, episode_id: int) -> bool:
        return bool(self.learner.retry(episode_id))

    def drop(self, episode_id: int, reason: str = "") -> bool:
        return bool(self.learner.drop(episode_id, reason))


class Probe:
    """``episodes`` episodes of ``learner`` run by ``sup`` and judged by the run's intake
    (``reward_timeout`` [s]); ``run_id`` is the probe's (the supervisor's own)."""

    def __init__(self, sup: EpisodeSupervisor, learner: Any, episodes: int, reward_timeout: float,
                 block_sizes: Any = ()) -> None:
        if episodes < 1:
            raise ValueError(f"episodes = {episodes}: at least 1")
        self.sup, self.episodes = sup, int(episodes)
        self.seen: list[EpisodeSeen] = []
        self.logs: list[str] = []
        self.reset_times: list[float] = []
        self.state_times: list[list[float]] = []
        self._ends: dict[int, Any] = {}
        self._reset_sent: dict[int, float] = {}
        self._stamp = 0
        self.block_sizes = tuple(block_sizes)
        self.dispatch = Dispatcher([""], _Judged(learner, self.seen, self._ends), startup_grace=0.0,
                                   policy_subscribers=0, resend_after=1e9, max_unusable=0,
                                   steps_link_window=0.0)
        self.intake = EpisodeIntake(self.dispatch, reward_timeout)
        self.scope = RunScope(sup.scope.own)  #: the learner's: rewards of this run (or none) only

    @property
    def done(self) -> bool:
        return len(self.seen) >= self.episodes

    # -- inputs ----------------------------------------------------------------------------------
    def start(self, now: float) -> list[Action]:
        return self._carry(self.sup.on_start(now), now) + self._assign(now)

    def state(self, s: StateIn, now: float) -> list[Action]:
        if self.sup.phase == "running" and self.state_times:
            self.state_times[-1].append(now)
        return self._carry(self.sup.on_state(s, now), now)

    def reward(self, stamp_ns: int, reward: float, native: float, run_id: str) -> None:
        if self.scope.accepts(run_id, "reward"):
            self.intake.reward("", stamp_ns, reward, native)

    def tick(self, now: float) -> list[Action]:
        out = self._carry(self.sup.on_tick(now), now)
        return out + self._collect(now)

    def reset_answer(self, episode_id: int, answer: ResetAnswer | None, now: float) -> list[Action]:
        sent = self._reset_sent.pop(episode_id, None)
        if answer is not None and answer.success and sent is not None:
            self.reset_times.append(now - sent)
        return self._carry(self.sup.on_reset_answer(episode_id, answer, now), now)

    def retry(self, what: Any, now: float) -> list[Action]:
        return self._carry(self.sup.on_retry(what, now), now)

    # -- the run's bookkeeping -----------------------------------------------------------------
    def _carry(self, actions: list[Action], now: float) -> list[Action]:
        """Steps, events and logs go to the learner's side here; the rest to the command."""
        out: list[Action] = []
        for a in actions:
            if isinstance(a, PublishStep):
                o, s = a.out, a.state
                self.intake.step("", a.episode.episode_id, StepRecord(o.t, s.stamp, np.asarray(s.x, dtype=float),
                                                                      o.phi, o.eps, o.u_raw, o.u_applied))
            elif isinstance(a, Event):
                eid = int(a.episode.episode_id)
                if a.kind == START:
                    self.state_times.append([])
                    self.intake.started("", eid)
                else:
                    self._ends[eid] = (a.steps, a.terminal, a.reason)
                    self.intake.ended("", eid, a.steps, a.terminal, a.kind == ABORT, a.reason, now)
            elif isinstance(a, Log):
                if a.level in ("warning", "error"):
                    self.logs.append(a.text)
            else:
                if isinstance(a, SendReset):
                    self._reset_sent[a.episode_id] = now
                out.append(a)
        return out

    def _collect(self, now: float) -> list[Action]:
        c = self.intake.collect(now)
        self.logs += c.errors + c.warnings
        for d in c.dropped:
            steps, terminal, reason = self._ends.get(d.episode_id, (0, False, ""))
            self.seen.append(EpisodeSeen(d.episode_id, category(d), d.reason, steps, terminal, reason))
        return self._assign(now)

    def _assign(self, now: float) -> list[Action]:
        if len(self.seen) + len(self.dispatch.busy()) + len(self.dispatch.unjudged) >= self.episodes:
            return []
        out: list[Action] = []
        for a in self.dispatch.assign(now, lambda _w: Links((), 1)):
            if isinstance(a, Assign):
                self._stamp += 1
                out += self._carry(self.sup.on_assignment(a.spec, self._stamp, now, run_id=self.sup.scope.own,
                                                          block_sizes=self.block_sizes), now)
        return out


__all__ = ["Probe"]
