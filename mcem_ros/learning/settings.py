"""LearnerSettings: every learner option with its type, range, default and description, declared
once in :data:`FIELDS` (a machine-readable table the ROS node can declare its parameters from),
validated once (:meth:`LearnerSettings.from_params`), and turned into a Learner once
(:func:`build_learner`)."""
from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np
import numpy.typing as npt

from mcem_ros.learning.bounds import ThetaBounds


@dataclass(frozen=True)
class Field:
    """One setting: name, type ('str', 'float', 'int', 'bool', 'float_list'), default,
    range (lo, hi; None = open) or choices, and a one-line description."""

    name: str
    type: str
    default: Any
    description: str
    lo: Optional[float] = None
    hi: Optional[float] = None
    choices: Tuple[str, ...] = ()
    lo_open: bool = False
    hi_open: bool = False

    def allowed(self) -> str:
        if self.choices:
            return f"one of {list(self.choices)}"
        if self.lo is None and self.hi is None:
            return "any finite value"
        lb = "(" if self.lo_open else "["
        hb = ")" if self.hi_open else "]"
        return f"in {lb}{'-inf' if self.lo is None else self.lo}, {'inf' if self.hi is None else self.hi}{hb}"

    def check(self, value: Any, where: str = "") -> Any:
        """``value`` as this field's type, in its range; else ValueError naming the field."""
        return _check(self, value, where)

    def as_row(self) -> Dict[str, Any]:
        rng = list(self.choices) if self.choices else [self.lo, self.hi]
        return {"name": self.name, "type": self.type, "default": self.default, "range": rng,
                "description": self.description}


