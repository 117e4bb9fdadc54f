"""LearnerSettings: every learner option with its type, range, default and description, declared
once in :data:`FIELDS` (a machine-readable table the ROS node can declare its parameters from),
validated once (:meth:`LearnerSettings.from_params`); a Learner is built from them
(:meth:`mcem_ros.learning.learner.Learner.from_settings`) and keeps them in its checkpoint."""
from __future__ import annotations

import difflib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mcem_ros.core.config import coerce
from mcem_ros.core.params import Field, Table
from mcem_ros.learning.bounds import ThetaBounds
from mcem_ros.learning.covariance import COVARIANCES
from mcem_ros.learning.importance import IMPORTANCE_KINDS
from mcem_ros.learning.mstep import METRICS
from mcem_ros.learning.policy import EXPLORATION_MODES
from mcem_ros.learning.rewards import TRANSFORMS
from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule, Schedule
from mcem_ros.learning.shaping import WEIGHTINGS
from mcem_ros.learning.sigma import ADAPTATIONS, relative_sigma
from mcem_ros.learning.trust import TRUST_REGIONS

#: the learner's algorithms: MCEM, PoWER (its fixed-horizon case), CMA-ES
ALGORITHMS = ("mcem", "power", "cma")


_F = Field
#: the table of every learner setting (defaults = the measured "new defaults"; the paper's
#: settings are :meth:`LearnerSettings.paper`)
FIELDS: Table = (
    _F("algorithm", "str", "mcem", "mcem (geometric horizon a(T)), power (fixed horizon H) or cma "
       "(CMA-ES over theta: deterministic episodes; its bags cannot be reweighted)",
       choices=ALGORITHMS),
    _F("gamma", "float", 0.95, "discount factor gamma (MCEM needs gamma < delta)", 0.0, 1.0),
    _F("delta", "float", 0.99, "MCEM horizon parameter: T ~ (1 - delta) delta^T", 0.0, 1.0,
       lo_open=True, hi_open=True),
    _F("horizon", "int", 80, "PoWER's fixed horizon H (algorithm power)", 0, None),
    _F("max_horizon", "int", 0, "cap on the sampled T (0 = none)", 0, None),
    _F("exploration", "str", "episode", "step: eps_t fresh each step (eq 17); episode: eps held per "
       "episode; mirrored: held, in antithetic pairs (episode 2k + 1 runs -eps of 2k)",
       choices=EXPLORATION_MODES),
    _F("sigma", "float_list", [], "exploration std per parameter (one value = all; empty = sigma_relative)"),
    _F("sigma_relative", "float", 0.5,
       "sigma_k = c |theta0_k| (floor c max(mean |theta0|, 1e-3)) when sigma is empty",
       0.0, None, lo_open=True),
    _F("sigma_adaptation", "str", "power", "none (paper), em (plain EM variance), power (EM variance "
       "over sigma_pool episodes, clipped to sigma_bounds), csa (path-length step size)",
       choices=ADAPTATIONS),
    _F("sigma_bounds", "float_list", [0.1, 3.0], "[lo, hi]: sigma stays in [lo, hi] * sigma0 (power, csa)"),
    _F("sigma_min", "float", 1e-6, "floor of every sigma_k the em and power adaptations give", 0.0, None),
    _F("sigma_pool", "int", 0,
       "episodes for power's variance, best by weighted return (0 = those of the update)", 0, None),
    _F("covariance", "str", "diagonal", "exploration covariance of eps held per episode: diagonal "
       "(diag sigma^2, sigma by sigma_adaptation) or full (Sigma = L L^T blended with the weighted "
       "second moment of eps~ at covariance_rate, sqrt(diag Sigma) clipped to sigma_bounds; "
       "sigma_adaptation none: sigma fixed, correlations learned; not with exploration step)", choices=COVARIANCES),
    _F("covariance_rate", "float", 0.0, "full covariance: the learning rate c of Sigma <- (1 - c) "
       "Sigma + c C* (0 = CMA-ES's rank-mu rate from mu_eff and the number of parameters)", 0.0, 1.0),
    _F("covariance_condition", "float", 1e4, "full covariance: the largest condition number of "
       "Sigma's correlation matrix (shrunk toward I beyond it)", 1.0, None),
    _F("episodes_per_iteration", "int", 20, "episodes per update", 1, None),
    _F("theta0", "float_list", [], "start parameters (empty = the task's)"),
    _F("theta_bounds", "float_list", [], "[lo_0, hi_0, lo_1, hi_1, ...]: the box every theta stays "
       "in, the learner clips to it and the controller rejects assignments outside it (empty = "
       "theta0 +- 10 max(|theta0|, sigma0))"),
    _F("max_theta_step", "float_list", [], "largest change of theta_k from the last accepted theta "
       "(one value or one per parameter; empty = no limit; not with algorithm cma)"),
    _F("run_seed", "int", 0, "seed of every episode's streams (with the episode id)", 0, None),
    _F("reuse_iterations", "int", 2, "reuse episodes of this many past iterations with importance weights",
       0, None),
    _F("per_decision", "bool", False, "per-decision (prefix) ratios for step exploration"),
    _F("importance", "str", "balance", "standard (own density) or balance (mixture over the reused "
       "iterations) for episode exploration", choices=IMPORTANCE_KINDS),
    _F("best_n", "int", 0, "Kober's best-N rollouts, unweighted (0 = off; excludes reuse)", 0, None),
    _F("absorbing_terminal", "bool", True,
       "an episode ended on a terminal state counts as T + 1 steps in eq 23"),
    _F("metric", "str", "identity", "W_it of eq 23: phi (phi phi^T / phi^T phi, the paper) or identity "
       "(Q-weighted mean of eps~, for episode exploration)", choices=METRICS),
    _F("shared_horizon", "bool", False,
       "one T ~ a(T) per iteration for all its episodes (else one per episode)"),
    _F("weighting", "str", "rank", "E-step return shaping (mcem_ros.learning.shaping): return "
       "(Q-weighted, the paper), rank (log-rank utilities over the weighted quantile, CMA-ES), elite "
       "(Q-weighted top elite_fraction of the weighted batch, best-N with reuse), exp (exp(Q / eta), "
       "eta for weight_ess)", choices=WEIGHTINGS),
    _F("elite_fraction", "float", 0.5, "rho: the top fraction of the importance-weighted batch that "
       "rank and elite weight", 0.0, 1.0, lo_open=True),
    _F("weight_ess", "float", 0.5, "exp weighting: ESS of the utilities / ESS of the importance "
       "weights", 0.0, 1.0, lo_open=True),
    _F("trust_region", "str", "ess", "bounded step (mcem_ros.learning.trust): none, ess (this batch "
       "keeps ESS >= trust_ess N at the new theta, sigma), kl (KL(old || new) <= trust_kl)",
       choices=TRUST_REGIONS),
    _F("trust_ess", "float", 0.3, "ess trust region: the floor of ESS / N of the batch at the next "
       "theta", 0.0, 1.0, lo_open=True),
    _F("trust_kl", "float", 1.0, "kl trust region: the bound on KL(old || new)", 0.0, None, lo_open=True),
    _F("reward_transform", "str", "none", "map to rewards >= 0: none, exp (exp(scale r)), "
       "shift (scale (r + shift)), clip (max(r, 0))", choices=TRANSFORMS),
    _F("reward_shift", "float", 0.0, "shift of the 'shift' transform"),
    _F("reward_scale", "float", 1.0, "scale of the 'exp' and 'shift' transforms", 0.0, None, lo_open=True),
    _F("popsize", "int", 0, "cma: candidates per generation (0 = episodes_per_iteration / "
       "episodes_per_candidate)", 0, None),
    _F("episodes_per_candidate", "int", 5, "cma: episodes each candidate theta runs", 1, None),
    _F("cma_horizon", "int", 0, "cma: horizon of every episode (0 = delta / (1 - delta))", 0, None),
)
_BY_NAME = {f.name: f for f in FIELDS}
#: the names of every setting
SETTING_NAMES = frozenset(_BY_NAME)
#: the paper's method where the defaults differ: eps fresh each step (eq 17), fixed sigma, no
#: reuse, the paper's W_it and episode lengths
PAPER: dict[str, Any] = {"exploration": "step", "sigma_adaptation": "none", "reuse_iterations": 0,
                         "absorbing_terminal": False, "importance": "standard", "metric": "phi",
                         "weighting": "return", "trust_region": "none"}


