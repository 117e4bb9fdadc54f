"""Rebuild the learner's episodes from recorded `steps`, `reward`, `episode` and `policy` topics.

Messages are fed, in log-time order, to the same :class:`mcem_ros.assembly.EpisodeAssembler` the
learner node uses live, so a bag yields exactly the episodes the learner saw. Topics may carry a
namespace (``/w0/steps``): each namespace is one worker, and rewards join steps on the header
stamp within it. Each bag is assembled on its own (episode ids restart with every run); an
episode found in several bags (same run seed and id) is kept once.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Set, Tuple

import numpy as np

from ..assembly import Dropped, EpisodeAssembler, EpisodeInfo, StepRecord
from ..episode import Episode
from .reader import Bag, BagMessage, check_schemas, decode, open_bag, require_topics, split_topic
from .types import TOPIC_TYPES

#: topics an episode is rebuilt from (relative names)
EPISODE_TOPICS = ("steps", "reward", "episode", "policy")
_END, _ABORT = 1, 2


@dataclass
class Skipped:
    """An episode that was recorded only in part (or aborted), and why it was not rebuilt."""

    bag: str
    worker: str
    episode_id: int
    reason: str


@dataclass
class Reconstruction:
    """Episodes rebuilt from bags (sorted by bag, episode id, worker) and the skipped ones."""

    episodes: List[Episode] = field(default_factory=list)
    skipped: List[Skipped] = field(default_factory=list)
    run_seeds: Dict[Tuple[str, int], int] = field(default_factory=dict)  #: (worker, id) -> seed

    @property
    def skipped_counts(self) -> Dict[str, int]:
        """Number of skipped episodes per reason category."""
        return dict(Counter(reason_category(s.reason) for s in self.skipped))


def reason_category(reason: str) -> str:
    """A short category for a skip reason (for counts)."""
    if reason.startswith("aborted"):
        return "aborted"
    if reason.startswith("missing rewards"):
        return "missing rewards"
    if reason.startswith("missing"):
        return "missing steps"
    if reason.startswith("end event reports"):
        return "bad step count"
    if reason.startswith("step t="):
        return "phi/eps length"
    return reason


def worker_of(topic: str) -> str:
    """The worker (namespace) of a topic: '/w0' for '/w0/steps', '/' for '/steps'."""
    ns, _ = split_topic(topic)
    return ns or "/"


def _arr(values: Iterable[float]) -> np.ndarray:
    return np.array(values, dtype=float)


def reconstruct_bag(bag: Bag, reward_timeout: float = 5.0) -> Reconstruction:
    """Episodes of one opened bag; see :func:`reconstruct` for the checks."""
    check_schemas(bag, TOPIC_TYPES)
    require_topics([bag], EPISODE_TOPICS)
    wanted = [t for t in bag.topics if split_topic(t)[1] in EPISODE_TOPICS]
    msgs: List[BagMessage] = sorted(bag.messages(wanted), key=lambda m: m.log_time_ns)
    asm = EpisodeAssembler(reward_timeout=reward_timeout)
    out = Reconstruction()
    policies: Dict[int, List[Tuple[str, EpisodeInfo, int]]] = {}
    seen: Set[Tuple[str, int]] = set()
    informed: Set[Tuple[str, int]] = set()
    finished: Set[Tuple[str, int]] = set()

    def inform(worker: str, eid: int) -> None:
        if (worker, eid) in informed or eid not in policies:
            return
        cands = policies[eid]
        own = [c for c in cands if c[0] == worker] or cands  # same namespace first, then any
        _, info, seed = own[-1]
        asm.add_info(worker, info)
        out.run_seeds[(worker, eid)] = seed
        informed.add((worker, eid))

    def poll(now_s: float, flush: bool = False) -> None:
        for worker, ep in asm.poll(now_s, flush=flush):
            out.episodes.append(ep)
            finished.add((worker, ep.episode_id))

    for i, m in enumerate(msgs):
        worker, name = worker_of(m.topic), split_topic(m.topic)[1]
        now = m.log_time_ns * 1e-9
        msg = decode(m)
        if name == "policy":
            eid = int(msg.episode_id)
            info = EpisodeInfo(episode_id=eid, iteration=int(msg.iteration), theta=_arr(msg.theta),
                               sigma=_arr(msg.sigma), horizon=int(msg.horizon))
            policies.setdefault(eid, []).append((worker, info, int(msg.run_seed)))
            for w, e in list(seen):
                if e == eid:
                    informed.discard((w, e))
                    inform(w, e)
        elif name == "steps":
            eid = int(msg.episode_id)
            seen.add((worker, eid))
            inform(worker, eid)
            st = msg.header.stamp
            asm.add_step(worker, eid, StepRecord(
                t=int(msg.t), stamp_ns=int(st.sec) * 1_000_000_000 + int(st.nanosec),
                x=_arr(msg.x), phi=_arr(msg.phi), eps=_arr(msg.eps), u_raw=_arr(msg.u_raw),
                u_applied=_arr(msg.u_applied)))
        elif name == "reward":
            st = msg.header.stamp
            asm.add_reward(worker, int(st.sec) * 1_000_000_000 + int(st.nanosec),
                           float(msg.reward), float(msg.native))
        elif name == "episode" and msg.event in (_END, _ABORT):
            eid = int(msg.episode_id)
            seen.add((worker, eid))
            inform(worker, eid)
            asm.end(worker, eid, int(msg.steps), bool(msg.terminal), msg.event == _ABORT,
                    msg.reason, now)
            poll(now)
        if i % 2000 == 1999:
            poll(now)
    poll(float("inf"), flush=True)
    dropped: List[Dropped] = list(asm.dropped)
    out.skipped = [Skipped(str(bag.path), d.worker, d.episode_id, d.reason) for d in dropped]
    gone = finished | {(d.worker, d.episode_id) for d in dropped}
    for worker, eid in sorted(seen - gone, key=lambda k: (k[1], k[0])):
        out.skipped.append(Skipped(str(bag.path), worker, eid,
                                   "no END/ABORT event (recording stopped mid-episode)"))
    out.episodes.sort(key=lambda e: (e.episode_id, e.worker))
    return out


def reconstruct(paths: Sequence[Path | str] | Path | str,
                reward_timeout: float = 5.0) -> Reconstruction:
    """Rebuild episodes from one or more bags (folders or .mcap files).

    Raises EmptyBagError, ForeignSchemaError or MissingTopicError (all ValueError) naming the
    bag, topic or schema at fault.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    if not paths:
        raise ValueError("paths: at least one bag is required")
    total = Reconstruction()
    keep: Dict[Tuple[int, int], str] = {}
    for p in paths:
        part = reconstruct_bag(open_bag(p), reward_timeout=reward_timeout)
        total.skipped.extend(part.skipped)
        for ep in part.episodes:
            seed = part.run_seeds.get((ep.worker, ep.episode_id), -1)
            key = (seed, ep.episode_id)
            if key in keep:
                total.skipped.append(Skipped(str(p), ep.worker, ep.episode_id,
                                             f"duplicate of the episode in {keep[key]}"))
                continue
            keep[key] = str(p)
            total.episodes.append(ep)
            total.run_seeds[(ep.worker, ep.episode_id)] = seed
    return total


def episodes_from_bags(paths: Sequence[Path | str], iteration: Optional[int] = None) -> List[Episode]:
    """Only the complete episodes (optionally of one iteration), e.g. for a reuse buffer."""
    eps = reconstruct(paths).episodes
    return [e for e in eps if iteration is None or e.iteration == iteration]
