"""What an experiment's sweep is made of and gives back: the learner configurations (Method),
the wall time by phase (Timing) and the rows of one method x seed (RunResult)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Method:
    """One learner configuration of a sweep.

    ``kind`` 'em' = the Learner with ``schedule`` (MCEM or PoWER, eq 23), 'cma' = CMA-ES over
    theta, 'ars' = Augmented Random Search over theta.
    """

    key: str  #: file-safe id, e.g. 'mcem', 'power_h80', 'power_best10_h80', 'cma'
    label: str  #: legend text
    kind: str = "em"
    schedule: dict[str, Any] | None = None  #: schedule spec (schedule_from_spec)
    reuse_iterations: int = 0  #: eq-16 reuse of that many past iterations
    per_decision: bool = False
    best_n: int = 0  #: Kober's best-N importance sampling (0 = off)
    #: LearnerSettings overrides: the learner is built by mcem_ros.learning.settings from the package's
    #: defaults (exploration per episode, relative sigma, ...) plus the experiment's gamma,
    #: delta, episodes per iteration and these; None = the paper's learner above
    settings: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("em", "cma", "ars"):
            raise ValueError(f"Method.kind must be 'em', 'cma' or 'ars', got {self.kind!r}")
        if self.kind == "em" and self.schedule is None and self.settings is None:
            raise ValueError(f"Method {self.key}: kind 'em' needs a schedule spec")


def new_defaults_method(overrides: dict[str, Any] | None = None) -> Method:
    """MCEM with the package's LearnerSettings defaults (exploration held per episode, sigma
    relative to theta0 and adapted, parameter-space importance reuse); ``overrides`` per task."""
    return Method("mcem_new", "MCEM (new defaults)", "em", settings=dict(overrides or {}))


#: the settings that make the LearnerSettings defaults the previous ones (before the E-step's
#: return shaping, the bounded step and the deployment of theta_best)
PREVIOUS_DEFAULTS: dict[str, Any] = {"weighting": "return", "trust_region": "none"}


def previous_defaults_method(overrides: dict[str, Any] | None = None) -> Method:
    """MCEM with the previous LearnerSettings defaults (:data:`PREVIOUS_DEFAULTS`) and the
    task's ``overrides``."""
    return Method("mcem_prev", "MCEM (previous defaults)", "em",
                  settings={**dict(overrides or {}), **PREVIOUS_DEFAULTS})


@dataclass
class Timing:
    """Wall seconds spent in one run, by phase."""

    simulation: float = 0.0  #: rollouts of the learning episodes (CMA: candidate episodes)
    update: float = 0.0  #: M-step / importance weights (CMA: ask + tell)
    evaluation: float = 0.0  #: value of each theta (not part of learning)

    def add(self, other: Timing) -> None:
        self.simulation += other.simulation
        self.update += other.update
        self.evaluation += other.evaluation

    @property
    def total(self) -> float:
        return self.simulation + self.update + self.evaluation


@dataclass
class RunResult:
    """Rows (one per theta_k, k = 0..K) of one method x seed, plus its final theta and timing."""

    method: str
    seed: int
    rows: list[dict[str, Any]]
    theta_final: list[float]
    timing: Timing
    extra: dict[str, Any] = field(default_factory=dict)