_F = Field
#: the table of every learner setting (defaults = the measured "new defaults"; the paper's
#: settings are :meth:`LearnerSettings.paper`)
FIELDS: Tuple[Field, ...] = (
    _F("algorithm", "str", "mcem", "mcem (geometric horizon a(T)), power (fixed horizon H) or cma "
       "(CMA-ES over theta: deterministic episodes; its bags cannot be reweighted)",
       choices=("mcem", "power", "cma")),
    _F("gamma", "float", 0.95, "discount factor gamma (MCEM needs gamma < delta)", 0.0, 1.0, hi_open=True),
    _F("delta", "float", 0.99, "MCEM horizon parameter: T ~ (1 - delta) delta^T", 0.0, 1.0,
       lo_open=True, hi_open=True),
    _F("horizon", "int", 80, "PoWER's fixed horizon H (algorithm power)", 0, None),
    _F("max_horizon", "int", 0, "cap on the sampled T (0 = none)", 0, None),
    _F("exploration", "str", "episode", "step: eps_t fresh each step (eq 17); episode: eps held per "
       "episode; mirrored: held, in antithetic pairs (episode 2k + 1 runs -eps of 2k)",
       choices=("step", "episode", "mirrored")),
    _F("sigma", "float_list", [], "exploration std per parameter (one value = all; empty = sigma_relative)"),
    _F("sigma_relative", "float", 0.5,
       "sigma_k = c |theta0_k| (floor c max(mean |theta0|, 1e-3)) when sigma is empty",
       0.0, None, lo_open=True),
    _F("sigma_adaptation", "str", "power", "none (paper), em (plain EM variance), power (EM variance "
       "over sigma_pool episodes, clipped to sigma_bounds), csa (path-length step size)",
       choices=("none", "em", "power", "csa")),
    _F("sigma_bounds", "float_list", [0.1, 3.0], "[lo, hi]: sigma stays in [lo, hi] * sigma0 (power, csa)"),
    _F("sigma_pool", "int", 0,
       "episodes for power's variance, best by weighted return (0 = those of the update)", 0, None),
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
       "iterations) for episode exploration", choices=("standard", "balance")),
    _F("best_n", "int", 0, "Kober's best-N rollouts, unweighted (0 = off; excludes reuse)", 0, None),
    _F("absorbing_terminal", "bool", True,
       "an episode ended on a terminal state counts as T + 1 steps in eq 23"),
    _F("metric", "str", "identity", "W_it of eq 23: phi (phi phi^T / phi^T phi, the paper) or identity "
       "(Q-weighted mean of eps~, for episode exploration)", choices=("phi", "identity")),
    _F("shared_horizon", "bool", False,
       "one T ~ a(T) per iteration for all its episodes (else one per episode)"),
    _F("weighting", "str", "rank", "E-step return shaping (mcem_ros.learning.shaping): return "
       "(Q-weighted, the paper), rank (log-rank utilities over the weighted quantile, CMA-ES), elite "
       "(Q-weighted top elite_fraction of the weighted batch, best-N with reuse), exp (exp(Q / eta), "
       "eta for weight_ess)", choices=("return", "rank", "elite", "exp")),
    _F("elite_fraction", "float", 0.5, "rho: the top fraction of the importance-weighted batch that "
       "rank and elite weight", 0.0, 1.0, lo_open=True),
    _F("weight_ess", "float", 0.5, "exp weighting: ESS of the utilities / ESS of the importance "
       "weights", 0.0, 1.0, lo_open=True),
    _F("trust_region", "str", "ess", "bounded step (mcem_ros.learning.trust): none, ess (this batch "
       "keeps ESS >= trust_ess N at the new theta, sigma), kl (KL(old || new) <= trust_kl)",
       choices=("none", "ess", "kl")),
    _F("trust_ess", "float", 0.3, "ess trust region: the floor of ESS / N of the batch at the next "
       "theta", 0.0, 1.0, lo_open=True),
    _F("trust_kl", "float", 1.0, "kl trust region: the bound on KL(old || new)", 0.0, None, lo_open=True),
    _F("reward_transform", "str", "none", "map to rewards >= 0: none, exp (exp(scale r)), "
       "shift (scale (r + shift)), clip (max(r, 0))", choices=("none", "exp", "shift", "clip")),
    _F("reward_shift", "float", 0.0, "shift of the 'shift' transform"),
    _F("reward_scale", "float", 1.0, "scale of the 'exp' and 'shift' transforms", 0.0, None, lo_open=True),
    _F("popsize", "int", 0, "cma: candidates per generation (0 = episodes_per_iteration / "
       "episodes_per_candidate)", 0, None),
    _F("episodes_per_candidate", "int", 5, "cma: episodes each candidate theta runs", 1, None),
    _F("cma_horizon", "int", 0, "cma: horizon of every episode (0 = delta / (1 - delta))", 0, None),
)
_BY_NAME = {f.name: f for f in FIELDS}
#: the paper's method where the defaults differ: eps fresh each step (eq 17), fixed sigma, no
#: reuse, the paper's W_it and episode lengths
PAPER: Dict[str, Any] = {"exploration": "step", "sigma_adaptation": "none", "reuse_iterations": 0,
                         "absorbing_terminal": False, "importance": "standard", "metric": "phi",
                         "weighting": "return", "trust_region": "none"}


def field_table() -> List[Dict[str, Any]]:
    """[{'name', 'type', 'default', 'range', 'description'}] of every setting."""
    return [f.as_row() for f in FIELDS]


