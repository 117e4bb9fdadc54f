"""Fig. 4: Robba, MCEM with importance sampling (eq 16), gamma = 0.99, delta = 0.992, 20 episodes
per iteration; each theta_k is evaluated deterministically (eps = 0), 5 runs x 200 steps.

Methods: MCEM without reuse, MCEM reusing the episodes of ``reuse_iterations`` past iterations,
CMA-ES. ``start_scale`` multiplies the hand-tuned start gain (1 = the paper's manual tuning;
< 1 gives a start that falls after the kick, for the "reaches balance" comparison).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.experiments.baselines import cma_method
from mcem_ros.experiments.common import Experiment
from mcem_ros.experiments.results import Method, RunResult
from mcem_ros.experiments.tables import stats
from mcem_ros.learning.rollout import deterministic_episodes
from mcem_ros.learning.tasks import get_task


def start_theta(scale: float) -> np.ndarray:
    """The task's hand-tuned start gain times ``scale``."""
    return np.asarray(get_task("robba").theta0, dtype=float) * float(scale)


def evaluate_falls(exp: Experiment, theta: np.ndarray, rng: np.random.Generator) -> tuple[float, int, int]:
    """(mean discounted value, falls, runs) of theta over config 'eval_runs' deterministic runs
    of 'eval_horizon' steps."""
    c = exp.config
    runs = int(c["eval_runs"])
    s = deterministic_episodes(exp.model, exp.policy, np.repeat(theta[None, :], runs, axis=0),
                               int(c["eval_horizon"]), c["gamma"], rng, {"r": exp.model.reward})
    return float(np.mean(s["r_disc"])), int(np.sum(s["terminal"])), runs


class RobbaExperiment(Experiment):
    name = "robba"
    task = "robba"
    default_seeds = 8
    default_iterations = 30
    primary_metric = "value"
    summary_metrics = ("falls",)

    def defaults(self) -> dict[str, Any]:
        return {"gamma": 0.99, "delta": 0.992, "sigma": float(get_task("robba").sigma),
                "episodes_per_iteration": 20, "reuse_iterations": 3, "per_decision": False,
                "max_horizon": None, "eval_runs": 5, "eval_horizon": 200, "start_scale": 1.0,
                "cma_popsize": 4, "cma_horizon": 125}  # cma_horizon = 1/(1-delta)

    def methods(self) -> list[Method]:
        c = self.config
        sched = self.mcem_schedule()
        R = int(c["reuse_iterations"])
        return [Method("mcem", "MCEM, no reuse", "em", sched),
                Method("mcem_is", f"MCEM + importance sampling ({R} past its)", "em", sched,
                       reuse_iterations=R, per_decision=bool(c["per_decision"])),
                *self.settings_methods(),
                cma_method()]

    def theta0(self, seed: int) -> np.ndarray:
        return start_theta(self.config["start_scale"])

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> dict[str, float]:
        value, falls, _ = evaluate_falls(self, theta, np.random.default_rng([int(seed), 32, int(iteration)]))
        return {"value": value, "falls": falls, "balanced": int(falls == 0)}

    def plots(self):
        return [("value", "robba.png", "Robba: deterministic value of theta_k (5 x 200 steps)",
                 "discounted value (γ = 0.99)"),
                ("falls", "robba_falls.png", "Robba: falls in the 5 evaluation runs", "falls of 5")]

    @staticmethod
    def iterations_to_balance(run: RunResult) -> int | None:
        """First k whose theta_k has no fall in the evaluation runs (None: never)."""
        for row in run.rows:
            if row.get("balanced") == 1:
                return int(row["iteration"])
        return None

    def claims(self, results: Sequence[RunResult]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key in dict.fromkeys(r.method for r in results):
            runs = [r for r in results if r.method == key]
            its = [self.iterations_to_balance(r) for r in runs]
            K = len(runs[0].rows)  # never = censored at K (one past the last theta)
            out[key] = {"iterations_to_balance": its, "reached": int(sum(i is not None for i in its)),
                        "censored_mean": stats([K if i is None else i for i in its])}
        return {"balance": out}
