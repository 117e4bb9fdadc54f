"""The tasks this package ships: model, controller features and learning defaults (no ROS)."""
from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mcem_ros.core.params import Field, Table

#: a feature block: (observation indices, whether a constant 1 feature is appended)
BlockSpec = tuple[tuple[int, ...], bool]


@dataclass(frozen=True)
class Task:
    """Everything task-specific that the nodes and tools need."""

    name: str
    sim: str  #: executable of the sim node ('' = none: an external driver)
    make_model: Callable[..., Any]  #: keyword arguments -> BatchModel
    blocks: tuple[BlockSpec, ...]  #: one per output
    theta0: tuple[float, ...]
    sigma: float
    gamma: float
    model_kwargs: dict[str, Any] = field(default_factory=dict)
    #: LearnerSettings.sigma_relative for this task, chosen by measurement (docs/results.md):
    #: 0.5 unless the start is an already tuned controller that larger steps make worse
    sigma_relative: float = 0.5

    @property
    def has_model(self) -> bool:
        """False for a robot of your own (custom): no batch model, no simulator, no reward node."""
        return self.make_model is not _no_model


def _no_model(**kw):
    raise ValueError("task 'custom' has no batch model: it learns from its driver only")


def _mdp2d(**kw):
    from mcem_ros.models.mdp2d import MDP2D  # numba: the model compiles only when its task is built
    return MDP2D(**kw)


def _helicopter(**kw):
    from mcem_ros.models.helicopter import Helicopter  # numba: the model compiles only when its task is built
    return Helicopter(**kw)


def _robba(**kw):
    from mcem_ros.models.robba import Robba, RobbaParams  # numba: the model compiles only when its task is built
    path = kw.pop("params_file", None)
    if path is None:
        path = default_params_file()
    return Robba(RobbaParams.from_yaml(path) if path else RobbaParams(), **kw)


