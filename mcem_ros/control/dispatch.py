"""The learner's bookkeeping of its workers: who runs which episode, when to hand out work, when
an assignment is sent again, when a worker counts as lost, whether a lost or unusable
episode runs again under its id or is replaced by a fresh one, and when a run that cannot make
progress stops (``max_unusable`` episodes in a row aborted or unusable).

A pure object on an injected clock (``now`` arguments): the learner node tells it what it sees
(events, the DDS links of each worker) and carries out what it answers (publish an assignment,
publish it again, forget a lost episode). Tested without DDS in ``test/test_dispatch.py``.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from mcem_ros.control.assembly import DropKind, Dropped
from mcem_ros.control.contract import problem_hint
from mcem_ros.core.episode import AbortCause, Episode, EpisodeSpec
from mcem_ros.core.params import Field, Table

#: times one episode id is run again before it is given up for a fresh one
MAX_RETRIES = 3
#: after a failed episode, the other workers get the work first for this long [s]
AVOID_S = 10.0
#: the run stops after this many episodes in a row aborted or unusable
MAX_UNUSABLE = 20
#: episodes of which no step (or no reward) reached the learner count toward the stop only once
#: that has lasted this long [s]: the link may still be coming up (a learner that restarted
#: while the controllers and the driver run sees their publishers before their publishers see it)
STEPS_LINK_WINDOW = 10.0


class Asker(Protocol):
    """The part of a learner (:class:`mcem_ros.learning.learner.Learner`, CmaLearner) used here."""

    iteration: int

    def ask(self) -> EpisodeSpec | None: ...

    def tell(self, episode: Episode) -> object: ...

    def retry(self, episode_id: int) -> bool: ...

    def drop(self, episode_id: int, reason: str = "") -> bool: ...


@dataclass(frozen=True)
class Links:
    """What DDS says of one worker: its topics without a publisher, and how many nodes
    subscribe its ``policy``."""

    publishers_missing: Sequence[str] = ()
    policy_subscribers: int = 0


@dataclass
class Worker:
    """One worker namespace and its assignment in flight."""

    name: str
    spec: EpisodeSpec | None = None  #: the assignment in flight
    started: bool = False  #: its START event was seen
    ready_since: float = -1.0  #: when all of its links were first up (-1 = not up)
    avoid_until: float = 0.0  #: after a failed episode, others get the work first until then
    sent: float = 0.0  #: when the assignment was (last) published
    assigned: float = 0.0  #: when it was first published
    waiting_since: float = -1.0  #: since when its links are down (-1 = they are up)
    missing: Sequence[str] = ()  #: its topics without a publisher, when last looked at

    @property
    def label(self) -> str:
        return self.name or "/"


@dataclass(frozen=True)
class Assign:
    """Publish ``spec`` as the worker's new assignment."""

    worker: str
    spec: EpisodeSpec


@dataclass(frozen=True)
class Resend:
    """Publish the worker's assignment in flight again (not started yet)."""

    worker: str


@dataclass(frozen=True)
class Lost:
    """The worker's episode is taken back: forget what arrived of it, log ``message``."""

    worker: str
    episode_id: int
    message: str


@dataclass(frozen=True)
class Waiting:
    """Nothing is handed to the worker until its nodes are connected."""

    worker: str


Action = Assign | Resend | Lost | Waiting


def category(d: Dropped) -> str:
    """The kind of problem of an unusable episode, as the no-progress stop counts it: an
    abort's cause (its reason text for a driver's own words), 'missing reward for t = 0', or
    the drop's kind."""
    if d.kind is DropKind.ABORTED:
        cause = AbortCause.of(d.detail)
        return cause.value if cause is not AbortCause.OTHER else (d.detail or "aborted")
    if d.kind is DropKind.MISSING_REWARDS and d.first_t == 0:
        return "missing reward for t = 0"
    return d.kind.value


def no_progress_line(streak: Sequence[Dropped]) -> str:
    """The one line that stops a run: how many episodes in a row were unusable, the most
    frequent problem (the latest one's own words for an abort) and what to check."""
    kinds = [category(d) for d in streak]
    top = Counter(kinds).most_common(1)[0][0]
    last = [d for d, k in zip(streak, kinds) if k == top][-1]
    what = last.detail if last.kind in (DropKind.ABORTED, DropKind.REJECTED) and last.detail else top
    return f"{len(streak)} episodes in a row unusable: {what} — {problem_hint(top)}"


