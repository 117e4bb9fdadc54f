"""Rebuild episodes from the step, reward and episode-event streams of one or more workers.

Messages may arrive in any order; an episode is complete when its end event, all of its
steps t = 0..L-1 and a reward for every step's stamp are in. Used live by the learner node and
offline on recorded bags, so both see exactly the same episodes.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from mcem_ros.core.episode import AbortCause, Episode, EpisodeSpec


@dataclass
class StepRecord:
    """One step as the controller logged it."""

    t: int
    stamp_ns: int
    x: np.ndarray
    phi: np.ndarray
    eps: np.ndarray
    u_raw: np.ndarray
    u_applied: np.ndarray


@dataclass
class _Pending:
    info: EpisodeSpec | None = None
    steps: dict[int, StepRecord] = field(default_factory=dict)
    end: tuple[int, bool, bool, str] | None = None  # (steps, terminal, aborted, reason)
    end_time: float = 0.0


class DropKind(StrEnum):
    """Why an episode could not be rebuilt (the value is its category in counts)."""

    ABORTED = "aborted"  #: the controller aborted it (see :class:`AbortCause`)
    NO_POLICY = "no policy assignment seen"
    BAD_STEP_COUNT = "bad step count"  #: the end event's step count does not fit the horizon
    MISSING_STEPS = "missing steps"
    MISSING_REWARDS = "missing rewards"
    BAD_LENGTH = "phi/eps length"  #: a step's phi or eps does not match theta
    WORKER_LOST = "worker lost"  #: its worker vanished, or never started it
    NO_END = "no END/ABORT event (recording stopped mid-episode)"
    DUPLICATE = "duplicate"  #: the same episode was recorded in another bag too
    NOT_RECORDED = "not recorded"  #: the recorder did not acknowledge it (see control.recorded)
    REJECTED = "rejected"  #: complete, but the learner refused it (e.g. a negative reward)

    @property
    def retry(self) -> bool:
        """True if running the same episode again cannot change what a run learns (everything
        but an episode the learner refused and an abort whose cause may depend on the policy;
        see :meth:`Dropped.retry`)."""
        return self not in (DropKind.ABORTED, DropKind.REJECTED)


@dataclass
class Dropped:
    """An episode that was not used, and why."""

    worker: str
    episode_id: int
    kind: DropKind
    detail: str = ""  #: the rest of the reason (for ABORTED: the controller's reason)
    first_t: int = -1  #: MISSING_STEPS / MISSING_REWARDS: the first step concerned
    none_arrived: bool = False  #: MISSING_STEPS / MISSING_REWARDS: not one of them reached the learner

    @property
    def reason(self) -> str:
        """The whole reason, one line."""
        if self.kind is DropKind.ABORTED:
            return f"aborted: {self.detail}" if self.detail else "aborted"
        return self.detail or self.kind.value

    @property
    def retry(self) -> bool:
        """True if the episode may be run again under its id (same exploration and noise)."""
        return self.kind.retry or AbortCause.of(self.detail).retry


class EpisodeAssembler:
    """Joins per-worker streams into :class:`Episode` objects."""

    def __init__(self, reward_timeout: float = 5.0) -> None:
        if reward_timeout <= 0:
            raise ValueError(f"reward_timeout must be > 0 s, got {reward_timeout}")
        self.reward_timeout = reward_timeout
        self._pending: dict[tuple[str, int], _Pending] = {}
        self._rewards: dict[str, dict[int, tuple[float, float]]] = {}
        self.dropped: list[Dropped] = []

    def _get(self, worker: str, episode_id: int) -> _Pending:
        return self._pending.setdefault((worker, int(episode_id)), _Pending())

    def add_info(self, worker: str, info: EpisodeSpec) -> None:
        """The policy an episode runs under (from `policy`)."""
        self._get(worker, info.episode_id).info = info

    def add_step(self, worker: str, episode_id: int, step: StepRecord) -> None:
        """One `steps` message; duplicates of a step index replace the earlier copy."""
        self._get(worker, episode_id).steps[int(step.t)] = step

    def add_reward(self, worker: str, stamp_ns: int, reward: float, native: float = float("nan")) -> None:
        """One `reward` message, for the state with the same stamp."""
        self._rewards.setdefault(worker, {})[int(stamp_ns)] = (float(reward), float(native))

    def end(self, worker: str, episode_id: int, steps: int, terminal: bool, aborted: bool,
            reason: str, now: float) -> None:
        """An END or ABORT event of `episode`."""
        p = self._get(worker, episode_id)
        p.end, p.end_time = (int(steps), bool(terminal), bool(aborted), reason), now

    def forget(self, worker: str, episode_id: int) -> None:
        """Discard anything buffered for an episode (e.g. re-issued after a restart)."""
        self._pending.pop((worker, int(episode_id)), None)

    def poll(self, now: float, flush: bool = False) -> list[tuple[str, Episode]]:
        """Episodes that are complete; ended ones still missing data past the timeout are dropped.

        ``flush`` drops every ended-but-incomplete episode at once (end of a bag).
        """
        done: list[tuple[str, Episode]] = []
        for key in sorted(self._pending, key=lambda k: (k[1], k[0])):
            p = self._pending[key]
            if p.end is None:
                continue
            worker, eid = key
            n, terminal, aborted, reason = p.end
            problem = self._problem(worker, p, n, aborted, reason)
            if problem is None:
                done.append((worker, self._build(worker, eid, p, terminal)))
                self._finish(worker, key, p)
            elif problem[0] or flush or now - p.end_time > self.reward_timeout:
                self.dropped.append(Dropped(worker, eid, *problem[1:]))
                self._finish(worker, key, p)
        return done

    def _problem(self, worker: str, p: _Pending, n: int, aborted: bool,
                 reason: str) -> tuple[Any, ...] | None:
        """(final, kind, detail[, first t]) if the episode cannot be used (yet); None if it is
        complete."""
        if aborted:
            return True, DropKind.ABORTED, reason
        if p.info is None:
            return False, DropKind.NO_POLICY, ""
        if n <= 0 or n > p.info.horizon + 1:
            return True, DropKind.BAD_STEP_COUNT, f"end event reports {n} steps, allowed 1..{p.info.horizon + 1}"
        missing = [t for t in range(n) if t not in p.steps]
        if missing:
            return (False, DropKind.MISSING_STEPS, f"missing {len(missing)} of {n} steps (first t={missing[0]})",
                    missing[0], len(missing) == n)
        rewards = self._rewards.get(worker, {})
        lost = [t for t in range(n) if p.steps[t].stamp_ns not in rewards]
        if lost:
            return (False, DropKind.MISSING_REWARDS,
                    f"missing rewards for {len(lost)} of {n} steps (first t={lost[0]})", lost[0], len(lost) == n)
        k = len(p.info.theta)
        bad = [t for t in range(n) if len(p.steps[t].phi) != k or len(p.steps[t].eps) != k]
        if bad:
            return True, DropKind.BAD_LENGTH, f"step t={bad[0]} has phi/eps length != len(theta) = {k}"
        return None

    def _build(self, worker: str, eid: int, p: _Pending, terminal: bool) -> Episode:
        """The episode of a pending entry that _problem found complete (info and end present)."""
        assert p.info is not None and p.end is not None, "only complete episodes are built"
        n = p.end[0]
        steps = [p.steps[t] for t in range(n)]
        rewards = self._rewards.get(worker, {})
        rn = np.array([rewards[s.stamp_ns] for s in steps])
        native = rn[:, 1]
        return Episode(
            episode_id=eid, iteration=p.info.iteration, theta=np.asarray(p.info.theta, float),
            sigma=np.asarray(p.info.sigma, float), horizon=p.info.horizon,
            x=np.stack([s.x for s in steps]), phi=np.stack([s.phi for s in steps]),
            eps=np.stack([s.eps for s in steps]), u_raw=np.stack([s.u_raw for s in steps]),
            u_applied=np.stack([s.u_applied for s in steps]), r=rn[:, 0], terminal=terminal,
            worker=worker, r_native=None if np.all(np.isnan(native)) else native,
            exploration=p.info.exploration,
            factor=None if p.info.factor is None else np.asarray(p.info.factor, float),
        )

    def _finish(self, worker: str, key: tuple[str, int], p: _Pending) -> None:
        del self._pending[key]
        rewards = self._rewards.get(worker)
        if rewards and p.steps:
            for s in p.steps.values():
                rewards.pop(s.stamp_ns, None)
            # rewards older than everything still pending for this worker can never be used
            live = [s.stamp_ns for (w, _), q in self._pending.items() if w == worker
                    for s in q.steps.values()]
            horizon = min(live) if live else max(s.stamp_ns for s in p.steps.values())
            for stamp in [s for s in rewards if s < horizon]:
                del rewards[stamp]

    @property
    def pending(self) -> int:
        """Number of episodes with data buffered."""
        return len(self._pending)
