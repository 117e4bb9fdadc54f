"""Offline EM updates from recorded episodes only: importance weights (eq 16) + M-step (eq 23)."""
from __future__ import annotations

import dataclasses
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Sequence

import numpy as np
import yaml

from ..episode import Episode, EpisodeBatch
from ..importance import importance_weights, self_normalize
from ..mstep import mstep
from ..policy import LinearGaussianPolicy
from ..rewards import make_transform
from ..schedules import make_schedule


@dataclass
class OfflineSettings:
    """What an offline update needs besides the episodes."""

    policy: LinearGaussianPolicy
    schedule: Any  #: GeometricSchedule (MCEM) or FixedSchedule (PoWER)
    theta0: np.ndarray
    sigma: np.ndarray
    reward_transform: Any = None
    per_decision: bool = False


@dataclass
class OfflineIteration:
    """One offline update: theta before/after, ESS and the spread of the weights."""

    iteration: int
    theta_old: np.ndarray
    theta: np.ndarray
    episodes: int
    ess: float
    w_max: float  #: largest self-normalized weight (mean 1)
    w_min: float
    log_w_range: float  #: max - min of the trajectory log ratios
    updated: bool
    reason: str


def _section(doc: Any, node: str) -> Dict[str, Any]:
    """ros__parameters of ``node`` in a parameter-file document (or {})."""
    if not isinstance(doc, dict):
        return {}
    for key in (node, f"/{node}"):
        sec = doc.get(key)
        if isinstance(sec, dict) and isinstance(sec.get("ros__parameters"), dict):
            return dict(sec["ros__parameters"])
    return {}


def settings_from_config(config: Path | str | Mapping[str, Any], obs_dim: int,
                         theta: Optional[Sequence[float]] = None) -> OfflineSettings:
    """Settings from a task config (path, or the dict of :func:`mcem_ros.config.load_config`).

    Reads the learner's parameters as the learner node does (the `/**` section merged in):
    task, features, theta0, sigma, gamma, algorithm, delta, horizon, max_horizon (0 = none),
    per_decision, reward_transform. ``theta`` overrides theta0.
    """
    from ..config import load_config, node_params
    from ..tasks import as_vector, format_blocks, get_task, make_policy, parse_blocks

    cfg = load_config(config) if isinstance(config, (str, Path)) else dict(config)
    p = node_params(cfg, "learner")
    task = get_task(str(p.get("task", "mdp2d")))
    policy = make_policy(parse_blocks(p.get("features", format_blocks(task.blocks))), obs_dim)
    n = policy.n_theta
    t0 = theta if theta is not None else (p.get("theta0") or list(task.theta0))
    sigma = as_vector("sigma", p.get("sigma", task.sigma), n)
    if np.any(sigma <= 0):
        raise ValueError(f"sigma must be > 0 for importance weights, got {sigma.tolist()}")
    gamma = float(p.get("gamma", task.gamma))
    algo = str(p.get("algorithm", "mcem")).lower()
    try:
        schedule = make_schedule(algo, gamma, float(p.get("delta", 0.99)), int(p.get("horizon", 80)),
                                 int(p.get("max_horizon", 0) or 0))
    except ValueError as exc:
        raise ValueError(f"config: learner parameter {exc}") from None
    rt = p.get("reward_transform", "none")
    return OfflineSettings(policy=policy, schedule=schedule, theta0=as_vector("theta", t0, n),
                           sigma=sigma, reward_transform=make_transform(None if rt == "none" else rt),
                           per_decision=bool(p.get("per_decision", False)))


def load_theta(source: Path | str) -> List[float]:
    """theta from a parameter YAML file (learner/controller ``theta`` or ``theta0``), a file
    holding a plain list, or a YAML list given inline ("[1.5, -2]")."""
    path = Path(source)
    if path.is_file():
        text = path.read_text("utf8")
    elif str(source).lstrip().startswith("["):
        text = str(source)
    else:
        raise ValueError(f"--theta {source}: no such file (and not a YAML list such as '[1, 2]')")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"--theta {source}: not valid YAML ({' '.join(str(exc).split())})") from None
    if isinstance(doc, list):
        try:
            return [float(v) for v in doc]
        except (TypeError, ValueError):
            raise ValueError(f"--theta {source}: expected a list of numbers, got {doc!r}") from None
    for node in ("learner", "controller", "/**"):
        p = _section(doc, node)
        for key in ("theta", "theta0"):
            if key in p:
                return [float(v) for v in p[key]]
    raise ValueError(f"--theta {source}: no 'theta' list found (expected learner: ros__parameters: "
                     f"theta: [...])")


def offline_updates(episodes: Sequence[Episode], settings: OfflineSettings,
                    iterations: int = 1) -> List[OfflineIteration]:
    """``iterations`` importance-weighted M-steps from theta0, all on the same recorded episodes."""
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    usable = sorted((e for e in episodes if not e.aborted), key=lambda e: e.episode_id)
    if not usable:
        raise ValueError("offline update: no complete episodes in the bags")
    n = settings.policy.n_theta
    bad = [e.episode_id for e in usable if len(e.theta) != n]
    if bad:
        raise ValueError(f"episode {bad[0]}: theta has {len(usable[0].theta)} entries, the "
                         f"configured features give n_theta = {n}")
    tr = settings.reward_transform
    usable = [dataclasses.replace(e, r=tr.apply(e.r, e.episode_id)) for e in usable]
    batch = EpisodeBatch.from_episodes(usable)
    theta = settings.theta0.copy()
    out: List[OfflineIteration] = []
    for k in range(iterations):
        iw = importance_weights(batch, settings.policy, theta, settings.sigma,
                                per_decision=settings.per_decision)
        res = mstep(batch, theta, settings.schedule, settings.policy,
                    episode_weights=iw.episode, reward_weights=iw.reward)  # eq 23 with eq 16 weights
        w = self_normalize(iw.log_w)  # trajectory weights, mean 1
        lw = iw.log_w[np.isfinite(iw.log_w)]
        out.append(OfflineIteration(
            iteration=k, theta_old=theta.copy(), theta=res.theta.copy(), episodes=len(usable),
            ess=float(iw.ess), w_max=float(w.max()), w_min=float(w.min()),
            log_w_range=float(lw.max() - lw.min()) if lw.size else float("nan"),
            updated=res.updated, reason=res.reason))
        theta = res.theta
        if not res.updated:
            break
    return out


def theta_yaml(theta: Iterable[float]) -> str:
    """Parameter YAML: the learner's theta0 and the controller's theta (no YAML anchors)."""
    vals = [float(v) for v in theta]
    doc = {"learner": {"ros__parameters": {"theta0": list(vals)}},
           "controller": {"ros__parameters": {"deploy": True, "theta": list(vals)}}}
    return yaml.safe_dump(doc, default_flow_style=None, sort_keys=False)


def write_theta(path: Path | str, theta: Iterable[float], force: bool = False) -> Path:
    """Write :func:`theta_yaml` atomically; FileExistsError unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"--out {path} exists; pass --force to overwrite")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf8") as f:
        f.write(theta_yaml(theta))
    os.replace(tmp, path)
    return path
