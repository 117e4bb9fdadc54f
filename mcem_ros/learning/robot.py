"""What a robot's config must say (``task: custom``, config/robot_template.yaml, or a shipped
task's config): the state's length, the feature blocks, the start parameters and their
exploration, the command limits and the safe command, the control rate. Read from the config's
``learner`` and ``controller`` sections (``/**`` merged in) and validated before anything
starts, with one line per problem that names ``section.field`` and what is allowed.

A shipped task fills in what the config leaves out from its model; ``custom`` has no model, so
``obs_dim``, ``features``, ``theta0``, ``u_low``, ``u_high`` and ``rate_hz`` are required.
The learning settings themselves (gamma, delta, ...) are :mod:`mcem_ros.learning.settings`'.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mcem_ros.learning.settings import LearnerSettings, task_defaults
from mcem_ros.learning.tasks import CUSTOM, BlockSpec, Task, format_blocks, make_policy, parse_blocks

#: allowed ranges (the nodes declare the same)
OBS_DIM = (1, 10000)
RATE_HZ = (0.1, 2000.0)
#: the fields a custom task's config must give, with what each one is
REQUIRED = {
    "obs_dim": "the length of state.x",
    "features": "one string of observation indices per output, e.g. ['0 1 2 3']",
    "theta0": "the start parameters, one per feature (e.g. all 0.0 with a sigma)",
    "u_low": "the lowest command per output",
    "u_high": "the highest command per output",
    "rate_hz": "the control rate (realtime) in Hz",
}


@dataclass(frozen=True)
class RobotSpec:
    """A robot's validated config."""

    task: str
    obs_dim: int
    blocks: tuple[BlockSpec, ...]
    theta0: np.ndarray
    sigma0: np.ndarray
    u_low: np.ndarray
    u_high: np.ndarray
    safe_command: np.ndarray
    rate_hz: float
    mode: str  #: the controller's: lockstep or realtime

    @property
    def action_dim(self) -> int:
        return len(self.blocks)


def _missing(task: Task, section: str, name: str) -> ValueError:
    where = f"{section}.{name}" if section else f"{name} (under '/**', for learner and controller)"
    return ValueError(f"{where} is required for task '{task.name}': {REQUIRED[name]}")


def _vector(where: str, value: Any, n: int, what: str) -> np.ndarray:
    """``n`` finite floats (one value stands for all), or a ValueError naming ``where``."""
    try:
        v = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.ndim == 1 and v.size == 1 and n > 1:
        v = np.full(n, float(v[0]))
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: expected {n} finite values ({what}), got {value!r}")
    return v


def _same(cfg: Mapping[str, Mapping[str, Any]], name: str) -> Any | None:
    """The value of ``name`` in the learner and controller sections (they must agree)."""
    vals = {s: cfg.get(s, {}).get(name) for s in ("learner", "controller")}
    given = {s: v for s, v in vals.items() if v is not None}
    if len(given) == 2 and given["learner"] != given["controller"]:
        raise ValueError(f"learner.{name} = {given['learner']!r} and controller.{name} = "
                         f"{given['controller']!r} differ: give it once, under '/**'")
    return next(iter(given.values()), None)


def robot_spec(cfg: Mapping[str, Mapping[str, Any]], task: Task) -> RobotSpec:
    """The robot of config ``cfg`` (sections as :func:`mcem_ros.core.config.load_config` reads
    them) for ``task``; ValueError with one line naming the first bad field."""
    learner, ctrl = cfg.get("learner", {}), cfg.get("controller", {})
    model = task.make_model() if task.has_model else None
    obs_dim = _same(cfg, "obs_dim")
    if obs_dim is None:
        if model is None:
            raise _missing(task, "", "obs_dim")
        obs_dim = int(model.obs_dim)
    if isinstance(obs_dim, bool) or not isinstance(obs_dim, int) or not OBS_DIM[0] <= obs_dim <= OBS_DIM[1]:
        raise ValueError(f"obs_dim = {obs_dim!r}: must be an integer in [{OBS_DIM[0]}, {OBS_DIM[1]}]")
    features = _same(cfg, "features")
    if features is None:
        if not task.blocks:
            raise _missing(task, "", "features")
        features = format_blocks(task.blocks)
    if isinstance(features, str) or not isinstance(features, (list, tuple)) or \
            not all(isinstance(f, str) for f in features):
        raise ValueError(f"features = {features!r}: must be a list of strings, one per output, "
                         f"e.g. ['0 1 2 3'] or ['0 1 const', '2 3']")
    try:
        blocks = parse_blocks(features)
        policy = make_policy(blocks, obs_dim)
    except ValueError as exc:
        raise ValueError(f"features: {exc}") from None
    n, a = policy.n_theta, policy.action_dim
    theta0 = learner.get("theta0") or list(task.theta0)
    if not theta0:
        raise _missing(task, "learner", "theta0")
    theta0 = _vector("learner.theta0", theta0, n, f"one per feature of {format_blocks(blocks)}")
    sigma_keys = {k: learner[k] for k in ("sigma", "sigma_relative") if k in learner}
    settings = LearnerSettings.from_params(dict(sigma_keys, theta0=theta0.tolist()), section="learner",
                                           defaults={"sigma_relative": task_defaults(task)["sigma_relative"]})
    try:
        sigma0 = settings.initial_sigma(theta0)
    except ValueError as exc:
        raise ValueError(f"learner.{exc}") from None
    limits = []
    for name in ("u_low", "u_high"):
        if name in ctrl:
            limits.append(_vector(f"controller.{name}", ctrl[name], a, "one per output"))
        elif model is not None:
            limits.append(np.asarray(getattr(model, name), dtype=float))
        else:
            raise _missing(task, "controller", name)
    lo, hi = limits
    if np.any(lo > hi):
        raise ValueError(f"controller.u_low = {lo.tolist()} must be <= controller.u_high = {hi.tolist()}")
    safe = _vector("controller.safe_command", ctrl.get("safe_command", [0.0] * a), a, "one per output")
    if np.any(safe < lo) or np.any(safe > hi):
        raise ValueError(f"controller.safe_command = {safe.tolist()}: must lie within [u_low, u_high] = "
                         f"[{lo.tolist()}, {hi.tolist()}]")
    rate = ctrl.get("rate_hz")
    if rate is None:
        if model is None:
            raise _missing(task, "controller", "rate_hz")
        rate = 1.0 / float(model.dt)
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not RATE_HZ[0] <= rate <= RATE_HZ[1]:
        raise ValueError(f"controller.rate_hz = {rate!r}: must be a number in [{RATE_HZ[0]}, {RATE_HZ[1]}] Hz")
    mode = ctrl.get("mode", "lockstep")
    if mode not in ("lockstep", "realtime"):
        raise ValueError(f"controller.mode = {mode!r}: allowed 'lockstep', 'realtime'")
    return RobotSpec(task.name, obs_dim, blocks, theta0, sigma0, lo, hi, safe, float(rate), mode)


__all__ = ["CUSTOM", "REQUIRED", "RobotSpec", "robot_spec"]
