"""The bookkeeping of handed-out episodes that every ask/tell learner shares (MCEM/PoWER and
CMA-ES): which are outstanding, which are asked again under their id, which were given up."""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

from .episode import Episode, Told


class EpisodeLedger:
    """Mixin over ``_outstanding`` ({id: (iteration, slot or horizon)}), ``_reissue`` (ids to
    ask again), ``_current`` (told episodes of this iteration), ``_next_id``, ``_dropped``,
    ``iteration`` and ``episodes_per_iteration``; :meth:`_replace` says what a given-up episode
    of the current iteration is replaced by."""

    _outstanding: Dict[int, Tuple[int, int]]
    _reissue: List[int]
    _current: Dict[int, Any]
    _next_id: int
    _dropped: int
    _aborted: int
    iteration: int
    episodes_per_iteration: int

    def _replace(self, second: int) -> None:
        """A handed-out episode of the current iteration was given up (``second``: its slot or
        horizon): make room for its replacement."""
        raise NotImplementedError

    def _triage(self, episode: Episode) -> Optional[Told]:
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
