"""Which episodes an update uses: eq-16 reuse of past iterations (weighted), or Kober's best N
rollouts seen so far (unweighted). One small object instead of branches in the learner."""
from __future__ import annotations

from collections.abc import Callable, Sequence

from mcem_ros.core.episode import Episode

Score = Callable[[Episode], float]


class ReuseSelector:
    """This iteration's episodes plus those of the last ``iterations`` ones (and recorded ones,
    iteration < 0), importance-weighted (eq 16); at most ``capacity`` buffered, newest kept."""

    weighted = True

    def __init__(self, iterations: int, capacity: int) -> None:
        self.iterations, self.capacity = int(iterations), int(capacity)

    @property
    def reuses(self) -> bool:
        return self.iterations > 0

    def accepts(self, iteration: int, current: int) -> bool:
        """Whether a late episode of ``iteration`` is kept at iteration ``current``."""
        return self.iterations > 0 and iteration >= current - self.iterations

    def trim(self, buffer: list[Episode]) -> list[Episode]:
        if len(buffer) <= self.capacity:
            return buffer
        buffer = sorted(buffer, key=lambda e: e.episode_id)
        return buffer[len(buffer) - self.capacity:]

    def choose(self, fresh: Sequence[Episode], buffer: Sequence[Episode], k: int,
               score: Score) -> list[Episode]:
        old = [e for e in buffer if k - self.iterations <= e.iteration < k or e.iteration < 0]
        return sorted(list(fresh) + old, key=lambda e: e.episode_id)

    def after_update(self, buffer: Sequence[Episode], fresh: Sequence[Episode],
                     chosen: Sequence[Episode], next_iteration: int) -> list[Episode]:
        if self.iterations == 0:
            return []
        keep_from = next_iteration - self.iterations
        return self.trim([e for e in list(buffer) + list(fresh) if e.iteration >= keep_from or e.iteration < 0])

    def variance_pool(self, chosen: Sequence[Episode], buffer: Sequence[Episode]) -> list[Episode]:
        return list(chosen)


class BestNSelector:
    """Kober's PoWER: the ``n`` best rollouts seen so far by weighted return, unweighted; keeps
    the best ``keep`` (>= n) so that sigma can be computed over more rollouts than theta."""

    weighted = False
    reuses = True

    def __init__(self, n: int, keep: int = 0) -> None:
        self.n, self.keep = int(n), max(int(n), int(keep))
        self._pool: list[Episode] = []

    def accepts(self, iteration: int, current: int) -> bool:
        return True

    def trim(self, buffer: list[Episode]) -> list[Episode]:
        return buffer

    def choose(self, fresh: Sequence[Episode], buffer: Sequence[Episode], k: int,
               score: Score) -> list[Episode]:
        pool = sorted(list(fresh) + list(buffer), key=lambda e: (-score(e), e.episode_id))
        self._pool = sorted(pool[: self.keep], key=lambda e: e.episode_id)
        return sorted(pool[: self.n], key=lambda e: e.episode_id)

    def after_update(self, buffer: Sequence[Episode], fresh: Sequence[Episode],
                     chosen: Sequence[Episode], next_iteration: int) -> list[Episode]:
        return list(self._pool) if self.keep > self.n else list(chosen)

    def variance_pool(self, chosen: Sequence[Episode], buffer: Sequence[Episode]) -> list[Episode]:
        return list(self._pool) if self._pool else list(chosen)
