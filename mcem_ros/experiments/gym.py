"""A gymnasium env (`--set env=InvertedPendulum-v5`, default): MCEM with the paper's settings
and with the new defaults against CMA-ES, at equal episodes, from theta0 = 0.

The controller is linear in every observation plus a constant per action (task `gym`). Each
theta_k is evaluated deterministically (eps = 0) on ``eval_runs`` episodes of ``eval_horizon``
steps with the same env seeds as `mcem run`'s value column (:func:`evaluate`, seed 12345): the
undiscounted return (InvertedPendulum: the steps survived). A method reaches the threshold at
the first theta_k whose every evaluation run returns at least ``threshold``. CMA-ES scores each
candidate by its undiscounted return over ``cma_horizon`` steps.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.experiments.baselines import ars_method, cma_method
from mcem_ros.experiments.common import Experiment
from mcem_ros.experiments.results import Method, RunResult
from mcem_ros.experiments.tables import stats
from mcem_ros.learning.rollout import deterministic_episodes
from mcem_ros.learning.settings import PAPER
from mcem_ros.learning.tasks import GYM_GAMMA, GYM_SIGMA, TASK_PARAMETERS, get_task, make_policy

#: the env seeds of every evaluation, as `mcem run` draws them (its Evaluator's seed)
EVAL_SEED = 12345


class GymExperiment(Experiment):
    name = "gym"
    task = "gym"
    default_seeds = 5
    default_iterations = 30
    summary_metrics = ("min_return",)

    def defaults(self) -> dict[str, Any]:
        env = {f.name: f.default for f in TASK_PARAMETERS["gym"]}
        return {**env, "max_steps": None, "gamma": GYM_GAMMA, "delta": 0.999, "sigma": GYM_SIGMA,
                "episodes_per_iteration": 10, "max_horizon": 1000, "eval_runs": 5,
                "eval_horizon": 1000, "threshold": 1000.0, "cma_popsize": 10, "cma_horizon": 1000,
                # ARS (V2-t): N directions (2N episodes per ARS iteration), the top b, step alpha,
                # noise nu on the normalized state
                "ars_directions": 5, "ars_top": 5, "ars_step": 0.02, "ars_noise": 0.03,
                "ars_version": "v2",
                "reward_transform": "none", "reward_shift": 0.0, "reward_scale": 1.0,
                "exploration": "episode", "sigma_adaptation": "power", "reuse_iterations": 2,
                "shared_horizon": True,
                "sigma_bounds": [0.1, 3.0], "sigma_pool": 0, "best_n": 0,
                # the new defaults' exploration, reuse, sigma floor and horizon on these envs
                # (docs/results.md, tuning seeds 20-59 of InvertedPendulum-v5): eps held in
                # mirrored pairs, the last iteration reused, sigma >= 0.5 sigma0, and delta so
                # close to 1 that the shared T is the episode length (its returns compare over
                # the whole episode, as CMA-ES's fitness)
                "learner": {"exploration": "mirrored", "reuse_iterations": 1, "delta": 0.99999,
                            "sigma_bounds": [0.5, 3.0]}}

    def __init__(self, **overrides: Any) -> None:
        super().__init__(**overrides)
        self.gym_task()  # a bad env is refused here, in one line
        self.ars_setup()  # ... and bad ARS settings (ars_top > ars_directions)

    def gym_task(self):
        return get_task("gym", env=self.config["env"], env_kwargs=self.config["env_kwargs"])

    def make_model(self):
        return self.gym_task().make_model(max_steps=self.config["max_steps"])

    def make_policy(self):
        return make_policy(self.gym_task().blocks, self.model.obs_dim)

    def _learning(self) -> dict[str, Any]:
        """Settings every EM method shares: sigma from the zero start and the reward transform."""
        c = self.config
        return {"sigma": [float(c["sigma"])], "reward_transform": c["reward_transform"],
                "reward_shift": float(c["reward_shift"]), "reward_scale": float(c["reward_scale"])}

    def methods(self) -> list[Method]:
        c = self.config
        return [Method("mcem", f"MCEM (paper: eps per step, sigma {c['sigma']:g} fixed)", "em",
                       settings={**PAPER, **self._learning()}),
                *self.settings_methods(), cma_method(), ars_method()]

    def task_settings(self) -> dict[str, Any]:
        """The new defaults' settings of these envs (the experiment's exploration settings)."""
        c = self.config
        return {**self._learning(), "shared_horizon": bool(c["shared_horizon"]),
                "exploration": c["exploration"], "sigma_adaptation": c["sigma_adaptation"],
                "reuse_iterations": int(c["reuse_iterations"]), "sigma_bounds": list(c["sigma_bounds"]),
                "sigma_pool": int(c["sigma_pool"]), "best_n": int(c["best_n"])}

    def theta0(self, seed: int) -> np.ndarray:
        """theta0 = 0 (the task's), for every seed."""
        return np.asarray(self.gym_task().theta0, dtype=float)

    def cma_fitness(self, sums: dict[str, np.ndarray]) -> np.ndarray:
        """A candidate's undiscounted return over cma_horizon steps."""
        return sums["r_sum"]

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> dict[str, float]:
        c = self.config
        runs = int(c["eval_runs"])
        s = deterministic_episodes(self.model, self.policy, np.repeat(theta[None, :], runs, axis=0),
                                   int(c["eval_horizon"]), 1.0, np.random.default_rng(EVAL_SEED),
                                   {"r": None})
        returns = s["r_sum"]
        return {"value": float(np.mean(returns)), "min_return": float(np.min(returns)),
                "reached": int(np.all(returns >= float(c["threshold"])))}

    def episodes_to_threshold(self, run: RunResult) -> int | None:
        """Episodes spent before the first theta_k that reaches the threshold (None: never)."""
        for row in run.rows:
            if row.get("reached") == 1:
                return int(row["episodes"])
        return None

    def claims(self, results: Sequence[RunResult]) -> dict[str, Any]:
        out: dict[str, Any] = {"threshold": float(self.config["threshold"]),
                               "eval_runs": int(self.config["eval_runs"])}
        for key in dict.fromkeys(r.method for r in results):
            runs = [r for r in results if r.method == key]
            eps = [self.episodes_to_threshold(r) for r in runs]
            out[key] = {"episodes_to_threshold": eps, "reached": int(sum(e is not None for e in eps)),
                        "final_value": stats([r.rows[-1]["value"] for r in runs])}
        return {"threshold": out}

    def plots(self):
        c = self.config
        return [("value", "gym.png", f"{c['env']}: return of theta_k, {c['eval_runs']} x "
                 f"{c['eval_horizon']} steps", "return (eps = 0)")]
