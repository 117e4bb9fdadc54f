"""Rebuild the learner's episodes from recorded `steps`, `reward`, `episode` and `policy` topics.

Messages are fed to the same :class:`mcem_ros.control.assembly.EpisodeAssembler` the
learner node uses live, so a bag yields exactly the episodes the learner saw. Topics may carry a
namespace (``/w0/steps``): each namespace is one worker, and rewards join steps on the header
stamp within it. Each bag is assembled on its own (episode ids restart with every run); an
episode found in several bags (same run and id) is kept once, as recorded in the last of them:
a resumed run runs the episodes its stop cut short again under their ids, in a later segment,
and that run supersedes the earlier one. Every message carries the
run id of its learning run: messages of other runs are never joined with the chosen run's, and
bags holding several runs need the run named (:class:`MixedRunsError` lists them).
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mcem_ros.bag.errors import EmptyBagError, MixedRunsError
from mcem_ros.bag.reader import (
    Bag,
    BagMessage,
    bag_task,
    check_schemas,
    decode,
    open_bag,
    require_topics,
    split_topic,
)
from mcem_ros.bag.types import TOPIC_TYPES
from mcem_ros.control.assembly import DropKind, Dropped, EpisodeAssembler, StepRecord
from mcem_ros.core.episode import Episode, EpisodeSpec
from mcem_ros.interfaces.cdr import peek_run_id
from mcem_ros.interfaces.msgs import policy_from_msg, reward_from_bytes, step_from_bytes

#: topics an episode is rebuilt from (relative names)
EPISODE_TOPICS = ("steps", "reward", "episode", "policy")
#: topics holding assignments: the latched `policy` and the learner's complete `assignments` log
POLICY_TOPICS = ("policy", "assignments")
_END, _ABORT = 1, 2


@dataclass
class Skipped(Dropped):
    """An episode that was recorded only in part (or aborted), why it was not rebuilt, and the
    bag it is in."""

    bag: str = ""


@dataclass
class Reconstruction:
    """Episodes rebuilt from bags (sorted by bag, episode id, worker) and the skipped ones."""

    episodes: list[Episode] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    run_seeds: dict[tuple[str, int], int] = field(default_factory=dict)  #: (worker, id) -> seed
    run_id: str = ""  #: the learning run the episodes belong to ('' = unscoped recordings)
    damaged: list[str] = field(default_factory=list)  #: one line per damaged chunk skipped
    tasks: dict[str, str] = field(default_factory=dict)  #: bag -> the task its run names ('' = none)

    @property
    def skipped_counts(self) -> dict[str, int]:
        """Number of skipped episodes per reason category."""
        return dict(Counter(s.kind.value for s in self.skipped))


def worker_of(topic: str) -> str:
    """The worker (namespace) of a topic: '/w0' for '/w0/steps', '/' for '/steps'."""
    ns, _ = split_topic(topic)
    return ns or "/"


def _arr(values: Iterable[float]) -> np.ndarray:
    return np.array(values, dtype=float)


def _run_of(m: BagMessage) -> str:
    """Run id of a recorded mcem_msgs message ('' when it has none)."""
    rid = peek_run_id(m.data)
    if rid is None:
        rid = getattr(decode(m), "run_id", "")
    return rid


def runs_in_bag(bag: Bag) -> dict[str, int]:
    """{run id: number of episode assignments} of one bag ('' = assignments without a run id)."""
    counts: Counter = Counter()
    seen = set()
    for m in bag.messages([t for t in bag.topics if split_topic(t)[1] in POLICY_TOPICS]):
        if (m.topic.rsplit("/", 1)[0], m.data) in seen:
            continue  # the same assignment on both topics
        seen.add((m.topic.rsplit("/", 1)[0], m.data))
        counts[_run_of(m)] += 1
    return dict(counts)


def _expanded(paths: Sequence[Path | str]) -> list[tuple[Path, Path | None]]:
    """(bag path, the run bag folder it is a segment of, or None when named itself)."""
    out: list[tuple[Path, Path | None]] = []
    for p in map(Path, paths):
        if p.is_dir() and not (p / "metadata.yaml").exists() and not any(p.glob("*.mcap")):
            segs = sorted(s for s in p.iterdir() if s.is_dir() and s.name.isdigit())
            if segs:
                out.extend((s, p) for s in segs)
                continue
        out.append((p, None))
    return out


def open_bags(paths: Sequence[Path | str]) -> tuple[list[Bag], list[str]]:
    """The bags of ``paths`` (run bag folders expanded to their segments), and one line per
    segment that holds no message (a start of the run that recorded nothing), which is
    skipped. A bag named itself that is empty, or a run bag folder whose segments all are,
    is an EmptyBagError."""
    bags: list[Bag] = []
    notes: list[str] = []
    empty: dict[Path, int] = {}
    for path, folder in _expanded(paths):
        try:
            bags.append(open_bag(path))
        except EmptyBagError as err:
            if folder is None:
                raise
            notes.append(f"{err}: segment skipped")
            empty[folder] = empty.get(folder, 0) + 1
    for folder, n in empty.items():
        if not any(b.path.parent == folder for b in bags):
            raise EmptyBagError(f"bag folder {folder}: none of its {n} segment(s) holds a complete message")
    return bags, notes


def choose_run(bags: Sequence[Bag], run: str | None) -> str:
    """The run to rebuild: ``run``, or the only one in ``bags``; MixedRunsError lists them."""
    counts: Counter = Counter()
    for b in bags:
        counts.update(runs_in_bag(b))
    ids = sorted(r for r in counts if r)
    if run is not None:
        if run and run not in counts:
            raise MixedRunsError(f"run '{run}' is not in the bags (runs: "
                                 f"{', '.join(ids) or 'none'})")
        return run
    if len(ids) > 1:
        listing = ", ".join(f"{r} ({counts[r]} episodes)" for r in ids)
        raise MixedRunsError(f"the bags hold {len(ids)} learning runs: {listing}; choose one "
                             f"with --run")
    return ids[0] if ids else ""


def reconstruct_bag(bag: Bag, run: str | None = None) -> Reconstruction:
    """Episodes of one opened bag (of run ``run``; None = its only run); see :func:`reconstruct`.

    All messages are decoded first, then each episode's policy, steps, rewards (joined on the
    step stamps within the worker) and end event go through the assembler: the arrival order in
    the bag does not matter.
    """
    check_schemas(bag, TOPIC_TYPES)
    require_topics([bag], EPISODE_TOPICS)
    run = choose_run([bag], run)
    wanted = [t for t in bag.topics if split_topic(t)[1] in EPISODE_TOPICS + POLICY_TOPICS]
    msgs: list[BagMessage] = sorted(bag.messages(wanted), key=lambda m: m.log_time_ns)
    policies: dict[int, list[tuple[str, EpisodeSpec, int]]] = {}
    steps: list[tuple[str, int, StepRecord]] = []
    rewards: list[tuple[str, int, float, float]] = []
    ends: dict[tuple[str, int], tuple[int, bool, bool, str, float]] = {}
    for m in msgs:
        worker, name = worker_of(m.topic), split_topic(m.topic)[1]
        rid = _run_of(m)
        if rid and rid != run:
            continue  # another learning run on the same topics
        if name in POLICY_TOPICS + ("episode",):
            msg = decode(m)
        if name in POLICY_TOPICS:
            eid = int(msg.episode_id)
            info = policy_from_msg(msg)
            policies.setdefault(eid, []).append((worker, info, int(msg.run_seed)))
        elif name == "steps":
            sf = step_from_bytes(m.data)
            steps.append((worker, sf.episode_id, StepRecord(
                t=sf.t, stamp_ns=sf.stamp_ns, x=sf.x, phi=sf.phi, eps=sf.eps, u_raw=sf.u_raw,
                u_applied=sf.u_applied)))
        elif name == "reward":
            rf = reward_from_bytes(m.data)
            rewards.append((worker, rf.stamp_ns, rf.reward, rf.native))
        elif name == "episode" and msg.event in (_END, _ABORT):
            ends[(worker, int(msg.episode_id))] = (int(msg.steps), bool(msg.terminal),
                                                   msg.event == _ABORT, msg.reason,
                                                   m.log_time_ns * 1e-9)
    out = Reconstruction(run_id=run)
    by_episode: dict[tuple[str, int], list[StepRecord]] = {}
    for worker, eid, rec in steps:
        by_episode.setdefault((worker, eid), []).append(rec)
    reward_at: dict[tuple[str, int], tuple[float, float]] = {
        (w, stamp): (r, native) for w, stamp, r, native in rewards}  # a later copy wins, as live
    asm = EpisodeAssembler()
    for worker, eid in sorted(set(by_episode) | set(ends), key=lambda k: (k[1], k[0])):
        if (worker, eid) not in ends:
            out.skipped.append(Skipped(worker, eid, DropKind.NO_END, bag=str(bag.path)))
            continue
        # one episode at a time through the live assembler: same checks, linear cost
        cands = policies.get(eid, [])
        own = [c for c in cands if c[0] == worker] or cands  # same namespace first, then any
        if own:
            asm.add_info(worker, own[-1][1])
            out.run_seeds[(worker, eid)] = own[-1][2]
        for rec in by_episode.get((worker, eid), []):
            asm.add_step(worker, eid, rec)
            got = reward_at.get((worker, rec.stamp_ns))
            if got is not None:
                asm.add_reward(worker, rec.stamp_ns, got[0], got[1])
        n, terminal, aborted, reason, now = ends[(worker, eid)]
        asm.end(worker, eid, n, terminal, aborted, reason, now)
        out.episodes.extend(ep for _, ep in asm.poll(float("inf"), flush=True))
        out.skipped.extend(Skipped(d.worker, d.episode_id, d.kind, d.detail, bag=str(bag.path))
                           for d in asm.dropped)
        asm.dropped.clear()
    out.episodes.sort(key=lambda e: (e.episode_id, e.worker))
    out.skipped.sort(key=lambda s: (s.episode_id, s.worker))
    return out


def reconstruct(paths: Sequence[Path | str] | Path | str, run: str | None = None) -> Reconstruction:
    """Rebuild the episodes of learning run ``run`` (None: the bags' only run) from one or more
    bags (folders or .mcap files; e.g. the segments of a resumed run).

    Raises EmptyBagError, ForeignSchemaError, MissingTopicError or MixedRunsError (all
    ValueError) naming the bag, topic, schema or runs at fault.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise ValueError("paths: at least one bag is required")
    bags, notes = open_bags(paths)
    rec = reconstruct_bags(bags, choose_run(bags, run))
    rec.damaged[:0] = notes
    rec.tasks = {str(b.path): bag_task(b.path) for b in bags}
    return rec


def reconstruct_bags(bags: Sequence[Bag], run: str) -> Reconstruction:
    """The episodes of run ``run`` in opened ``bags``: each bag assembled on its own, an episode
    in several bags (same run seed and id) kept once, as the last bag has it."""
    total = Reconstruction(run_id=run, damaged=[line for b in bags for line in b.damaged])
    keep: dict[tuple[int, int], tuple[int, str]] = {}  #: (seed, id) -> (index, bag)
    for bag in bags:
        part = reconstruct_bag(bag, run)
        total.skipped.extend(part.skipped)
        for ep in part.episodes:
            seed = part.run_seeds.get((ep.worker, ep.episode_id), -1)
            key = (seed, ep.episode_id)
            if key in keep:
                k, first = keep[key]
                old = total.episodes[k]
                total.skipped.append(Skipped(old.worker, old.episode_id, DropKind.DUPLICATE,
                                             f"duplicate: superseded by the episode in {bag.path}",
                                             bag=first))
                del total.run_seeds[(old.worker, old.episode_id)]
                total.episodes[k] = ep
                keep[key] = (k, str(bag.path))
            else:
                keep[key] = (len(total.episodes), str(bag.path))
                total.episodes.append(ep)
            total.run_seeds[(ep.worker, ep.episode_id)] = seed
    return total


def episodes_from_bags(paths: Sequence[Path | str], run: str | None = None) -> Reconstruction:
    """:func:`reconstruct` for the learner's reuse buffer."""
    return reconstruct(paths, run)


def seed_from_bags(learner, paths: Sequence[Path | str]) -> tuple[int, list[str]]:
    """Put the usable episodes of ``paths`` into the learner's reuse buffer (eq 16): how many,
    and one line per damaged chunk that was skipped. ValueError naming the problem (a bag, or
    a learner that cannot reuse)."""
    rec = episodes_from_bags(paths)
    return int(learner.seed_buffer(rec.episodes)), rec.damaged