def field_table() -> list[dict[str, Any]]:
    """[{'name', 'type', 'default', 'range', 'description'}] of every setting."""
    return [f.as_row() for f in FIELDS]


#: the settings the box of theta (theta_bounds, max_theta_step) depends on
BOX_FIELDS = ("algorithm", "theta0", "sigma", "sigma_relative", "theta_bounds", "max_theta_step")


def _check_box(vals: Mapping[str, Any], where: str) -> None:
    if vals["algorithm"] == "cma" and vals["max_theta_step"]:
        raise ValueError(f"{where}max_theta_step = {vals['max_theta_step']}: not with algorithm "
                         f"cma (its candidates differ by more than one step); leave it empty")


@dataclass(frozen=True)
class LearnerSettings:
    """Validated learner settings (see :data:`FIELDS` for each one's meaning and range)."""

    values: Mapping[str, Any]

    def __getattr__(self, name: str) -> Any:
        if name in _BY_NAME:
            return self.values[name]
        raise AttributeError(name)

    @classmethod
    def from_params(cls, d: Mapping[str, Any], section: str | None = "learner",
                    defaults: Mapping[str, Any] | None = None) -> LearnerSettings:
        """From a flat dict, or ``d[section]`` (also ``d[section]['ros__parameters']``).

        Unknown keys are rejected with a "did you mean"; bad values with one line naming the
        field and its allowed range. ``defaults`` replace the table's defaults (e.g. a task's).
        """
        if section is not None and section in d and isinstance(d[section], Mapping):
            d = d[section]
            if "ros__parameters" in d:
                d = d["ros__parameters"]
        where = f"{section}: " if section else ""
        vals = {f.name: f.default for f in FIELDS}
        for src in (defaults or {}), d:
            for k, v in src.items():
                if k not in _BY_NAME:
                    near = difflib.get_close_matches(k, list(_BY_NAME), n=1)
                    hint = f"; did you mean {near[0]!r}?" if near else f"; allowed: {sorted(_BY_NAME)}"
                    raise ValueError(f"{where}unknown setting {k!r}{hint}")
                vals[k] = _BY_NAME[k].check(v, where)
        lo_hi = vals["sigma_bounds"]
        if len(lo_hi) != 2 or not 0 < lo_hi[0] <= 1 <= lo_hi[1]:
            raise ValueError(f"{where}sigma_bounds = {lo_hi}: must be [lo, hi] with 0 < lo <= 1 <= hi")
        if vals["algorithm"] == "mcem" and not vals["gamma"] < vals["delta"]:
            raise ValueError(
                f"{where}gamma = {vals['gamma']}, delta = {vals['delta']}: MCEM needs gamma < delta < 1")
        _check_box(vals, where)
        if vals["covariance"] == "full" and vals["exploration"] == "step":
            raise ValueError(f"{where}covariance = 'full' needs eps held per episode: set exploration "
                             "to episode or mirrored (step keeps a diagonal sigma), or covariance: diagonal")
        if vals["weighting"] != "return" and vals["per_decision"]:
            raise ValueError(f"{where}weighting = {vals['weighting']!r} shapes whole episodes: "
                             "set per_decision = false")
        if vals["best_n"] > 0 and vals["reuse_iterations"] > 0:
            raise ValueError(f"{where}best_n = {vals['best_n']} and reuse_iterations = "
                             f"{vals['reuse_iterations']}: exclusive, set one to 0")
        return cls(vals)

    @classmethod
    def paper(cls, **overrides: Any) -> LearnerSettings:
        """The paper's method: eps fresh each step, fixed sigma, no reuse (give sigma)."""
        return cls.from_params({**PAPER, **overrides}, section=None)

    def replace(self, **changes: Any) -> LearnerSettings:
        return LearnerSettings.from_params({**self.values, **changes}, section=None)

    def schedule(self) -> Schedule:
        """a(T) and b(t) of the algorithm: PoWER's fixed horizon, else MCEM's geometric one."""
        v = self.values
        if v["algorithm"] == "power":
            return FixedSchedule(v["horizon"])
        return GeometricSchedule(v["gamma"], v["delta"], max_horizon=v["max_horizon"] or None)

    def reward_transform_spec(self) -> dict[str, Any] | None:
        """The reward transform (mcem_ros.learning.rewards.make_transform's spec; None: none)."""
        v = self.values
        if v["reward_transform"] == "none":
            return None
        return {"name": v["reward_transform"], "shift": v["reward_shift"], "scale": v["reward_scale"]}

    def start_theta(self, n: int, theta0: npt.ArrayLike | None = None) -> np.ndarray:
        """theta0 of ``n`` parameters: the setting, else ``theta0`` (ValueError naming it)."""
        given = self.values["theta0"]
        th = np.asarray(given if len(given) else ([] if theta0 is None else theta0), dtype=float)
        if th.shape != (n,):
            raise ValueError(f"theta0: expected {n} values, got {th.size}")
        return th

    def initial_sigma(self, theta0: np.ndarray) -> np.ndarray:
        """sigma0 per parameter: ``sigma`` if given, else ``sigma_relative`` times |theta0| (a
        theta0 of all zeros gives no scale: ValueError asking for ``sigma``)."""
        n = len(theta0)
        if self.values["sigma"]:
            s = np.asarray(self.values["sigma"], dtype=float)
            if s.size == 1:
                s = np.full(n, s[0])
            if s.shape != (n,) or np.any(s < 0):
                raise ValueError(f"sigma: expected {n} values >= 0 (or one), got {self.values['sigma']}")
            if not np.any(s):
                raise ValueError(f"sigma = {self.values['sigma']}: all zero explores nothing, so the "
                                 "learner never moves theta; allowed: values >= 0, at least one > 0")
            return s
        theta0 = np.asarray(theta0, dtype=float)
        if theta0.size and not np.any(theta0):
            raise ValueError(f"sigma: theta0 is all zero, so sigma_relative = "
                             f"{self.values['sigma_relative']:g} (sigma_k = c |theta0_k|) explores "
                             f"nothing: set sigma, e.g. sigma: [1.0] (one value for every parameter, "
                             f"in units of command per unit of feature)")
        return relative_sigma(theta0, self.values["sigma_relative"])

    def bounds(self, n: int, theta0: npt.ArrayLike | None) -> ThetaBounds:
        """theta_bounds and max_theta_step of ``n`` parameters (:mod:`mcem_ros.learning.bounds`:
        the default box from ``theta0`` and :meth:`initial_sigma`; None: theta_bounds must be
        given)."""
        th = None if theta0 is None else np.asarray(theta0, dtype=float)
        return ThetaBounds.resolve(self.values["theta_bounds"], self.values["max_theta_step"], n, th,
                                   None if th is None else self.initial_sigma(th))