#: the dispatcher's settings, as the learner node declares them: (name, default, description,
#: lo, hi); :meth:`Dispatcher.from_params` takes their values
PARAMETERS: Table = (
    Field("workers", "str_list", [""], "worker namespaces ('' = this node's)"),
    Field("policy_subscribers", "int", 1, "hand out episodes to a worker only when this many nodes "
          "subscribe its policy (e.g. 2 = controller + recorder)", 0, 1000),
    Field("startup_grace", "float", 1.0, "wait this long after a worker's publishers are matched "
          "before its first episode, so that no early reward is lost [s]", 0.0, 60.0),
    Field("assignment_resend", "float", 2.0, "publish an assignment again when its episode has not "
          "started after this long [s]", 0.1, 3600.0),
    Field("start_timeout", "float", 15.0, "with several workers, an assignment not started after "
          "this long is taken back and handed to another worker [s]", 0.5, 86400.0),
    Field("max_unusable", "int", MAX_UNUSABLE, "stop the run after this many episodes in a row "
          "aborted or not usable (0 = never)", 0, 10**6),
    Field("link_timeout", "float", 0.0, "stop the run when no worker's nodes have been connected for "
          "this long, e.g. the only driver stopped mid-run (0 = wait for ever) [s]", 0.0, 86400.0),
    Field("steps_link_window", "float", STEPS_LINK_WINDOW, "episodes of which no step (or no reward) "
          "arrived count toward max_unusable only once that has lasted this long (a link still "
          "coming up) [s]", 0.0, 3600.0),
)

