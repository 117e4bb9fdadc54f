"""The base of every experiment: its settings and hooks, the learner of a method, batched
deterministic evaluation, and one run of an EM method (method x seed) with timing. The sweep
over seeds is in :mod:`.sweep` (which also runs the CMA-ES baseline of :mod:`.baselines`), the
tables and files in :mod:`.tables`, the result types in :mod:`.results`."""
from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.core.episode import discount_weights
from mcem_ros.experiments.results import Method, RunResult, Timing, new_defaults_method, previous_defaults_method
from mcem_ros.learning.ars import ArsSettings
from mcem_ros.learning.learner import Learner
from mcem_ros.learning.opening import new_learner
from mcem_ros.learning.rollout import RewardFns, collect_iteration, deterministic_episodes  # noqa: F401 (re-export)
from mcem_ros.learning.schedules import schedule_from_spec
from mcem_ros.learning.settings import LearnerSettings
from mcem_ros.learning.tasks import get_task, make_policy


def episode_sums(episodes: Sequence[Any], gamma: float, reward_fns: RewardFns) -> dict[str, np.ndarray]:
    """The same per-episode sums as :func:`deterministic_episodes` for recorded Episodes (a
    reward function None: the episode's own rewards)."""
    out: dict[str, list[float]] = {f"{k}_{a}": [] for k in reward_fns for a in ("sum", "disc")}
    for e in episodes:
        disc = discount_weights(e.length, gamma)
        for k, fn in reward_fns.items():
            r = e.r if fn is None else fn(e.x)
            out[f"{k}_sum"].append(float(np.sum(r)))
            out[f"{k}_disc"].append(float(np.sum(disc * r)))
    res = {k: np.asarray(v) for k, v in out.items()}
    res["length"] = np.array([e.length for e in episodes], dtype=int)
    res["terminal"] = np.array([bool(e.terminal) for e in episodes])
    return res


