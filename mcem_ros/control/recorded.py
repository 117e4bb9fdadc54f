"""An episode counts only once the recorder has it: the recorder's side (which episodes its bag
holds complete) and the learner's (which finished episodes an update may use).

The recorder acknowledges an episode on its worker's `recorded` topic (the episode's END event,
published again) once everything the learner's assembly needs to rebuild it is written to the
bag, and the chunk to the file: its policy, its START, every step, a reward for every step's
stamp and its END. It judges that with the :class:`EpisodeAssembler` the learner and the bag
reconstruction use, so "complete" means the same in all three. The learner holds each finished
episode until its acknowledgment arrives; one not acknowledged in time is given back (run again
under its id), so that no update uses an episode that the bag lacks, e.g. the tail of an episode
whose worker was killed before the recorder had all of it.
"""
from __future__ import annotations

from typing import Any

from mcem_ros.control.assembly import DropKind, Dropped, EpisodeAssembler, StepRecord
from mcem_ros.core.episode import Episode, EpisodeSpec

Key = tuple[str, int]  #: (worker, episode id)


class RecordedEpisodes:
    """The recorder's view: feed it what was written to the bag; :meth:`poll` names the episodes
    that are complete in it, each with the END event's payload to acknowledge it with.

    Messages of different topics arrive in any order, so nothing is forgotten at a START: as in
    the bag's reconstruction, a later copy of a step replaces an earlier one. ``timeout``: an
    episode that ended with data missing is given up after this long [s] (never acknowledged;
    the learner runs it again)."""

    def __init__(self, timeout: float = 60.0) -> None:
        self.assembler = EpisodeAssembler(timeout)
        self._ends: dict[Key, Any] = {}  #: ended, not yet complete -> the END's payload

    @property
    def waiting(self) -> bool:
        """Some episode has ended and is not complete yet: a late step or reward may finish it."""
        return bool(self._ends)

    def policy(self, worker: str, spec: EpisodeSpec) -> None:
        """An assignment of ``worker`` (from `policy` or `assignments`)."""
        self.assembler.add_info(worker, spec)

    def step(self, worker: str, episode_id: int, step: StepRecord) -> None:
        self.assembler.add_step(worker, episode_id, step)

    def reward(self, worker: str, stamp_ns: int, reward: float, native: float) -> None:
        self.assembler.add_reward(worker, stamp_ns, reward, native)

    def end(self, worker: str, episode_id: int, steps: int, terminal: bool, aborted: bool,
            reason: str, now: float, payload: Any) -> None:
        """An END or ABORT event; ``payload`` is what :meth:`poll` returns to acknowledge it with."""
        self.assembler.end(worker, episode_id, steps, terminal, aborted, reason, now)
        self._ends[(worker, int(episode_id))] = payload

    def poll(self, now: float) -> list[tuple[str, int, Any]]:
        """(worker, episode id, END payload) of each episode now complete in the bag; aborted
        ones and ended ones still incomplete after the timeout are forgotten."""
        done = [(worker, ep.episode_id, self._ends.pop((worker, ep.episode_id), None))
                for worker, ep in self.assembler.poll(now)]
        for d in self.assembler.dropped:
            self._ends.pop((d.worker, d.episode_id), None)
        self.assembler.dropped.clear()
        return done


class RecordedGate:
    """The learner's view: a finished episode is used only once the recorder acknowledged it
    (an acknowledgment of as many steps, after the episode's latest START).

    ``timeout``: an episode not acknowledged this long after it finished is given back [s]."""

    def __init__(self, timeout: float = 10.0) -> None:
        if not timeout > 0:
            raise ValueError(f"recorded_timeout must be > 0 s, got {timeout}")
        self.timeout = float(timeout)
        self._held: dict[Key, tuple[Episode, float]] = {}  #: finished, not yet acknowledged
        self._acked: dict[Key, tuple[int, float]] = {}  #: key -> (steps, when)

    @property
    def held(self) -> int:
        """Finished episodes waiting for their acknowledgment."""
        return len(self._held)

    def hold(self, worker: str, episode: Episode, now: float) -> None:
        """A finished episode, to be used once it is acknowledged."""
        self._held[(worker, int(episode.episode_id))] = (episode, now)

    def acked(self, worker: str, episode_id: int, steps: int, now: float) -> None:
        """The recorder's acknowledgment of an episode of ``steps`` steps."""
        self._acked[(worker, int(episode_id))] = (int(steps), now)

    def started(self, worker: str, episode_id: int) -> None:
        """A new run of the episode starts: acknowledgments of an earlier one do not count."""
        self._acked.pop((worker, int(episode_id)), None)
        self._held.pop((worker, int(episode_id)), None)

    def release(self, now: float) -> tuple[list[tuple[str, Episode]], list[Dropped]]:
        """(episodes acknowledged: use them, in id order; episodes not acknowledged in time:
        give them back)."""
        ready: list[tuple[str, Episode]] = []
        late: list[Dropped] = []
        for key in sorted(self._held, key=lambda k: (k[1], k[0])):
            ep, since = self._held[key]
            ack = self._acked.get(key)
            if ack is not None and ack[0] == ep.length:
                ready.append((key[0], ep))
            elif now - since > self.timeout:
                late.append(Dropped(key[0], key[1], DropKind.NOT_RECORDED,
                                    f"not recorded: the recorder did not acknowledge it within "
                                    f"{self.timeout:g} s"))
            else:
                continue
            del self._held[key]
            self._acked.pop(key, None)
        for key in [k for k, (_, t) in self._acked.items() if k not in self._held and now - t > 2 * self.timeout]:
            del self._acked[key]  # of an episode the learner did not use (incomplete at its end)
        return ready, late