class Dispatcher:
    """Hands the learner's episodes to workers and takes back what they lose.

    ``start_timeout``: with several workers, an assignment not started after this long goes to
    another worker; ``resend_after``: an assignment not started is published again after this
    long; ``startup_grace``: after a worker's links are up, wait this long before its first
    episode (the publishers' side of a match completes a moment later); ``policy_subscribers``:
    hand out work only when this many nodes subscribe the worker's ``policy``; ``iterations``:
    hand out nothing once the learner has done this many (0 = run on); ``max_unusable``: stop
    the run (:attr:`stopped` holds the line saying why) after this many episodes in a row were
    aborted, not usable or refused by the learner (0 = never); while the episodes that ended
    but are not judged yet and the unusable ones in a row add up to ``max_unusable``, nothing new
    is handed out, so that a run whose driver never gives a usable episode runs at most
    ``max_unusable`` of them (plus what other workers have in flight).
    """

    def __init__(self, names: Sequence[str], learner: Asker, *, start_timeout: float = 15.0,
                 resend_after: float = 2.0, startup_grace: float = 1.0,
                 policy_subscribers: int = 1, iterations: int = 0, max_retries: int = MAX_RETRIES,
                 avoid_s: float = AVOID_S, max_unusable: int = MAX_UNUSABLE,
                 steps_link_window: float = STEPS_LINK_WINDOW, link_timeout: float = 0.0) -> None:
        if not names:
            raise ValueError("Dispatcher: at least one worker")
        self.workers: dict[str, Worker] = {n: Worker(n) for n in names}
        self.learner = learner
        self.start_timeout, self.resend_after = float(start_timeout), float(resend_after)
        self.startup_grace, self.policy_subscribers = float(startup_grace), int(policy_subscribers)
        self.max_retries, self.avoid_s = int(max_retries), float(avoid_s)
        self.iterations = int(iterations)
        self.max_unusable = int(max_unusable)
        self.retries: dict[int, int] = {}  #: episode id -> times it was run again
        self.streak: list[Dropped] = []  #: the episodes unusable since the last usable one
        self.unjudged: set[int] = set()  #: episodes that ended, not yet told or given back
        self.stopped = ""  #: why the run stopped without making progress ('' = it did not)
        self.steps_link_window = float(steps_link_window)
        self.link_timeout = float(link_timeout)
        self.no_steps_since: float | None = None  #: first episode without a step or reward since the last usable one
        self._now = 0.0  #: the latest time an event or a call brought [s]
        #: (worker, episode id) -> the horizons of the assignments handed out since this start
        self.handed: dict[tuple[str, int], set[int]] = {}

    @classmethod
    def from_params(cls, learner: Asker, p: Mapping[str, Any], iterations: int = 0) -> Dispatcher:
        """The dispatcher of the values of :data:`PARAMETERS` in ``p``."""
        return cls(list(p["workers"] or [""]), learner, start_timeout=float(p["start_timeout"]),
                   resend_after=float(p["assignment_resend"]), startup_grace=float(p["startup_grace"]),
                   policy_subscribers=int(p["policy_subscribers"]), iterations=iterations,
                   max_unusable=int(p["max_unusable"]), steps_link_window=float(p["steps_link_window"]),
                   link_timeout=float(p.get("link_timeout", 0.0)))

    @property
    def done(self) -> bool:
        """The learner has done its ``iterations``, or the run stopped for lack of progress: no
        more work is handed out."""
        return bool(self.stopped) or (bool(self.iterations) and self.learner.iteration >= self.iterations)

    def _unusable(self, d: Dropped) -> None:
        """One more episode in a row that brought nothing; the stop once there are enough (an
        episode without a single step or reward only once that has lasted ``steps_link_window``)."""
        if d.none_arrived:
            if self.no_steps_since is None:
                self.no_steps_since = self._now
            if self._now - self.no_steps_since < self.steps_link_window:
                return
        self.streak.append(d)
        if self.max_unusable and len(self.streak) >= self.max_unusable and not self.stopped:
            self.stopped = no_progress_line(self.streak)

    @property
    def several(self) -> bool:
        return len(self.workers) > 1

    # -- events ---------------------------------------------------------------------------------
    def in_flight(self, worker: str, episode_id: int) -> Worker | None:
        """The worker if ``episode_id`` is its assignment in flight (else an event of a
        superseded or restarted run: ignored)."""
        w = self.workers.get(worker)
        if w is None or w.spec is None or w.spec.episode_id != episode_id:
            return None
        return w

    def assigned(self, worker: str, episode_id: int, horizon: int | None = None) -> bool:
        """True if this learner handed ``episode_id`` (with ``horizon``, when given) to ``worker``."""
        horizons = self.handed.get((worker, int(episode_id)))
        return horizons is not None and (horizon is None or int(horizon) in horizons)

    def started(self, worker: str, episode_id: int) -> EpisodeSpec | None:
        """A START event: the spec it runs, or None when it is not the assignment in flight."""
        w = self.in_flight(worker, episode_id)
        if w is None:
            return None
        w.started = True
        return w.spec

    def ended(self, worker: str, episode_id: int, aborted: bool, now: float) -> bool:
        """An END or ABORT event: True if it ends the assignment in flight (the worker is free;
        after an abort, with several workers, the others get the work first for a while)."""
        self._now = max(self._now, now)
        w = self.in_flight(worker, episode_id)
        if w is None or not w.started:
            return False  # the end of a run this assignment superseded
        w.spec, w.started = None, False
        self.unjudged.add(int(episode_id))
        if aborted and self.several:
            w.avoid_until = now + self.avoid_s
        return True

    # -- episodes in, losses -------------------------------------------------------------------
    def complete(self, episode_id: int) -> None:
        """An episode arrived whole (it may still wait for the recorder's acknowledgment): it no
        longer holds up the handing out."""
        self.unjudged.discard(int(episode_id))

    def tell(self, episode: Episode) -> str | None:
        """Hand a finished episode to the learner; an invalid one is dropped (a fresh episode
        replaces it) and the reason returned."""
        self.complete(episode.episode_id)
        try:
            self.learner.tell(episode)
        except ValueError as exc:
            self.learner.drop(episode.episode_id, str(exc))
            self._unusable(Dropped(episode.worker, episode.episode_id, DropKind.REJECTED, str(exc)))
            return str(exc)
        self.streak.clear()
        self.no_steps_since = None
        return None

    def give_back(self, d: Dropped) -> bool:
        """Run episode ``d`` again under its id, so that the loss cannot change what the run
        learns; or (retried too often, or an abort that may depend on the policy) replace it
        by a fresh one. True if it runs again."""
        self.complete(d.episode_id)
        self._unusable(d)
        n = self.retries.get(d.episode_id, 0)
        if d.retry and n < self.max_retries and self.learner.retry(d.episode_id):
            self.retries[d.episode_id] = n + 1
            return True
        self.learner.drop(d.episode_id, d.reason)
        return False

    def new_iteration(self) -> None:
        """After an update: retries count afresh."""
        self.retries.clear()

    def check(self, now: float, links: Callable[[str], Links]) -> list[Action]:
        """Assignments not started in time go to the other workers (several workers) or are
        published again; a worker whose publishers are gone mid-episode is lost and its
        episode given back. Returns what the node carries out."""
        self._now = max(self._now, now)
        out: list[Action] = []
        for w in self.workers.values():
            if w.spec is None:
                continue
            eid = w.spec.episode_id
            if not w.started and now - w.assigned > self.start_timeout and self.several:
                w.spec, w.avoid_until = None, now + self.avoid_s
                out.append(Lost(w.name, eid, f"worker {w.label} did not start episode {eid} "
                                f"within {self.start_timeout:g} s; it goes to the other workers"))
                self.give_back(Dropped(w.name, eid, DropKind.WORKER_LOST, "episode not started"))
                continue
            if not w.started and now - w.sent > self.resend_after:
                w.sent = now
                out.append(Resend(w.name))
            gone = list(links(w.name).publishers_missing)
            if not gone:
                continue
            w.spec, w.started, w.ready_since = None, False, -1.0
            out.append(Lost(w.name, eid, f"worker {w.label} lost (no publisher on "
                            f"{', '.join(gone)}); episode {eid} goes to the other workers"))
            self.give_back(Dropped(w.name, eid, DropKind.WORKER_LOST, "no publisher"))
        return out

    # -- handing out ----------------------------------------------------------------------------
    def assign(self, now: float, links: Callable[[str], Links]) -> list[Action]:
        """Hand the learner's next specs to the free workers whose nodes are connected; a
        worker that just failed an episode gets work only when nobody else is free."""
        self._now = max(self._now, now)
        out: list[Action] = []
        if self.done:
            return out
        workers = sorted(self.workers.values(), key=lambda w: w.avoid_until > now)
        free_others = any(w.spec is None and w.avoid_until <= now for w in workers)
        for w in workers:
            if w.spec is not None or (w.avoid_until > now and free_others):
                continue
            link = links(w.name)
            if link.publishers_missing or link.policy_subscribers < self.policy_subscribers:
                w.ready_since = -1.0
                if w.waiting_since < 0:
                    w.waiting_since = now
                w.missing = list(link.publishers_missing) or ["policy (its subscribers)"]
                out.append(Waiting(w.name))
                self._no_links(now)
                continue
            w.waiting_since = -1.0
            if w.ready_since < 0:
                w.ready_since = now
            if now - w.ready_since < self.startup_grace:
                continue
            if self.max_unusable and len(self.streak) + len(self.unjudged) >= self.max_unusable:
                break  # as many as may fail in a row are still being judged
            spec = self.learner.ask()
            if spec is None:
                break
            w.spec, w.started, w.sent, w.assigned = spec, False, now, now
            self.handed.setdefault((w.name, int(spec.episode_id)), set()).add(int(spec.horizon))
            out.append(Assign(w.name, spec))
        return out

    def _no_links(self, now: float) -> None:
        """The stop once no worker has been connected for ``link_timeout`` seconds: a run whose
        only driver went away (or whose links never match) waits no longer."""
        if not self.link_timeout or self.stopped or any(w.spec is not None for w in self.workers.values()):
            return
        if all(0 <= w.waiting_since <= now - self.link_timeout for w in self.workers.values()):
            w = next(iter(self.workers.values()))
            self.stopped = (f"no worker connected for {self.link_timeout:g} s (learner.link_timeout): worker "
                            f"{w.label} has no publisher on {', '.join(w.missing)} that reaches the learner — "
                            f"the driver or a node of the worker stopped, or its QoS never matches (see the "
                            f"'incompatible QoS' line)")

    def busy(self) -> Mapping[str, int]:
        """{worker: episode id in flight}."""
        return {w.name: w.spec.episode_id for w in self.workers.values() if w.spec is not None}
