"""From a worker's topics to the learner: an episode is assembled from its steps, rewards and
end event (:class:`~mcem_ros.control.assembly.EpisodeAssembler`), waits for the recorder's
acknowledgment when asked (:class:`~mcem_ros.control.recorded.RecordedGate`), and then goes to
the learner, or back to the dispatcher to run again when it cannot be used. Repeated problems
are reported at most every few seconds (:class:`~mcem_ros.control.repeats.Repeats`).

The learner node feeds it the messages and acts on what :meth:`EpisodeIntake.collect` returns;
no DDS here."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mcem_ros.control.assembly import DropKind, Dropped, EpisodeAssembler, StepRecord
from mcem_ros.control.dispatch import Dispatcher, category
from mcem_ros.control.recorded import RecordedGate
from mcem_ros.control.repeats import Repeats
from mcem_ros.core.episode import Episode, EpisodeSpec
from mcem_ros.core.params import Field, Table

#: the intake's settings, as the learner node declares them: (name, default, description, lo,
#: hi); :meth:`EpisodeIntake.from_params` takes their values
PARAMETERS: Table = (
    Field("reward_timeout", "float", 5.0, "wait this long after an episode ends for its last rewards "
          "[s]", 0.01, 3600.0),
    Field("wait_recorded", "bool", False, "use an episode only once the recorder acknowledges it on "
          "`recorded` (it is in the bag); `mcem run` turns this on when it records"),
    Field("recorded_timeout", "float", 10.0, "with wait_recorded, an episode not acknowledged this "
          "long after it finished runs again under its id [s]", 0.1, 3600.0),
)

@dataclass
class Collected:
    """What one :meth:`EpisodeIntake.collect` found."""

    assembled: list[tuple[str, Episode]] = field(default_factory=list)  #: arrived whole: (worker, episode)
    dropped: list[Dropped] = field(default_factory=list)  #: could not be used (they run again or are replaced)
    errors: list[str] = field(default_factory=list)  #: lines for the log: episodes the learner refused
    warnings: list[str] = field(default_factory=list)  #: lines for the log: unusable episodes, rate-limited


class EpisodeIntake:
    """The episodes of every worker on their way to the learner of ``dispatch``.

    ``reward_timeout``: an ended episode still missing rewards this long is not usable [s];
    ``recorded_timeout``: with it, an episode is used only once the recorder acknowledged it,
    and one not acknowledged this long runs again [s] (None: no recorder to wait for)."""

    def __init__(self, dispatch: Dispatcher, reward_timeout: float = 5.0,
                 recorded_timeout: float | None = None) -> None:
        self.dispatch = dispatch
        self.assembler = EpisodeAssembler(reward_timeout)
        self.gate = RecordedGate(recorded_timeout) if recorded_timeout is not None else None
        self.repeats = Repeats()
        self.notes: list[str] = []  #: lines for the log: events of episodes this learner did not assign
        self._now = 0.0  #: the latest time a call brought [s] (rate-limits those lines)

    @classmethod
    def from_params(cls, dispatch: Dispatcher, p: Mapping[str, Any]) -> EpisodeIntake:
        """The intake of the values of :data:`PARAMETERS` in ``p``."""
        return cls(dispatch, p["reward_timeout"], p["recorded_timeout"] if p["wait_recorded"] else None)

    # -- messages ------------------------------------------------------------------------------
    def step(self, worker: str, episode_id: int, record: StepRecord) -> None:
        """A step; one of an episode this learner did not assign to ``worker`` is ignored."""
        if self._foreign(worker, episode_id, "steps"):
            return
        self.assembler.add_step(worker, episode_id, record)

    def _foreign(self, worker: str, episode_id: int, what: str, horizon: int | None = None) -> bool:
        """True (and a line, rate-limited) when this learner never assigned ``episode_id`` (of
        ``horizon``, when given) to ``worker``: its messages are not the run's."""
        if self.dispatch.assigned(worker, episode_id, horizon):
            return False
        of = "" if horizon is None else f" (horizon {horizon})"
        if line := self.repeats.line("foreign " + what, f"{worker or '/'} {what} of episode {episode_id}{of} "
                                     "ignored: this learner did not assign it", self._now):
            self.notes.append(line)
        return True

    def reward(self, worker: str, stamp_ns: int, reward: float, native: float) -> None:
        self.assembler.add_reward(worker, stamp_ns, reward, native)

    def started(self, worker: str, episode_id: int, horizon: int | None = None) -> EpisodeSpec | None:
        """A START event: the spec of the assignment it starts (what came of an earlier run of
        it is forgotten), or None for an event of a superseded run, or of an episode (of
        ``horizon``, when given) that this learner did not assign."""
        if self._foreign(worker, episode_id, "START", horizon):
            return None
        spec = self.dispatch.started(worker, episode_id)
        if spec is not None:
            self.assembler.forget(worker, episode_id)
            self.assembler.add_info(worker, spec)
            if self.gate is not None:
                self.gate.started(worker, episode_id)
        return spec

    def ended(self, worker: str, episode_id: int, steps: int, terminal: bool, aborted: bool,
              reason: str, now: float) -> bool:
        """An END or ABORT event; True if it ended the worker's assignment in flight."""
        self._now = max(self._now, now)
        if self._foreign(worker, episode_id, "end event"):
            return False
        if not self.dispatch.ended(worker, episode_id, aborted, now):
            return False
        self.assembler.end(worker, episode_id, steps, terminal, aborted, reason, now)
        return True

    def acked(self, worker: str, episode_id: int, steps: int, now: float) -> None:
        """The recorder's acknowledgment: the episode is complete in the bag."""
        if self.gate is not None:
            self.gate.acked(worker, episode_id, steps, now)

    def lost(self, worker: str, episode_id: int) -> None:
        """The worker lost the episode (the dispatcher took it back): its data is discarded."""
        self.assembler.forget(worker, episode_id)

    # -- episodes out --------------------------------------------------------------------------
    def collect(self, now: float) -> Collected:
        """Every episode that is complete (and acknowledged) to the learner; every one that
        cannot be used back to the dispatcher."""
        out = Collected()
        self._now = max(self._now, now)
        out.warnings.extend(self.notes)
        self.notes.clear()
        for worker, ep in self.assembler.poll(now):
            out.assembled.append((worker, ep))
            self.dispatch.complete(ep.episode_id)
            if self.gate is None:
                self._tell(worker, ep, out, now)
            else:
                self.gate.hold(worker, ep, now)
        late: list[Dropped] = []
        if self.gate is not None:
            ready, late = self.gate.release(now)
            for worker, ep in ready:
                self._tell(worker, ep, out, now)
        for d in late + self.assembler.dropped:
            what = d.reason if d.kind in (DropKind.ABORTED, DropKind.NOT_RECORDED) else f"not usable: {d.reason}"
            if line := self.repeats.line(category(d), f"{d.worker or '/'} episode {d.episode_id} {what}", now):
                out.warnings.append(line)
            out.dropped.append(d)
            self.dispatch.give_back(d)
        self.assembler.dropped.clear()
        return out

    def _tell(self, worker: str, ep: Episode, out: Collected, now: float) -> None:
        """A finished episode to the learner (a refused one is replaced by a fresh episode);
        refusals are reported like every repeated problem: the first at once, then at most
        every few seconds with the count."""
        if (why := self.dispatch.tell(ep)) is not None:
            if line := self.repeats.line("rejected", f"{worker or '/'} episode {ep.episode_id} rejected: {why}", now):
                out.errors.append(line)


__all__ = ["Collected", "EpisodeIntake", "PARAMETERS"]
