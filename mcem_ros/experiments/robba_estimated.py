"""Robba with the Kalman-fused state in the loop (sensor model + TiltEstimator, batched in
:mod:`mcem_ros.estimated`): learning episodes and evaluations see the estimate, not the true
state; a fall is the true tilt passing the fall angle. From the hand-tuned start, each theta_k
is evaluated by ``eval_runs`` deterministic runs of ``eval_horizon`` steps (20 s)."""
from __future__ import annotations

from typing import Any, Dict, List, Tuple

import numpy as np

from .baselines import cma_method
from .common import Experiment, Method, deterministic_episodes, new_defaults_method


class RobbaEstimatedExperiment(Experiment):
    name = "robba_estimated"
    task = "robba"
    default_seeds = 4
    default_iterations = 20
    summary_metrics = ("falls",)

    def defaults(self) -> Dict[str, Any]:
        from ..tasks import get_task
        return {"gamma": 0.99, "delta": 0.992, "sigma": float(get_task("robba").sigma),
                "episodes_per_iteration": 20, "max_horizon": None, "eval_runs": 5,
                "eval_horizon": 1000, "eval_every": 5, "start_scale": 1.0,
                "cma_popsize": 4, "cma_horizon": 125}

    def make_model(self):
        from ..estimated import EstimatedRobba
        from ..tasks import get_task
        return EstimatedRobba(get_task("robba").make_model())

    def methods(self) -> List[Method]:
        c = self.config
        sched = {"type": "mcem", "gamma": c["gamma"], "delta": c["delta"], "max_horizon": c["max_horizon"]}
        return [Method("mcem", "MCEM (paper)", "em", sched), new_defaults_method(), cma_method()]

    def theta0(self, seed: int) -> np.ndarray:
        from ..tasks import get_task
        return np.asarray(get_task("robba").theta0, dtype=float) * float(self.config["start_scale"])

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> Dict[str, float]:
        c = self.config
        if iteration % int(c["eval_every"]):
            return {}
        runs = int(c["eval_runs"])
        rng = np.random.default_rng([int(seed), 33, int(iteration)])
        s = deterministic_episodes(self.model, self.policy, np.repeat(theta[None, :], runs, axis=0),
                                   int(c["eval_horizon"]), c["gamma"], rng, {"r": self.model.reward})
        falls = int(np.sum(s["terminal"]))
        return {"value": float(np.mean(s["r_disc"])), "falls": falls, "balanced_runs": runs - falls}

    def cma_setup(self) -> Tuple[int, int, int]:
        c = self.config
        pop = int(c["cma_popsize"])
        return pop, int(c["episodes_per_iteration"]) // pop, int(c["cma_horizon"])

    def plots(self):
        return [("value", "robba_estimated.png", "Robba, estimate in the loop: value of theta_k (5 x 20 s)",
                 "discounted value (γ = 0.99)"),
                ("falls", "robba_estimated_falls.png", "Robba, estimate in the loop: falls of 5 (20 s)", "falls of 5")]
