"""Offline EM updates from recorded episodes only: importance weights (eq 16) + M-step (eq 23)."""
from __future__ import annotations

import dataclasses
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mcem_ros.core.checks import check_theta
from mcem_ros.core.config import load_config, node_params, read_yaml
from mcem_ros.core.episode import Episode, EpisodeBatch
from mcem_ros.learning.importance import episode_importance, self_normalize
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.mstep import mstep
from mcem_ros.learning.policy import LinearGaussianPolicy
from mcem_ros.learning.settings import learner_settings, shared_box
from mcem_ros.learning.tasks import format_blocks, make_policy, parse_blocks, task_of


@dataclass
class OfflineSettings:
    """What an offline update needs besides the episodes (from the run's LearnerSettings)."""

    policy: LinearGaussianPolicy
    schedule: Any  #: GeometricSchedule (MCEM) or FixedSchedule (PoWER)
    theta0: np.ndarray
    sigma: np.ndarray
    reward_transform: Any = None
    per_decision: bool = False
    importance: str = "standard"  #: for episode exploration: 'standard' or 'balance'
    metric: str = "phi"  #: W_it of eq 23
    absorbing_terminal: bool = False
    #: the run's learner (its E-step shaping, bounded step and theta_best are the offline update's)
    learner: Any = None
    task: str = ""  #: the config's task
    #: the covariance factor L of the target Sigma = L L^T (covariance full; None: diag(sigma^2))
    factor: np.ndarray | None = None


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
    value_estimate: float = float("nan")  #: importance-weighted estimate of theta_old's value
    theta_best: np.ndarray | None = None  #: the best theta so far by that estimate
    clipped: bool = False  #: theta was clipped to the run's theta_bounds / max_theta_step
    best_clipped: bool = False  #: theta_best (e.g. a --theta start outside them) was clipped to theta_bounds


def _section(doc: Any, node: str) -> dict[str, Any]:
    """ros__parameters of ``node`` in a parameter-file document (or {})."""
    if not isinstance(doc, dict):
        return {}
    for key in (node, f"/{node}"):
        sec = doc.get(key)
        if isinstance(sec, dict) and isinstance(sec.get("ros__parameters"), dict):
            return dict(sec["ros__parameters"])
    return {}


def settings_from_config(config: Path | str | Mapping[str, Any], obs_dim: int,
                         theta: Sequence[float] | None = None) -> OfflineSettings:
    """Settings from a task config (path, or the dict of :func:`mcem_ros.core.config.load_config`).

    The learner section is read through the same LearnerSettings table as the learner node
    (the `/**` section merged in, the task's defaults); ``theta`` overrides theta0.
    """

    cfg = load_config(config) if isinstance(config, (str, Path)) else dict(config)
    p = node_params(cfg, "learner")
    # the box of the run's controllers (or the learner's): the theta written is one they accept
    p = {**p, **shared_box(p, node_params(cfg, "controller"))}
    task = task_of(str(p.get("task", "mdp2d")), p)
    policy = make_policy(parse_blocks(p.get("features", format_blocks(task.blocks))), obs_dim)
    settings = learner_settings(p, task)
    if settings.values["algorithm"] == "cma":
        raise ValueError("learner: algorithm = 'cma': CMA-ES ranks its own candidates, recorded "
                         "episodes can only be reweighted by algorithm mcem or power")
    learner = Learner.from_settings(policy, settings, list(task.theta0))
    t0 = np.asarray(theta, dtype=float) if theta is not None else learner.theta
    if t0.shape != (policy.n_theta,):
        raise ValueError(f"theta: expected {policy.n_theta} values, got {t0.size}")
    if np.any(learner.sigma <= 0):
        raise ValueError(f"sigma must be > 0 for importance weights, got {learner.sigma.tolist()}")
    v = settings.values
    return OfflineSettings(policy=policy, schedule=learner.schedule, theta0=t0, sigma=learner.sigma,
                           reward_transform=learner.reward_transform,
                           per_decision=v["per_decision"], importance=v["importance"],
                           metric=v["metric"], absorbing_terminal=v["absorbing_terminal"],
                           learner=learner, task=task.name, factor=learner.factor)


def check_task(bag_tasks: Mapping[str, str], task: str, config: str) -> str:
    """What the offline update uses as its task: ValueError naming both tasks when a bag's run
    was of another task than the config's (``task``, of file ``config``); else the note for
    its summary line (the task, and whether the bags name it)."""
    for bag, theirs in bag_tasks.items():
        if theirs and theirs != task:
            raise ValueError(f"bag {bag} holds a run of task '{theirs}', but --config {config} is of "
                             f"task '{task}': give the config of the bags' run (run.json of its run "
                             f"folder names it)")
    unnamed = [b for b, t in bag_tasks.items() if not t]
    if not unnamed:
        return f"task '{task}'"
    which = "the bags do not" if len(unnamed) == len(bag_tasks) else f"{len(unnamed)} of the bags do not"
    return f"task '{task}' of --config ({which} name the task of their run)"