def task_defaults(task: Any) -> dict[str, Any]:
    """The settings whose defaults depend on the task (mcem_ros.learning.tasks.Task); a task
    that starts from theta0 = 0 (gym) explores with its own sigma, since sigma_relative has no
    scale there."""
    d: dict[str, Any] = {"gamma": float(task.gamma), "theta0": [float(v) for v in task.theta0],
                         "sigma_relative": float(task.sigma_relative)}
    if task.theta0 and not any(task.theta0) and task.sigma > 0:
        d["sigma"] = [float(task.sigma)]
    return d


def box_settings(params: Mapping[str, Any], task: Any, where: str = "") -> LearnerSettings:
    """Settings with the BOX_FIELDS of ``params`` (each checked as in the table; the others at
    their defaults and not checked across): what the controller and `mcem run` need for
    :meth:`LearnerSettings.bounds` without the rest of a learner's settings."""
    vals = {f.name: f.default for f in FIELDS}
    vals.update(task_defaults(task))
    for k in BOX_FIELDS:
        if k in params:
            vals[k] = _BY_NAME[k].check(params[k], where)
    _check_box(vals, where)
    return LearnerSettings(vals)


#: the settings of the box every theta of a run lies in (the learner's and each controller's)
BOUND_KEYS = ("theta_bounds", "max_theta_step")