def _check(f: Field, v: Any, where: str) -> Any:
    bad = f"{where}{f.name} = {v!r}: must be "
    if f.type == "str":
        if not isinstance(v, str) or (f.choices and v not in f.choices):
            raise ValueError(bad + f.allowed())
        return v
    if f.type == "bool":
        if not isinstance(v, (bool, np.bool_)):
            raise ValueError(bad + "true or false")
        return bool(v)
    if f.type == "float_list":
        vals = [v] if isinstance(v, (int, float)) and not isinstance(v, bool) else v
        try:
            arr = [float(x) for x in vals]
        except (TypeError, ValueError):
            raise ValueError(bad + "a list of finite numbers") from None
        if not all(np.isfinite(arr)):
            raise ValueError(bad + "a list of finite numbers")
        return arr
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ValueError(bad + f"a number {f.allowed()}")
    if f.type == "int":
        if int(v) != v:
            raise ValueError(bad + f"an integer {f.allowed()}")
        v = int(v)
    else:
        v = float(v)
        if not np.isfinite(v):
            raise ValueError(bad + f"finite, {f.allowed()}")
    lo_bad = f.lo is not None and (v <= f.lo if f.lo_open else v < f.lo)
    hi_bad = f.hi is not None and (v >= f.hi if f.hi_open else v > f.hi)
    if lo_bad or hi_bad:
        raise ValueError(bad + f.allowed())
    return v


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
    def from_params(cls, d: Mapping[str, Any], section: Optional[str] = "learner",
                    defaults: Optional[Mapping[str, Any]] = None) -> "LearnerSettings":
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
                vals[k] = _check(_BY_NAME[k], v, where)
        lo_hi = vals["sigma_bounds"]
        if len(lo_hi) != 2 or not 0 < lo_hi[0] <= 1 <= lo_hi[1]:
            raise ValueError(f"{where}sigma_bounds = {lo_hi}: must be [lo, hi] with 0 < lo <= 1 <= hi")
        if vals["algorithm"] == "mcem" and not vals["gamma"] < vals["delta"]:
            raise ValueError(
                f"{where}gamma = {vals['gamma']}, delta = {vals['delta']}: MCEM needs gamma < delta < 1")
        _check_box(vals, where)
        if vals["weighting"] != "return" and vals["per_decision"]:
            raise ValueError(f"{where}weighting = {vals['weighting']!r} shapes whole episodes: "
                             "set per_decision = false")
        if vals["best_n"] > 0 and vals["reuse_iterations"] > 0:
            raise ValueError(f"{where}best_n = {vals['best_n']} and reuse_iterations = "
                             f"{vals['reuse_iterations']}: exclusive, set one to 0")
        return cls(vals)

    @classmethod
    def paper(cls, **overrides: Any) -> "LearnerSettings":
        """The paper's method: eps fresh each step, fixed sigma, no reuse (give sigma)."""
        return cls.from_params({**PAPER, **overrides}, section=None)

    def replace(self, **changes: Any) -> "LearnerSettings":
        return LearnerSettings.from_params({**self.values, **changes}, section=None)

    def initial_sigma(self, theta0: np.ndarray) -> np.ndarray:
        """sigma0 per parameter: ``sigma`` if given, else ``sigma_relative`` times |theta0| (a
        theta0 of all zeros gives no scale: ValueError asking for ``sigma``)."""
        from mcem_ros.learning.sigma import relative_sigma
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

    def bounds(self, n: int, theta0: Optional[npt.ArrayLike]) -> ThetaBounds:
        """theta_bounds and max_theta_step of ``n`` parameters (:mod:`mcem_ros.learning.bounds`:
        the default box from ``theta0`` and :meth:`initial_sigma`; None: theta_bounds must be
        given)."""
        th = None if theta0 is None else np.asarray(theta0, dtype=float)
        return ThetaBounds.resolve(self.values["theta_bounds"], self.values["max_theta_step"], n, th,
                                   None if th is None else self.initial_sigma(th))


def build_learner(settings: LearnerSettings, policy, theta0: Optional[npt.ArrayLike] = None):
    """The learner of ``settings`` for ``policy``: a Learner (MCEM, PoWER) or, for algorithm
    'cma', a CmaLearner; ``theta0`` is used when settings.theta0 is empty."""
    from mcem_ros.learning.learner import Learner
    from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule, Schedule
    v = settings.values
    th = np.asarray(v["theta0"] or (theta0 if theta0 is not None else []), dtype=float)
    if th.shape != (policy.n_theta,):
        raise ValueError(f"theta0: expected {policy.n_theta} values, got {th.size}")
    if v["algorithm"] == "cma":
        from mcem_ros.learning.cmaes import CmaLearner
        from mcem_ros.learning.cma_settings import cma_arguments
        return CmaLearner(policy, **cma_arguments({
            "popsize": v["popsize"] or None, "episodes_per_candidate": v["episodes_per_candidate"],
            "episodes_per_iteration": v["episodes_per_iteration"], "horizon": v["cma_horizon"] or None,
            "delta": v["delta"], "sigma0": settings.initial_sigma(th).tolist(), "theta0": th.tolist(),
            "run_seed": v["run_seed"], "gamma": v["gamma"]}, policy, None), bounds=settings.bounds(th.size, th))
    schedule: Schedule
    if v["algorithm"] == "power":
        schedule = FixedSchedule(v["horizon"])
    else:
        schedule = GeometricSchedule(v["gamma"], v["delta"], max_horizon=v["max_horizon"] or None)
    rt = None if v["reward_transform"] == "none" else {
        "name": v["reward_transform"], "shift": v["reward_shift"], "scale": v["reward_scale"]}
    return Learner(policy, schedule, th, settings.initial_sigma(th), v["episodes_per_iteration"],
                   run_seed=v["run_seed"], gamma=v["gamma"], reuse_iterations=v["reuse_iterations"],
                   per_decision=v["per_decision"], best_n=v["best_n"], reward_transform=rt,
                   exploration=v["exploration"], sigma_adaptation=v["sigma_adaptation"],
                   sigma_bounds=tuple(v["sigma_bounds"]), sigma_pool=v["sigma_pool"],
                   importance=v["importance"], absorbing_terminal=v["absorbing_terminal"],
                   metric=v["metric"], shared_horizon=v["shared_horizon"], bounds=settings.bounds(th.size, th),
                   weighting=v["weighting"], elite_fraction=v["elite_fraction"], weight_ess=v["weight_ess"],
                   trust_region=v["trust_region"], trust_ess=v["trust_ess"], trust_kl=v["trust_kl"])