def load_theta(source: Path | str) -> list[float]:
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
        doc = read_yaml(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"--theta {source}: not valid YAML ({' '.join(str(exc).split())})") from None
    if isinstance(doc, list):
        return check_theta(f"--theta {source}", doc)
    for node in ("learner", "controller", "/**"):
        p = _section(doc, node)
        for key in ("theta", "theta0"):
            if key in p:
                return check_theta(f"--theta {source}: {node}.{key}", p[key])
    raise ValueError(f"--theta {source}: no 'theta' list found (expected learner: ros__parameters: "
                     f"theta: [...])")


def offline_updates(episodes: Sequence[Episode], settings: OfflineSettings,
                    iterations: int = 1) -> list[OfflineIteration]:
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
    batch = EpisodeBatch.from_episodes(usable, settings.absorbing_terminal)
    # a start far outside anything recorded (--theta 1e308) overflows the weights: no numpy
    # warnings, the update keeps theta or writes nothing non-finite (theta_yaml says so)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
        return _updates(usable, batch, settings, iterations)


def _updates(usable: list[Episode], batch: EpisodeBatch, settings: OfflineSettings,
             iterations: int) -> list[OfflineIteration]:
    theta = settings.theta0.copy()
    out: list[OfflineIteration] = []
    for k in range(iterations):
        # eq 16: one parameter-space ratio per episode for episode exploration, per-step
        # ratios for step exploration (the same function as the learner's reuse buffer)
        iw = episode_importance(usable, settings.policy, theta, settings.sigma,
                                settings.importance, settings.per_decision, settings.factor)
        lr = settings.learner
        if lr is None:
            res = mstep(batch, theta, settings.schedule, settings.policy,
                        episode_weights=iw.episode, reward_weights=iw.reward,
                        metric=settings.metric)  # eq 23 with eq 16 weights
        else:  # the learner's own update: shaping, eq 23, the bounded step; sigma kept
            lr.track_value(usable, iw.episode, theta, k)
            res, _, _ = lr.em_step(batch, usable, usable, theta, settings.sigma, iw.episode, iw.reward,
                                   adapt_sigma=False, factor_old=settings.factor)
        clipped = best_clipped = False
        best = None
        if lr is not None:  # as the learner: never outside the box (sigma is kept)
            th = lr.within_bounds(res.theta, settings.sigma, theta)[0]
            clipped = bool(np.any(th != res.theta))
            res = dataclasses.replace(res, theta=th)
            # the best so far may be the start: what is written is a theta the controllers accept
            best = lr.within_bounds(lr.theta_best, settings.sigma, lr.theta_best)[0].copy()
            best_clipped = bool(np.any(best != lr.theta_best))
        w = self_normalize(iw.log_w)  # trajectory weights, mean 1
        lw = iw.log_w[np.isfinite(iw.log_w)]
        out.append(OfflineIteration(
            iteration=k, theta_old=theta.copy(), theta=res.theta.copy(), episodes=len(usable),
            ess=float(iw.ess), w_max=float(w.max()), w_min=float(w.min()),
            log_w_range=float(lw.max() - lw.min()) if lw.size else float("nan"),
            updated=res.updated, reason=res.reason,
            value_estimate=float("nan") if lr is None else lr.value_estimate,
            theta_best=best, clipped=clipped, best_clipped=best_clipped))
        theta = res.theta
        if not res.updated:
            break
    return out


def theta_yaml(theta: Iterable[float]) -> str:
    """Parameter YAML: the learner's theta0 and the controller's theta (no YAML anchors);
    ValueError for a non-finite theta."""
    vals = check_theta("theta", list(theta))
    doc = {"learner": {"ros__parameters": {"theta0": list(vals)}},
           "controller": {"ros__parameters": {"deploy": True, "theta": list(vals)}}}
    return yaml.safe_dump(doc, default_flow_style=None, sort_keys=False)


def best_path(path: Path | str) -> Path:
    """Where theta_best goes beside a theta file: theta.yaml -> theta_best.yaml."""
    path = Path(path)
    return path.with_name(f"{path.stem}_best{path.suffix or '.yaml'}")


def write_theta(path: Path | str, theta: Iterable[float], force: bool = False) -> Path:
    """Write :func:`theta_yaml` atomically; FileExistsError unless ``force``."""
    path = Path(path)
    if path.exists() and not force:
        raise FileExistsError(f"--out {path} exists; pass --force to overwrite")
    text = theta_yaml(theta)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w", encoding="utf8") as f:
        f.write(text)
    os.replace(tmp, path)
    return path
