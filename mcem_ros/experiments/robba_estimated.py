"""Robba with the Kalman-fused state in the loop (sensor model + TiltEstimator, batched in
:mod:`mcem_ros.models.robba_estimated`): learning episodes and evaluations see the estimate, not the true
state; a fall is the true tilt passing the fall angle. From the hand-tuned start, each theta_k
is evaluated by ``eval_runs`` deterministic runs of ``eval_horizon`` steps (20 s)."""
from __future__ import annotations

from typing import Any

import numpy as np

from mcem_ros.experiments.baselines import cma_method
from mcem_ros.experiments.common import Experiment
from mcem_ros.experiments.results import Method
from mcem_ros.experiments.robba import evaluate_falls, start_theta
from mcem_ros.learning.tasks import get_task
from mcem_ros.models.robba_estimated import EstimatedRobba


class RobbaEstimatedExperiment(Experiment):
    name = "robba_estimated"
    task = "robba"
    default_seeds = 4
    default_iterations = 20
    summary_metrics = ("falls",)

    def defaults(self) -> dict[str, Any]:
        return {"gamma": 0.99, "delta": 0.992, "sigma": float(get_task("robba").sigma),
                "episodes_per_iteration": 20, "max_horizon": None, "eval_runs": 5,
                "eval_horizon": 1000, "eval_every": 5, "start_scale": 1.0,
                "cma_popsize": 4, "cma_horizon": 125,
                # the new defaults' objective with the estimate in the loop (docs/results.md):
                # gamma 0.995, delta 0.998 (T ~ 500 steps) instead of 0.99 / 0.992 (~125), so
                # that the learning episodes see the gyro bias drift that a 20-s run meets
                "learner": {"gamma": 0.995, "delta": 0.998}}

    def make_model(self):
        return EstimatedRobba(get_task("robba").make_model())

    def methods(self) -> list[Method]:
        return [Method("mcem", "MCEM (paper)", "em", self.mcem_schedule()), *self.settings_methods(),
                cma_method()]

    def theta0(self, seed: int) -> np.ndarray:
        return start_theta(self.config["start_scale"])

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> dict[str, float]:
        if iteration % int(self.config["eval_every"]):
            return {}
        value, falls, runs = evaluate_falls(self, theta, np.random.default_rng([int(seed), 33, int(iteration)]))
        return {"value": value, "falls": falls, "balanced_runs": runs - falls}

    def plots(self):
        return [("value", "robba_estimated.png", "Robba, estimate in the loop: value of theta_k (5 x 20 s)",
                 "discounted value (γ = 0.99)"),
                ("falls", "robba_estimated_falls.png", "Robba, estimate in the loop: falls of 5 (20 s)", "falls of 5")]
