"""What the tests share, in one module (test files import none of each other's helpers):
the `mcem` command in a subprocess, the arguments of a run and the batch learner it must
reproduce, policy and episode factories, synthetic episodes for the bags, the live view's
client. Nothing here starts DDS or a process on import."""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import socket
import struct
import subprocess
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from conftest import REPO
from mcem_ros.core.episode import Episode
from mcem_ros.core.seeding import episode_streams
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy
from mcem_ros.learning.schedules import FixedSchedule

#: the 2-D MDP's config, the one most runs of the tests start from
MDP2D = REPO / "config" / "mdp2d.yaml"
#: the config of a run with a driver of the user's own (test/own_driver.py)
OWN = REPO / "test" / "configs" / "own_robot.yaml"
#: a Fast DDS profile that notices a participant killed without a word after 2 s (not 20 s)
SHORT_LEASE = str(REPO / "test" / "fastdds_short_lease.xml")


# -- the CLI ---------------------------------------------------------------------------------------
def mcem(*args: str, timeout: float = 300, env: Optional[Dict[str, str]] = None,
         stdin: Any = subprocess.DEVNULL) -> subprocess.CompletedProcess:
    """`mcem ARGS` in a subprocess to its end (stdout and stderr captured as text), without
    MCEM_DEBUG (so that a traceback is a fault, never a debug setting)."""
    full = dict(os.environ, PYTHONUNBUFFERED="1", MCEM_DEBUG="")
    full.update(env or {})
    return subprocess.run([sys.executable, "-m", "mcem_ros.cli", *args], cwd=REPO, env=full, capture_output=True,
                          text=True, timeout=timeout, stdin=stdin)


def run_args(out: Optional[Path], **kw: Any) -> argparse.Namespace:
    """The parsed arguments of `mcem run` (of the 2-D MDP, 15 iterations, one worker, composed,
    no bag) with ``kw`` changed."""
    base = dict(config=str(MDP2D), iterations=15, workers=1, processes=False,
                out=str(out) if out else None, algorithm=None, horizon=None, seed=None, set=[],
                no_bag=True, executor="events", quiet=True, resume=None,
                bags=str(out.parent / "bags") if out else None)
    base.update(kw)
    return argparse.Namespace(**base)


def run_settings(config: Path = MDP2D, **overrides: Any):
    """(learner settings, task) of a run of ``config``: its learner section, then ``overrides``."""
    from mcem_ros.core.config import load_config
    from mcem_ros.learning.settings import learner_settings
    from mcem_ros.learning.tasks import get_task
    section = load_config(config)["learner"]
    task = get_task(section.get("task", "mdp2d"))
    return learner_settings(dict(section, **overrides), task), task


def batch_thetas(iterations: int, seed: int = 1, n: int = 50, config: Path = MDP2D, **overrides: Any) -> List[List[float]]:
    """The learner of a run of ``config`` without ROS: the θ sequence the run must reproduce
    exactly (run seed ``seed``, ``n`` episodes per iteration)."""
    from mcem_ros.learning.opening import new_learner
    from mcem_ros.learning.rollout import train
    from mcem_ros.learning.tasks import make_policy
    settings, task = run_settings(config, run_seed=seed, episodes_per_iteration=n, **overrides)
    model = task.make_model()
    policy = make_policy(task.blocks, model.obs_dim)
    learner = new_learner(settings, policy, theta0=list(task.theta0))
    return [r.theta.tolist() for r in train(model, policy, learner, iterations)]


def stats_thetas(out: Path) -> List[List[float]]:
    """θ of each row of a run folder's stats.json."""
    return [r["theta"] for r in json.loads((out / "stats.json").read_text())["iterations"]]


# -- policies and episodes -------------------------------------------------------------------------
def linear_policy(*inputs: int, constant: bool = False, obs_dim: Optional[int] = None) -> LinearGaussianPolicy:
    """One output u = θ·(x[inputs], 1 if ``constant``); ``obs_dim`` defaults to the inputs'
    (1 for a bandit: no inputs, a constant)."""
    dim = obs_dim if obs_dim is not None else max(inputs, default=0) + 1
    return LinearGaussianPolicy([FeatureBlock(tuple(inputs), constant=constant)], obs_dim=dim)


#: u = θ0 x + θ1 on a 1-D state: the bandit with a state of the learner and exploration tests
LINE = linear_policy(0, constant=True)