class Experiment:
    """A task's sweep: subclasses set the fields and override the hooks."""

    name = "experiment"
    task = ""
    default_seeds = 4
    default_iterations = 10

    def __init__(self, **overrides: Any) -> None:
        #: 'learner': LearnerSettings overrides of the "new defaults" method only (an experiment's
        #: defaults may set it; --set learner={...} for tuning)
        self.config: dict[str, Any] = {"learner": {}, **self.defaults()}
        for k, v in overrides.items():
            if k not in self.config:
                raise ValueError(f"{self.name}: unknown setting {k!r}; allowed: {sorted(self.config)}")
            self.config[k] = v
        self._model = self._policy = None

    # -- hooks ---------------------------------------------------------------------------------
    def defaults(self) -> dict[str, Any]:
        raise NotImplementedError

    def make_model(self):
        return get_task(self.task).make_model()

    def make_policy(self):
        t = get_task(self.task)
        return make_policy(t.blocks, self.model.obs_dim)

    def methods(self) -> list[Method]:
        raise NotImplementedError

    def task_settings(self) -> dict[str, Any]:
        """LearnerSettings of the new defaults that belong to this task (e.g. its sigma rule)."""
        return {}

    def settings_methods(self) -> list[Method]:
        """MCEM built from LearnerSettings: the new defaults (the task's settings, then the
        experiment's ``learner`` overrides) and the previous defaults."""
        task = self.task_settings()
        return [new_defaults_method({**task, **dict(self.config["learner"] or {})}),
                previous_defaults_method(task)]

    def theta0(self, seed: int) -> np.ndarray:
        raise NotImplementedError

    def learning_rewards(self) -> RewardFns:
        """Reward functions summarised over the learning episodes of each iteration (None: the
        model's reward of each state)."""
        return {"r": None}

    def learning_metrics(self, sums: dict[str, np.ndarray]) -> dict[str, float]:
        """Per-iteration metrics of the learning episodes (prefixed 'learn_')."""
        return {"learn_return": float(np.mean(sums["r_sum"])),
                "learn_disc_return": float(np.mean(sums["r_disc"])),
                "learn_reward_per_step": float(np.mean(sums["r_sum"] / sums["length"])),
                "learn_steps": int(np.sum(sums["length"])),
                "learn_terminal": int(np.sum(sums["terminal"]))}

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> dict[str, float]:
        """Value metrics of theta_k; empty dict = not evaluated at this iteration."""
        raise NotImplementedError

    def cma_setup(self) -> tuple[int, int, int]:
        """(popsize, episodes per candidate, candidate episode horizon) for CMA-ES: 'cma_popsize'
        candidates sharing the 'episodes_per_iteration' of the EM methods, 'cma_horizon' steps."""
        c = self.config
        pop = int(c["cma_popsize"])
        return pop, int(c["episodes_per_iteration"]) // pop, int(c["cma_horizon"])

    def ars_setup(self) -> tuple[Any, int]:
        """(ArsSettings, episode horizon) for ARS: the rows 'ars_directions' (N), 'ars_top' (b),
        'ars_step' (alpha), 'ars_noise' (nu), 'ars_version' and the baselines' 'cma_horizon'."""
        c = self.config
        if "ars_directions" not in c:
            raise ValueError(f"{self.name}: this experiment has no ARS settings")
        return (ArsSettings(int(c["ars_directions"]), int(c["ars_top"]), float(c["ars_step"]),
                            float(c["ars_noise"]), str(c["ars_version"])), int(c["cma_horizon"]))

    def cma_fitness(self, sums: dict[str, np.ndarray]) -> np.ndarray:
        """Per candidate episode, what CMA-ES (and ARS) maximizes: the discounted return."""
        return sums["r_disc"]

    def mcem_schedule(self) -> dict[str, Any]:
        """The paper's MCEM schedule spec of this experiment (its gamma, delta, max_horizon)."""
        c = self.config
        return {"type": "mcem", "gamma": c["gamma"], "delta": c["delta"],
                "max_horizon": c["max_horizon"]}

    def finalize(self, results: list[RunResult]) -> dict[str, Any]:
        """Extra summary after all runs (e.g. a long evaluation of the final thetas)."""
        return {}

    #: the column of the main learning curve and of the final-value table
    primary_metric = "value"
    #: further columns summarised in summary.json
    summary_metrics: tuple[str, ...] = ()

    def plots(self) -> list[tuple[str, str, str, str]]:
        """(column, file name, title, y label) of each PNG."""
        return [(self.primary_metric, f"{self.name}.png", self.name, self.primary_metric)]

    def claims(self, results: list[RunResult]) -> dict[str, Any]:
        """Figures the paper's claims are checked against (added to summary.json)."""
        return {}

    # -- shared --------------------------------------------------------------------------------
    @property
    def model(self):
        if self._model is None:
            self._model = self.make_model()
        return self._model

    @property
    def policy(self):
        if self._policy is None:
            self._policy = self.make_policy()
        return self._policy

    def method(self, key: str) -> Method:
        for m in self.methods():
            if m.key == key:
                return m
        raise ValueError(f"{self.name}: unknown method {key!r}; allowed: {[m.key for m in self.methods()]}")

    def make_learner(self, method: Method, seed: int) -> Any:
        """The learner of ``method`` and ``seed``: a Learner, or a CmaLearner for algorithm cma."""
        c = self.config
        if method.settings is not None:
            base = {"sigma_relative": get_task(self.task).sigma_relative, "gamma": c["gamma"],
                    "delta": c.get("delta", 0.99), "run_seed": int(seed),
                    "episodes_per_iteration": c["episodes_per_iteration"],
                    "max_horizon": int(c.get("max_horizon") or 0)}
            st = LearnerSettings.from_params({**base, **method.settings}, section=None)
            return new_learner(st, self.policy, self.theta0(seed))
        assert method.schedule is not None  # Method: kind 'em' has a schedule or settings
        return Learner.paper(self.policy, schedule_from_spec(dict(method.schedule)), self.theta0(seed),
                             c["sigma"], c["episodes_per_iteration"], run_seed=seed, gamma=c["gamma"],
                             reuse_iterations=method.reuse_iterations, per_decision=method.per_decision,
                             best_n=method.best_n)

    def _row(self, method: Method, seed: int, k: int, theta: np.ndarray) -> dict[str, Any]:
        row: dict[str, Any] = {"experiment": self.name, "method": method.key, "seed": seed,
                               "iteration": k, "episodes": k * self.config["episodes_per_iteration"]}
        row.update({f"theta{i}": float(v) for i, v in enumerate(theta)})
        return row

    def run(self, method: Method, seed: int, iterations: int) -> RunResult:
        """One EM method from theta0(seed) for ``iterations`` updates, evaluating every theta_k
        (CMA-ES runs in :func:`mcem_ros.experiments.baselines.run_cma`)."""
        if method.kind != "em":
            raise ValueError(f"Experiment.run runs the EM methods; {method.key} is of kind {method.kind}")
        timing = Timing()
        learner = self.make_learner(method, seed)
        fns = self.learning_rewards()
        rows = []
        for k in range(iterations + 1):
            theta = learner.theta.copy()
            row = self._row(method, seed, k, theta)
            t0 = time.perf_counter()
            row.update(self.evaluate_theta(theta, seed, k))
            timing.evaluation += time.perf_counter() - t0
            if k < iterations:
                episodes, sim = collect_iteration(self.model, self.policy, learner)
                timing.simulation += sim
                t0 = time.perf_counter()
                res = learner.update()
                timing.update += time.perf_counter() - t0
                row.update(self.learning_metrics(episode_sums(episodes, self.config["gamma"], fns)))
                row.update({"ess": res.ess, "reused": res.reused, "updated": int(res.updated),
                            "step_fraction": learner.step_fraction,
                            "value_estimate": learner.value_estimate})
            rows.append(row)
        extra = {"theta_best": [float(v) for v in learner.theta_best],
                 "iteration_best": int(learner.iteration_best)}
        return RunResult(method.key, seed, rows, [float(v) for v in learner.theta], timing, extra)