def open_learner(params: Mapping[str, Any], task: Any, policy, checkpoint: str = "", run_id: str = ""):
    """The learner of a run: restored from ``checkpoint`` when that file exists (its kind must
    match ``params['algorithm']``, its run id ``run_id`` if given), else built from ``params``
    (the learner's parameter values) with the task's defaults; its run id is the checkpoint's,
    else ``run_id``, else a new random one. ValueError naming the problem."""
    from mcem_ros.core.runscope import check_run_id, new_run_id

    check_run_id(run_id, "parameter run_id")
    core = _open(params, task, policy, checkpoint, run_id)
    core.run_id = core.run_id or run_id or new_run_id()
    return core


def _open(params: Mapping[str, Any], task: Any, policy, checkpoint: str, run_id: str):
    import os
    from mcem_ros.learning.checkpoint import checkpoint_kind
    from mcem_ros.learning.cmaes import load_learner_checkpoint

    algorithm = params.get("algorithm", "mcem")
    if checkpoint and os.path.exists(checkpoint):
        kind = checkpoint_kind(checkpoint)
        if (kind == "cma-es") != (algorithm == "cma"):
            raise ValueError(f"checkpoint {checkpoint} is of a {kind} run, parameter 'algorithm' "
                             f"is '{algorithm}'")
        core = load_learner_checkpoint(checkpoint, policy=policy)
        if run_id and core.run_id and run_id != core.run_id:
            raise ValueError(f"parameter 'run_id' = '{run_id}' differs from the run "
                             f"'{core.run_id}' of checkpoint {checkpoint}")
        return core
    return build_learner(learner_settings(params, task), policy, theta0=list(task.theta0))


def task_defaults(task: Any) -> Dict[str, Any]:
    """The settings whose defaults depend on the task (mcem_ros.learning.tasks.Task); a task
    that starts from theta0 = 0 (gym) explores with its own sigma, since sigma_relative has no
    scale there."""
    d: Dict[str, Any] = {"gamma": float(task.gamma), "theta0": [float(v) for v in task.theta0],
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
            vals[k] = _check(_BY_NAME[k], params[k], where)
    _check_box(vals, where)
    return LearnerSettings(vals)


#: the settings of the box every theta of a run lies in (the learner's and each controller's)
BOUND_KEYS = ("theta_bounds", "max_theta_step")


def shared_box(learner: Mapping[str, Any], controller: Mapping[str, Any]) -> Dict[str, Any]:
    """The run's ``theta_bounds`` / ``max_theta_step`` as a config gives them: the controller's or
    the learner's section (one run, one box: ValueError when both set one and they differ)."""
    from mcem_ros.core.config import coerce
    given: Dict[str, Any] = {}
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


__all__ = ["Field", "FIELDS", "PAPER", "field_table", "LearnerSettings", "box_settings", "build_learner",
           "BOUND_KEYS", "shared_box",
           "learner_settings", "open_learner", "task_defaults"]
