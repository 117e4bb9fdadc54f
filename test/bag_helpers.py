"""Synthetic episodes and message sequences for the bag tests (no DDS)."""
from __future__ import annotations

from dataclasses import fields
from typing import List, Optional

import numpy as np

from mcem_ros.core.episode import Episode


def synthetic_episodes(n: int, seed: int = 0, obs_dim: int = 2, actions: int = 1,
                       worker: str = "/", iteration: int = 0, first_id: int = 0,
                       max_len: int = 12, native: bool = True) -> List[Episode]:
    """n random but well-formed episodes (theta per episode, terminal/native varied)."""
    rng = np.random.default_rng(seed)
    k = obs_dim * actions
    out = []
    for i in range(n):
        L = int(rng.integers(1, max_len + 1))
        T = L - 1 if i % 3 else L + int(rng.integers(0, 5))
        x = rng.normal(size=(L, obs_dim))
        phi = np.tile(x, (1, actions))
        eps = rng.normal(scale=0.5, size=(L, k))
        theta = rng.normal(size=k)
        u_raw = np.stack([((theta + eps) * phi)[:, j * obs_dim:(j + 1) * obs_dim].sum(1)
                          for j in range(actions)], axis=1)
        out.append(Episode(
            episode_id=first_id + i, iteration=iteration, theta=theta, sigma=np.full(k, 0.5),
            horizon=T, x=x, phi=phi, eps=eps, u_raw=u_raw, u_applied=np.clip(u_raw, -1, 1),
            r=rng.random(L), terminal=T >= L, worker=worker,
            r_native=(-rng.random(L) if native and i % 2 else None)))
    return out


def assert_episodes_equal(a: List[Episode], b: List[Episode]) -> None:
    """Every field equal, arrays bit for bit."""
    assert len(a) == len(b), (len(a), len(b))
    for ea, eb in zip(a, b):
        for f in fields(Episode):
            va, vb = getattr(ea, f.name), getattr(eb, f.name)
            if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
                assert va is not None and vb is not None, (ea.episode_id, f.name)
                assert va.shape == vb.shape and va.dtype == vb.dtype, (ea.episode_id, f.name)
                assert np.array_equal(va, vb), (ea.episode_id, f.name)
            else:
                assert va == vb, (ea.episode_id, f.name, va, vb)


def by_id(eps: List[Episode], worker: Optional[str] = None) -> List[Episode]:
    """Episodes sorted the way reconstruct() returns them."""
    return sorted((e for e in eps if worker is None or e.worker == worker),
                  key=lambda e: (e.episode_id, e.worker))


def record_publishers(node, recs):
    """One rclpy publisher per topic of ``recs`` (records_for rows), with the QoS the stack's
    nodes publish them with: latched for `policy`, else QOS_STEPS_OUT."""
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy

    from mcem_ros.bag.types import python_class
    from mcem_ros.nodes.common import QOS_STEPS_OUT
    reliable = QOS_STEPS_OUT
    latched = QoSProfile(depth=100, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
    pubs = {}
    for topic, msgtype, _, _ in recs:
        if topic not in pubs:
            qos = latched if topic.endswith("/policy") else reliable
            pubs[topic] = node.create_publisher(python_class(msgtype), topic, qos)
    return pubs