def default_params_file() -> str:
    """config/robba_model.yaml of the installed package, else of this source tree ('' if none)."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory  # optional: the installed share/
        candidates.append(Path(get_package_share_directory("mcem_ros")) / "config" / "robba_model.yaml")
    except Exception:  # not installed through ament (e.g. a plain pip install)
        pass
    candidates.append(Path(__file__).resolve().parents[2] / "config" / "robba_model.yaml")
    for c in candidates:
        if c.is_file():
            return str(c)
    return ""


def _helicopter_blocks() -> tuple[BlockSpec, ...]:
    from mcem_ros.models import helicopter  # numba: the model compiles only when its task is built
    return tuple((tuple(int(i) for i in idx), bool(c)) for idx, c in helicopter.HELI_BLOCKS)


def _helicopter_theta0() -> tuple[float, ...]:
    from mcem_ros.models import helicopter  # numba: the model compiles only when its task is built
    return tuple(float(v) for v in helicopter.competition_theta())


#: the gym task's learning defaults, chosen by measurement on InvertedPendulum-v5
#: (docs/results.md): exploration from a zero start (theta0 = 0 gives sigma_relative no scale)
#: and a discount that still tells 500 from 1000 steps survived (gamma^t at t = 1000: 0.14)
GYM_SIGMA, GYM_GAMMA = 2.0, 0.998

#: per task, the model parameters that decide its spaces, and so its features and theta0:
#: (name, default, description); every node of the task declares them (a `/**` section of a
#: parameter file gives them to all)
TASK_PARAMETERS: dict[str, Table] = {
    "gym": (Field("env", "str", "InvertedPendulum-v5", "gymnasium env id (Box observation and action "
                  "spaces)"),
            Field("env_kwargs", "str", "", "keyword arguments of gymnasium.make, a YAML mapping or its "
                  "text, e.g. {reset_noise_scale: 0.05} (a config, `--set gym_sim.env_kwargs={...}`, "
                  "`-p env_kwargs:={...}`; '' = none)")),
}


@functools.lru_cache(maxsize=16)
def _gym_task(env: str, env_kwargs: str) -> Task:
    """Task `gym` for one env: every observation and a constant per action, theta0 = 0."""
    from mcem_ros.models.gym import GymModel  # gymnasium/mujoco: only for gym tasks
    probe = GymModel(env, env_kwargs)
    blocks = tuple((tuple(range(probe.obs_dim)), True) for _ in range(probe.action_dim))
    theta0 = (0.0,) * ((probe.obs_dim + 1) * probe.action_dim)
    bound = {"env": env, "env_kwargs": env_kwargs}

    def make(**kw: Any) -> Any:
        return GymModel(**{**bound, **kw})
    return Task("gym", "gym_sim", make, blocks, theta0, GYM_SIGMA, GYM_GAMMA, model_kwargs=bound)


def get_task(name: str, **params: Any) -> Task:
    """The task called ``name`` (mdp2d, helicopter, robba, gym) with its model parameters
    (:data:`TASK_PARAMETERS`; for gym the env, default InvertedPendulum-v5)."""
    allowed = [f.name for f in TASK_PARAMETERS.get(name, ())]
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"task {name!r}: unknown model parameter {unknown[0]!r}"
                         f" (allowed: {', '.join(allowed) or 'none'})")
    if name == "gym":
        defaults = {f.name: f.default for f in TASK_PARAMETERS["gym"]}
        kw = {**defaults, **params}
        return _gym_task(str(kw["env"]), str(kw["env_kwargs"] or ""))
    if name == "mdp2d":
        return Task("mdp2d", "mdp2d_sim", _mdp2d, (((0, 1), False),), (5.0, -1.0), 0.5, 0.95)
    if name == "helicopter":
        return Task("helicopter", "helicopter_sim", _helicopter, _helicopter_blocks(),
                    _helicopter_theta0(), 0.01, 0.95, sigma_relative=0.01)
    if name == "robba":
        from mcem_ros.models import robba  # numba: the model compiles only when its task is built
        return Task("robba", "robba_sim", _robba, (((0, 1, 2, 3), False),),
                    tuple(float(v) for v in robba.HAND_TUNED_THETA), 0.1, 0.99)
    if name == CUSTOM:  # your own robot: no model, no simulator; the config says everything
        return Task(CUSTOM, "", _no_model, (), (), 0.0, 0.95)
    raise ValueError(f"task {name!r}: allowed {', '.join(repr(t) for t in TASKS)}")


#: the task of a robot of your own (mcem_ros.learning.robot validates its config)
CUSTOM = "custom"
TASKS = ("mdp2d", "helicopter", "robba", "gym", CUSTOM)
#: the `task` parameter of the nodes that build the task (its description is the node's)
TASK_FIELD = Field("task", "str", "mdp2d", "task whose defaults apply", choices=TASKS)


def task_of(name: str, params: dict[str, Any]) -> Task:
    """The task ``name`` with the model parameters found in ``params`` (a node's or a config
    section's parameters; others are ignored)."""
    return get_task(name, **{f.name: params[f.name] for f in TASK_PARAMETERS.get(name, ()) if f.name in params})


def parse_blocks(specs: Sequence[str]) -> tuple[BlockSpec, ...]:
    """Feature blocks from strings like "0 1" or "4 1 9 const" (one string per output)."""
    blocks: list[BlockSpec] = []
    for j, spec in enumerate(specs):
        words = spec.replace(",", " ").split()
        const = "const" in words
        try:
            # digits only: int() would also take '0_1' (as 1), '+1' or '٣'
            idx = tuple(int(w) if w.isascii() and w.isdigit() else int("x") for w in words if w != "const")
        except ValueError:
            raise ValueError(f"features[{j}] = {spec!r}: expected observation indices and "
                             f"optionally 'const', e.g. '0 1 const'") from None
        if not idx and not const:
            raise ValueError(f"features[{j}] is empty")
        if any(i < 0 for i in idx):
            raise ValueError(f"features[{j}] = {spec!r}: indices must be >= 0")
        blocks.append((idx, const))
    if not blocks:
        raise ValueError("features: at least one output block is required")
    return tuple(blocks)


def format_blocks(blocks: Sequence[BlockSpec]) -> list[str]:
    """Inverse of :func:`parse_blocks`."""
    return [" ".join([str(i) for i in idx] + (["const"] if c else [])) for idx, c in blocks]


def make_policy(blocks: Sequence[BlockSpec], obs_dim: int):
    """The linear-Gaussian controller for these feature blocks."""
    from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy  # numba: only when a policy is made
    for j, (idx, _) in enumerate(blocks):
        if idx and max(idx) >= obs_dim:
            raise ValueError(f"features[{j}] uses observation index {max(idx)}, the state has {obs_dim}")
    return LinearGaussianPolicy([FeatureBlock(tuple(idx), c) for idx, c in blocks], obs_dim)


def as_vector(name: str, values, n: int) -> np.ndarray:
    """A length-n finite float vector from a scalar or list parameter, or a ValueError naming it."""
    v = np.atleast_1d(np.asarray(values, dtype=float))
    if v.size == 1:
        v = np.full(n, float(v[0]))
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected {n} finite values (or one), got {values!r}")
    return v


#: the policy's parameters of the controller and the learner (the defaults from the context's
#: task and its model, None for a task without one)
POLICY_PARAMETERS: Table = (
    Field("obs_dim", "int", lambda c: int(c["model"].obs_dim) if c["model"] else 0, "length of state.x",
          1, 10000, doc_default="the task's"),
    Field("features", "str_list", lambda c: format_blocks(c["task"].blocks), "one string per output: "
          "observation indices, 'const' appends a constant feature", doc_default="the task's"),
)