def ask_all(lr) -> list:
    """Every episode spec the learner hands out now."""
    specs = []
    while (s := lr.ask()) is not None:
        specs.append(s)
    return specs


def held_episode(eid, theta, sigma, L, seed=0, it=0, mode="episode", policy: LinearGaussianPolicy = LINE) -> Episode:
    """An episode of :data:`LINE` with one eps held, x ~ N(0,1), r = exp(-(u - (2x - 1))^2)."""
    st = episode_streams(seed, eid)
    explore = policy.episode_exploration(seed, eid, sigma, mode)
    x = st.dynamics.standard_normal((L, 1))
    eps = np.stack([explore.next() for _ in range(L)])
    phi = policy.features(x)
    u = policy.action(theta, eps, phi)
    r = np.exp(-(u[:, 0] - (2 * x[:, 0] - 1)) ** 2)
    return Episode(eid, it, np.asarray(theta, float), np.asarray(sigma, float), L - 1, x, phi, eps, u, u, r,
                   exploration=mode)


def told_batch(lr, seed=3, L=1, transform=None) -> List[Episode]:
    """One iteration of :func:`held_episode` bandit episodes told to ``lr`` (of length ``L``, or
    the spec's horizon + 1 with L = 0; rewards through ``transform``)."""
    eps = []
    for s in ask_all(lr):
        e = held_episode(s.episode_id, s.theta, s.sigma, L if L else s.horizon + 1, seed=seed, it=s.iteration)
        if transform is not None:
            e = dataclasses.replace(e, r=transform(e.r))
        lr.tell(e)
        eps.append(e)
    return eps


def bandit_learner(weighting, **kw):
    """A paper learner on :data:`LINE` (30 held episodes per iteration, identity metric) with
    ``weighting`` and ``kw`` changed."""
    args = dict(policy=LINE, schedule=FixedSchedule(0), theta0=np.array([0.3, 0.2]), sigma0=np.array([0.6, 0.6]),
                episodes_per_iteration=30, run_seed=3, exploration="episode", metric="identity",
                weighting=weighting)
    args.update(kw)
    return Learner.paper(**args)


# -- synthetic episodes and messages for the bags --------------------------------------------------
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


# -- the live view ---------------------------------------------------------------------------------
LIVE_SUBPROTOCOL = "foxglove.sdk.v1"


def free_port() -> int:
    """A TCP port of 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LiveClient:
    """A minimal Foxglove WebSocket client: channels from `advertise`, JSON messages by topic
    (needs the optional foxglove extra: its tests importorskip it)."""

    def __init__(self, port: int, timeout: float = 60.0, proc=None) -> None:
        from websockets.sync.client import connect  # optional (the live extra)
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[LIVE_SUBPROTOCOL],
                                  open_timeout=2, max_size=None).__enter__()
                break
            except OSError:
                if time.monotonic() > deadline or (proc is not None and proc.poll() is not None):
                    raise
                time.sleep(0.05)
        self.channels: Dict[int, Dict[str, Any]] = {}
        self.info = json.loads(self.ws.recv(timeout=10))
        while not self.channels:
            self.read(timeout=10)

    @property
    def topics(self) -> Dict[str, Dict[str, Any]]:
        return {c["topic"]: c for c in self.channels.values()}

    def subscribe(self, topics) -> None:
        subs = [{"id": cid, "channelId": cid} for cid, c in self.channels.items() if c["topic"] in topics]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def read(self, timeout: float):
        """One frame: None for a text frame (advertise etc. are applied), else (topic, payload)."""
        frame = self.ws.recv(timeout=timeout)
        if isinstance(frame, str):
            m = json.loads(frame)
            if m.get("op") == "advertise":
                self.channels.update({c["id"]: c for c in m["channels"]})
            return None
        assert frame[0] == 1, f"unexpected binary opcode {frame[0]}"
        sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
        ch = self.channels[sub_id]
        data = bytes(frame[13:])
        return ch["topic"], (json.loads(data) if ch["encoding"] == "json" else data)

    def collect(self, proc, seconds: float = 300.0) -> Dict[str, List[Any]]:
        """Every message by topic until ``proc`` ends, the server closes or ``seconds`` pass."""
        from websockets.exceptions import ConnectionClosed  # optional (the live extra)
        msgs: Dict[str, List[Any]] = {}
        deadline = time.monotonic() + seconds
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                m = self.read(timeout=0.5)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            if m is not None:
                msgs.setdefault(m[0], []).append(m[1])
        return msgs

    def close(self) -> None:
        self.ws.close()