def shared_box(learner: Mapping[str, Any], controller: Mapping[str, Any]) -> dict[str, Any]:
    """The run's ``theta_bounds`` / ``max_theta_step`` as a config gives them: the controller's or
    the learner's section (one run, one box: ValueError when both set one and they differ)."""
    given: dict[str, Any] = {}
    for k in BOUND_KEYS:
        a, b = controller.get(k), learner.get(k)
        if a is not None and b is not None and coerce({k: a}) != coerce({k: b}):
            raise ValueError(f"controller.{k} = {a} and learner.{k} = {b} differ: set it in one of "
                             "them, the learner and the controllers of a run share one value")
        if a is not None or b is not None:
            given[k] = a if a is not None else b
    return given


def learner_settings(params: Mapping[str, Any], task: Any) -> LearnerSettings:
    """LearnerSettings of a learner's parameters (a config section or the node's parameter
    values; keys that are not settings, e.g. `features` or `workers`, are the node's own)."""
    given = {k: v for k, v in params.items() if k in _BY_NAME}
    defaults = task_defaults(task)
    rel = given.get("sigma_relative", defaults.get("sigma_relative"))
    if given.get("sigma") and rel != defaults.get("sigma_relative", _BY_NAME["sigma_relative"].default):
        raise ValueError(f"sigma = {given['sigma']} and sigma_relative = {rel!r}: sigma_relative "
                         "applies only when sigma is empty; give one of them")
    return LearnerSettings.from_params(given, section=None, defaults=defaults)


