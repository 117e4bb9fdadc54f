"""Fig. 1: MCEM (delta = 0.99) vs PoWER (H = 80, and other H) on the 2-D MDP (section 5).

Random theta0 in the non-trivial region (theta1 in [0, 60], theta2 in [-8, 0]); 50 episodes per
iteration; the value of each theta_k is the mean discounted return (gamma = 0.95) of
``eval_runs`` deterministic runs of ``eval_horizon`` steps (common random numbers across methods).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from mcem_ros.experiments.baselines import cma_method, power_best_n
from mcem_ros.experiments.common import Experiment
from mcem_ros.experiments.results import Method
from mcem_ros.learning.rollout import evaluate
from mcem_ros.models.mdp2d import MDP2D


class MDP2DExperiment(Experiment):
    name = "mdp2d"
    task = "mdp2d"
    default_seeds = 10
    default_iterations = 50

    def defaults(self) -> dict[str, Any]:
        return {"gamma": 0.95, "delta": 0.99, "sigma": 0.5, "episodes_per_iteration": 50,
                "eval_runs": 500, "eval_horizon": 300, "power_horizons": [20, 40, 80, 160],
                "best_n": 10, "best_n_horizon": 80, "cma_popsize": 10, "cma_horizon": 100,
                "max_horizon": None, "goal_terminates": False,
                "theta1_range": [0.0, 60.0], "theta2_range": [-8.0, 0.0]}

    def make_model(self):
        return MDP2D(goal_terminates=bool(self.config["goal_terminates"]))

    def methods(self) -> list[Method]:
        c = self.config
        out = [Method("mcem", f"MCEM δ={c['delta']}", "em", self.mcem_schedule())]
        out += self.settings_methods()
        out += [Method(f"power_h{H}", f"PoWER H={H}", "em", {"type": "power", "H": int(H)})
                for H in c["power_horizons"]]
        out.append(power_best_n(int(c["best_n_horizon"]), int(c["best_n"])))
        out.append(cma_method())
        return out

    def theta0(self, seed: int) -> np.ndarray:
        """Uniform in the non-trivial region; the same for every method of a seed."""
        rng = np.random.default_rng([int(seed), 2010])
        lo1, hi1 = self.config["theta1_range"]
        lo2, hi2 = self.config["theta2_range"]
        return np.array([rng.uniform(lo1, hi1), rng.uniform(lo2, hi2)])

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> dict[str, float]:
        c = self.config
        ev = evaluate(self.model, self.policy, theta, int(c["eval_runs"]), int(c["eval_horizon"]),
                      c["gamma"], seed=int(seed) * 100003 + int(iteration))
        return {"value": ev.mean_discounted_return}

    def plots(self):
        return [("value", "mdp2d.png", "2-D MDP: value of theta_k (500 runs)",
                 "discounted value (γ = 0.95)"),
                ("value", "mdp2d_gain.png", "2-D MDP: value gain over theta0 (paired)",
                 "value(theta_k) - value(theta0)", {"gain": True, "band": "se"}),
                ("value", "mdp2d_gain_em.png", "2-D MDP: value gain, EM methods only",
                 "value(theta_k) - value(theta0)",
                 {"gain": True, "band": "se",
                  "methods": [m.key for m in self.methods() if m.kind == "em"]})]
