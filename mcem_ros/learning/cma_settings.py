"""The settings of a CMA-ES run (node parameters or a config section) turned into the checked
constructor arguments of :class:`mcem_ros.learning.cmaes.CmaLearner`, with the defaults filled in."""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from mcem_ros.core.checks import check_int
from mcem_ros.core.params import Field, Table
from mcem_ros.learning.policy import LinearGaussianPolicy

#: settings of :func:`mcem_ros.learning.cmaes.build_cma_learner` (all optional: None = the default
#: :func:`cma_arguments` derives)
SETTINGS: Table = (
    Field("popsize", "int", None, "candidates per generation (None: episodes_per_iteration / "
          "episodes_per_candidate when that is given, else pycma's 4 + floor(3 ln n))", 2, None),
    Field("episodes_per_candidate", "int", None, "episodes each candidate runs (None: 1)", 1, None),
    Field("episodes_per_iteration", "int", None, "popsize x episodes_per_candidate (None: that)", 2, None),
    Field("horizon", "int", None, "horizon of every episode (None: round(delta / (1 - delta)))", 0, None),
    Field("delta", "float", None, "the MCEM horizon parameter the horizon derives from (None: 0.99)",
          0.0, 1.0, lo_open=True, hi_open=True),
    Field("sigma0", "float_list", None, "initial step size, one or one per parameter, the largest is "
          "used (None: the task's sigma)", 0.0, None, lo_open=True),
    Field("theta0", "float_list", None, "initial mean (None: the task's theta0)"),
    Field("run_seed", "int", None, "seed of the episode streams (None: 0)", 0, None),
    Field("gamma", "float", None, "discount factor (None: the task's)", 0.0, 1.0),
)


def default_popsize(n_theta: int) -> int:
    """pycma's default population size 4 + floor(3 ln n)."""
    return 4 + int(math.floor(3 * math.log(max(int(n_theta), 1))))


def mean_horizon(delta: float) -> int:
    """round(E[T]) = round(delta / (1 - delta)) of the MCEM horizon T ~ (1 - delta) delta^T."""
    if not (np.isfinite(delta) and 0.0 < delta < 1.0):
        raise ValueError(f"delta must be in (0, 1), got {delta}")
    return int(round(delta / (1.0 - delta)))


def _popsize(s: dict[str, Any], m: int) -> Any:
    """popsize from 'popsize' and / or 'episodes_per_iteration' = popsize x m (None: default)."""
    popsize = s["popsize"]
    if popsize is not None:
        popsize = check_int("setting 'popsize'", popsize, 2)
    if s["episodes_per_iteration"] is not None:
        epi = check_int("setting 'episodes_per_iteration'", s["episodes_per_iteration"], 2)
        if popsize is None:
            if epi % m or epi // m < 2:
                raise ValueError(f"setting 'episodes_per_iteration' = {epi} must be a multiple "
                                 f">= 2 x of 'episodes_per_candidate' = {m}")
            popsize = epi // m
        elif popsize * m != epi:
            raise ValueError(f"setting 'episodes_per_iteration' = {epi} must equal 'popsize' x "
                             f"'episodes_per_candidate' = {popsize} x {m}")
    return popsize


def _horizon(s: dict[str, Any]) -> int:
    """'horizon', else round(delta / (1 - delta)) with 'delta' (0.99)."""
    if s["horizon"] is not None:
        return check_int("setting 'horizon'", s["horizon"], 0)
    delta = 0.99 if s["delta"] is None else s["delta"]
    try:
        return mean_horizon(float(delta))
    except (TypeError, ValueError):
        raise ValueError(f"setting 'delta' must be in (0, 1), got {delta!r}") from None


def cma_arguments(settings: Mapping[str, Any], policy: LinearGaussianPolicy, task) -> dict[str, Any]:
    """CmaLearner keyword arguments (theta0, sigma0, popsize, ...) from settings (see
    :data:`SETTINGS`; None or missing = default).

    popsize (default: from episodes_per_iteration / episodes_per_candidate when that is given,
    else pycma's 4 + floor(3 ln n)); episodes_per_candidate m (1); episodes_per_iteration (if
    given with popsize it must equal popsize * m); horizon T (default round(delta / (1 - delta))
    with delta 0.99); sigma0 (number or list, the largest is used; task.sigma); theta0
    (task.theta0); run_seed (0); gamma (task.gamma).
    """
    names = [f.name for f in SETTINGS]
    unknown = sorted(set(settings) - set(names))
    if unknown:
        raise ValueError(f"build_cma_learner: unknown settings {unknown}; allowed {names}")
    s = {k: settings.get(k) for k in names}
    m = 1 if s["episodes_per_candidate"] is None else check_int(
        "setting 'episodes_per_candidate'", s["episodes_per_candidate"], 1)
    popsize = _popsize(s, m)
    horizon = _horizon(s)
    n = policy.n_theta
    theta0 = list(task.theta0) if s["theta0"] is None or len(np.atleast_1d(s["theta0"])) == 0 \
        else s["theta0"]
    try:
        theta0 = np.asarray(theta0, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"setting 'theta0' must be {n} numbers, got {theta0!r}") from None
    if theta0.shape != (n,) or not np.all(np.isfinite(theta0)):
        raise ValueError(f"setting 'theta0' must be {n} finite numbers, got {theta0.tolist()}")
    sigma0 = task.sigma if s["sigma0"] is None else s["sigma0"]
    try:
        s0 = np.atleast_1d(np.asarray(sigma0, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(f"setting 'sigma0' must be a number > 0 or {n} of them, got {sigma0!r}") from None
    if s0.ndim != 1 or s0.size not in (1, n) or not np.all(np.isfinite(s0)) or np.any(s0 <= 0):
        raise ValueError(f"setting 'sigma0' must be a number > 0 or {n} of them, got {sigma0!r}")
    run_seed = 0 if s["run_seed"] is None else check_int("setting 'run_seed'", s["run_seed"], 0)
    gamma = float(task.gamma) if s["gamma"] is None else s["gamma"]
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating)) \
            or not (np.isfinite(gamma) and 0.0 <= gamma <= 1.0):
        raise ValueError(f"setting 'gamma' must be in [0, 1], got {gamma!r}")
    return {"theta0": theta0, "sigma0": s0, "popsize": popsize, "episodes_per_candidate": m,
            "horizon": horizon, "run_seed": run_seed, "gamma": float(gamma)}