def schedule_settings(schedule: Mapping[str, Any]) -> dict[str, Any]:
    """The settings a schedule's spec (mcem_ros.learning.schedules) stands for: PoWER's
    algorithm and horizon (gamma 1), or MCEM's with its gamma, delta and max_horizon."""
    if schedule.get("type") == "power":
        return {"algorithm": "power", "horizon": int(schedule["H"]), "gamma": 1.0}
    return {"algorithm": "mcem", "gamma": float(schedule["gamma"]), "delta": float(schedule["delta"]),
            "max_horizon": int(schedule.get("max_horizon") or 0)}


#: the constructor's options of a Learner that are not settings (kept in its checkpoint)
OPTIONS = ("bounds", "buffer_capacity", "rcond")


def checkpoint_settings(config: Mapping[str, Any], schedule: Mapping[str, Any]
                        ) -> tuple[LearnerSettings, dict[str, Any]]:
    """(settings, the other constructor options) of a Learner checkpoint's ``config``: its
    settings, or those of a checkpoint written before they were stored (the constructor's
    arguments: the paper's defaults where one is missing, the algorithm and delta from
    ``schedule``'s spec)."""
    options = {k: config[k] for k in OPTIONS if k in config}
    if "settings" in config:
        return LearnerSettings.from_params(config["settings"], section=None), options
    old = {k: v for k, v in config.items() if k in _BY_NAME}
    rt = config.get("reward_transform") or {"name": "none"}
    old.update(reward_transform=rt.get("name", "none"), reward_shift=rt.get("shift", 0.0),
               reward_scale=rt.get("scale", 1.0))
    if "sigma_bounds" in old:
        old["sigma_bounds"] = list(old["sigma_bounds"])
    if config.get("adapt_sigma") and old.get("sigma_adaptation", "none") == "none":
        old["sigma_adaptation"] = "em"
    old = {**schedule_settings(schedule), **old}
    return LearnerSettings.from_params({**PAPER, **old}, section=None), options



__all__ = ["Field", "FIELDS", "PAPER", "SETTING_NAMES", "field_table", "LearnerSettings", "box_settings",
           "BOUND_KEYS", "shared_box", "checkpoint_settings", "schedule_settings", "learner_settings", "task_defaults"]
