"""Episodes -> the message sequence a controller, reward node and learner would publish -> a bag.

Lets batch runs (and tests/benchmarks) produce bags that :func:`reconstruct` reads back into the
same episodes, bit for bit.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from mcem_msgs.msg import EpisodeEvent
from rclpy.serialization import serialize_message

from mcem_ros.bag.writer import BagWriter
from mcem_ros.core.episode import Episode, EpisodeSpec
from mcem_ros.interfaces.msgs import event_to_msg, policy_to_msg, reward_to_bytes, step_to_bytes

if TYPE_CHECKING:
    from typing_extensions import Unpack  # type only

    from mcem_ros.bag.writer import WriterOptions  # type only

#: (topic, msgtype, CDR bytes, log time ns)
Record = tuple[str, str, bytes, int]


def _topic(ns: str, name: str) -> str:
    ns = ns.rstrip("/")
    return f"{ns}/{name}" if ns else f"/{name}"


def episode_records(ep: Episode, *, t0_ns: int, dt_ns: int = 10_000_000, run_seed: int = 0,
                    namespace: str = "", block_sizes: Sequence[int] | None = None,
                    algorithm: str = "mcem", run_id: str = "") -> list[Record]:
    """Messages of one episode: policy, START, per step `steps` + `reward`, END (or ABORT)."""
    if dt_ns <= 0:
        raise ValueError(f"dt_ns must be > 0, got {dt_ns}")
    worker = ep.worker or (namespace.rstrip("/") or "/")
    spec = EpisodeSpec(episode_id=ep.episode_id, iteration=ep.iteration, theta=ep.theta,
                       sigma=ep.sigma, horizon=ep.horizon, run_seed=run_seed,
                       exploration=ep.exploration, factor=ep.factor)
    out: list[Record] = []
    p = policy_to_msg(spec, run_id=run_id, block_sizes=block_sizes or [len(ep.theta)],
                      algorithm=algorithm, stamp=t0_ns)
    out.append((_topic(namespace, "policy"), "mcem_msgs/msg/PolicyParams", serialize_message(p),
                t0_ns))
    ev = event_to_msg(EpisodeEvent.START, spec, run_id=run_id, steps=0, terminal=False,
                      worker=worker, reason="", stamp=t0_ns + 1)
    out.append((_topic(namespace, "episode"), "mcem_msgs/msg/EpisodeEvent",
                serialize_message(ev), t0_ns + 1))
    native = ep.r_native if ep.r_native is not None else np.full(ep.length, math.nan)
    for t in range(ep.length):
        st = t0_ns + (t + 1) * dt_ns
        s = step_to_bytes(run_id=run_id, episode_id=ep.episode_id, iteration=ep.iteration, t=t,
                          x=ep.x[t], phi=ep.phi[t], eps=ep.eps[t], u_raw=ep.u_raw[t],
                          u_applied=ep.u_applied[t], stamp=st)
        r = reward_to_bytes(run_id=run_id, reward=float(ep.r[t]), native=float(native[t]), stamp=st)
        out.append((_topic(namespace, "reward"), "mcem_msgs/msg/Reward", r, st + 1))
        out.append((_topic(namespace, "steps"), "mcem_msgs/msg/Step", s, st + 2))
    end_ns = t0_ns + (ep.length + 1) * dt_ns
    ev = event_to_msg(EpisodeEvent.ABORT if ep.aborted else EpisodeEvent.END, spec, run_id=run_id,
                      steps=ep.length, terminal=bool(ep.terminal), worker=worker,
                      reason=ep.reason or ("" if ep.aborted else "horizon"), stamp=end_ns)
    out.append((_topic(namespace, "episode"), "mcem_msgs/msg/EpisodeEvent",
                serialize_message(ev), end_ns))
    return out


def records_for(episodes: Iterable[Episode], *, start_ns: int = 1_700_000_000_000_000_000,
                dt_ns: int = 10_000_000, run_seed: int = 0, namespace: str = "",
                run_id: str = "") -> Iterator[Record]:
    """Records of consecutive episodes, one after the other in time."""
    t0 = start_ns
    for ep in episodes:
        recs = episode_records(ep, t0_ns=t0, dt_ns=dt_ns, run_seed=run_seed, namespace=namespace,
                               run_id=run_id)
        yield from recs
        t0 = recs[-1][3] + dt_ns


def write_episodes(path: Path | str, episodes: Iterable[Episode], *, run_seed: int = 0,
                   namespace: str = "", run_id: str = "", **writer_kw: Unpack[WriterOptions]) -> Path:
    """Write ``episodes`` as a new bag at ``path``; returns the bag folder."""
    with BagWriter(path, **writer_kw) as w:
        for topic, msgtype, data, stamp in records_for(episodes, run_seed=run_seed,
                                                       namespace=namespace, run_id=run_id):
            w.write(topic, msgtype, data, stamp)
    return Path(path)
