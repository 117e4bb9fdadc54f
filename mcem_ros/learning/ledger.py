"""The bookkeeping of handed-out episodes that every ask/tell learner shares (MCEM/PoWER and
CMA-ES): which are outstanding, which are asked again under their id, which were given up,
and the figures of an update's fresh episodes."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.core.episode import Episode, IterationResult, Told, discounted_return
from mcem_ros.core.runscope import check_run_id
from mcem_ros.learning.covariance import condition


class EpisodeLedger:
    """Mixin over ``_outstanding`` ({id: (iteration, slot or horizon)}), ``_reissue`` (ids to
    ask again), ``_current`` (told episodes of this iteration), ``_next_id``, ``_dropped``,
    ``iteration`` and ``episodes_per_iteration``; :meth:`_replace` says what a given-up episode
    of the current iteration is replaced by."""

    _outstanding: dict[int, tuple[int, int]]
    _reissue: list[int]
    _current: dict[int, Any]
    _next_id: int
    _dropped: int
    _aborted: int
    iteration: int
    episodes_per_iteration: int
    gamma: float
    run_id: str
    results: list[IterationResult]  #: every update's result, kept in the checkpoint

    def _replace(self, second: int) -> None:
        """A handed-out episode of the current iteration was given up (``second``: its slot or
        horizon): make room for its replacement."""
        raise NotImplementedError

    def _triage(self, episode: Episode) -> Told | None:
        """The first steps of every tell(): ValueError for a non-episode, an id never handed out
        or a wrong iteration; DUPLICATE or ABORTED when that settles it; None: go on."""
        if not isinstance(episode, Episode):
            raise ValueError(f"tell: expected an Episode, got {type(episode).__name__}")
        eid = int(episode.episode_id)
        if eid < 0 or eid >= self._next_id:
            raise ValueError(f"tell: episode_id {eid} was never handed out (valid: 0..{self._next_id - 1})")
        if eid not in self._outstanding:
            self._dropped += 1
            return Told.DUPLICATE
        it, second = self._outstanding[eid]
        if int(episode.iteration) != it:
            raise ValueError(f"tell: episode {eid} has iteration {episode.iteration}, it was issued for {it}")
        if episode.aborted:
            del self._outstanding[eid]
            self._aborted += 1
            if it == self.iteration:
                self._replace(second)
            return Told.ABORTED
        return None

    def retry(self, episode_id: int) -> bool:
        """Ask a handed-out episode again under the same id (its data was lost in transport, or
        its worker died): the same horizon, exploration and simulated noise, so the run's result
        does not depend on the loss. False if it was already told or dropped, or belongs to a
        past iteration (it cannot be run again under that iteration's parameters)."""
        eid = int(episode_id)
        if eid not in self._outstanding or self._outstanding[eid][0] != self.iteration:
            return False
        if eid not in self._reissue:
            self._reissue.append(eid)
            self._reissue.sort()
        return True

    def drop(self, episode_id: int, reason: str = "") -> bool:
        """Give up on a handed-out episode (lost worker, invalid data); the current iteration
        gets a replacement. False if it was already told or dropped."""
        eid = int(episode_id)
        if eid < 0 or eid >= self._next_id:
            raise ValueError(f"drop: episode_id {eid} was never handed out (valid: 0..{self._next_id - 1})")
        if eid not in self._outstanding:
            return False
        it, second = self._outstanding.pop(eid)
        if eid in self._reissue:
            self._reissue.remove(eid)
        self._dropped += 1
        if it == self.iteration:
            self._replace(second)
        return True

    def _result(self, k: int, theta_old: np.ndarray, theta: np.ndarray, sigma: np.ndarray,
                fresh: Sequence[Episode], used: Sequence[Episode], reused: int, ess: float,
                updated: bool, reason: str, clipped: bool = False,
                factor: np.ndarray | None = None) -> IterationResult:
        """The IterationResult of update() k: mean (discounted, native) returns of the ``fresh``
        episodes, the ids of the ``used`` ones, the dropped / aborted counts since the last update,
        cond(Sigma) of the next iteration's exploration (``factor`` L, or diag(sigma^2))."""
        if fresh:
            mean_ret = float(np.mean([np.sum(e.r) for e in fresh]))
            mean_disc = float(np.mean([discounted_return(e.r, self.gamma) for e in fresh]))
        else:
            mean_ret = mean_disc = float("nan")
        natives = [e.r_native for e in fresh if e.r_native is not None]
        native = (float(np.mean([np.sum(r) for r in natives]))
                  if fresh and len(natives) == len(fresh) else None)
        result = IterationResult(
            iteration=k, theta_old=theta_old, theta=theta.copy(), sigma=sigma.copy(),
            episodes=len(fresh), reused=reused, dropped=self._dropped, ess=ess,
            mean_return=mean_ret, mean_discounted_return=mean_disc, updated=updated, reason=reason,
            aborted=self._aborted, mean_native_return=native,
            episode_ids=tuple(int(e.episode_id) for e in used), clipped=clipped,
            sigma_condition=condition(factor, sigma))
        self.results.append(result)
        return result

    def _ledger_state(self) -> dict[str, Any]:
        """What every checkpoint holds besides the learner's own state: the run id and every
        update's result (a run folder's rows are rebuilt from them after a kill)."""
        return {"run_id": self.run_id, "results": [r.to_dict() for r in self.results]}

    def _load_ledger(self, meta: dict[str, Any]) -> None:
        """Restore :meth:`_ledger_state` (a checkpoint of an older version keeps no results)."""
        self.run_id = check_run_id(meta.get("run_id", ""), "checkpoint run_id")
        self.results = [IterationResult.from_dict(d) for d in meta.get("results", [])]

    @property
    def ready(self) -> bool:
        """Enough episodes of the current iteration for an update."""
        return len(self._current) >= self.episodes_per_iteration

    @property
    def pending(self) -> int:
        """Specs of the current iteration handed out and not yet told."""
        return sum(1 for it, _ in self._outstanding.values() if it == self.iteration)

    @property
    def n_collected(self) -> int:
        """Episodes of the current iteration collected so far."""
        return len(self._current)
