"""Fig. 2: MCEM (delta = 0.99, gamma = 0.95) vs PoWER (H = 50) on the helicopter hover task.

100 episodes per iteration from the competition controller, the same exploration sigma for
both. Per iteration: the eq-31 and the competition's native reward of the learning episodes
(the competition scored the rewards collected while learning) and their crashes; every
``eval_every`` iterations a deterministic evaluation of theta_k (``eval_runs`` x
``eval_horizon`` steps); at the end one of the start and final thetas over ``final_horizon``
(the full 6000 steps by default).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.experiments.baselines import cma_method, power_best_n
from mcem_ros.experiments.common import Experiment
from mcem_ros.experiments.results import Method, RunResult
from mcem_ros.experiments.tables import stats
from mcem_ros.learning.rollout import RewardFns, deterministic_episodes
from mcem_ros.learning.tasks import get_task
from mcem_ros.models import helicopter as heli


def native_step_reward(x: np.ndarray) -> np.ndarray:
    """The competition's per-step reward from the observation: -(|vel|^2 + |pos|^2 + |w|^2 +
    qx^2 + qy^2 + qz^2); the body-frame vectors have the NED norms (exact until clipping, which
    only happens at crash bounds)."""
    return -np.sum(np.asarray(x, dtype=float)[:, :12] ** 2, axis=1)


def crash_penalty(length: np.ndarray, terminal: np.ndarray) -> np.ndarray:
    """Native crash cost: the worst per-step cost times the remaining steps (6000 - t)."""
    t = np.asarray(length, dtype=float) - 1.0
    return np.where(np.asarray(terminal, dtype=bool), -heli.CRASH_COST * (heli.MAX_STEPS - t), 0.0)


class HelicopterExperiment(Experiment):
    name = "helicopter"
    task = "helicopter"
    default_seeds = 6
    default_iterations = 30

    def defaults(self) -> dict[str, Any]:
        return {"gamma": 0.95, "delta": 0.99, "sigma": float(get_task("helicopter").sigma),
                "episodes_per_iteration": 100, "power_horizon": 50, "best_n": 20,
                "max_horizon": heli.MAX_STEPS, "eval_every": 5, "eval_runs": 5, "eval_horizon": 300,
                "final_runs": 5, "final_horizon": heli.MAX_STEPS, "cma_popsize": 10,
                "cma_horizon": 100,  # cma_horizon = 1/(1-delta), the mean MCEM length
                # the new defaults' objective for a 6000-step hover (docs/results.md): gamma 0.99,
                # delta 0.995 instead of 0.95 / 0.99, whose ~20-step horizon from the resting
                # start hardly sees what decides a long hover; and eps fresh every step (eq 17,
                # W = phi phi^T / phi^T phi, no reuse): with sigma = 0.01 |theta0| a held eps
                # changes an episode's return less than the dynamics' noise (tuning seeds 100-101)
                "learner": {"gamma": 0.99, "delta": 0.995, "exploration": "step", "metric": "phi",
                            "reuse_iterations": 0}}

    def methods(self) -> list[Method]:
        c = self.config
        H = int(c["power_horizon"])
        return [Method("mcem", f"MCEM δ={c['delta']}", "em", self.mcem_schedule()),
                Method(f"power_h{H}", f"PoWER H={H}", "em", {"type": "power", "H": H}),
                power_best_n(H, int(c["best_n"])),
                *self.settings_methods(),
                cma_method()]

    def theta0(self, seed: int) -> np.ndarray:
        """The competition controller (eqs 27-30); seeds differ in noise only."""
        return heli.competition_theta()

    def learning_rewards(self) -> RewardFns:
        return {"r": self.model.reward, "native": native_step_reward}

    def learning_metrics(self, sums: dict[str, np.ndarray]) -> dict[str, float]:
        out = super().learning_metrics(sums)
        native = sums["native_sum"] + crash_penalty(sums["length"], sums["terminal"])
        out["learn_native_per_step"] = float(np.mean(native / sums["length"]))
        out["learn_crashes"] = out.pop("learn_terminal")
        return out

    def _det_eval(self, thetas: np.ndarray, runs: int, horizon: int, rng: np.random.Generator
                  ) -> dict[str, np.ndarray]:
        """Per theta row: eq-31 and native reward per step, crashes, over ``runs`` runs each."""
        n = thetas.shape[0]
        s = deterministic_episodes(self.model, self.policy, np.repeat(thetas, runs, axis=0), horizon,
                                   self.config["gamma"], rng, self.learning_rewards())
        native = s["native_sum"] + crash_penalty(s["length"], s["terminal"])
        per = lambda a: a.reshape(n, runs)  # noqa: E731
        return {"eq31_per_step": per(s["r_sum"] / s["length"]).mean(axis=1),
                "eq31_disc": per(s["r_disc"]).mean(axis=1),
                "native_per_step": per(native / s["length"]).mean(axis=1),
                "crashes": per(s["terminal"].astype(float)).sum(axis=1)}

    def evaluate_theta(self, theta: np.ndarray, seed: int, iteration: int) -> dict[str, float]:
        c = self.config
        if iteration % int(c["eval_every"]):
            return {}
        rng = np.random.default_rng([int(seed), 31, int(iteration)])
        ev = self._det_eval(theta[None, :], int(c["eval_runs"]), int(c["eval_horizon"]), rng)
        return {k: float(v[0]) for k, v in ev.items()}

    def finalize(self, results: Sequence[RunResult]) -> dict[str, Any]:
        """Deterministic ``final_runs`` x ``final_horizon`` evaluation of theta0, every final theta
        and every EM run's theta_best (what `mcem run` deploys; table key '<method>/theta_best')."""
        c = self.config
        best = [r for r in results if "theta_best" in r.extra]
        thetas = np.array([self.theta0(0)] + [r.theta_final for r in results]
                          + [r.extra["theta_best"] for r in best])
        ev = self._det_eval(thetas, int(c["final_runs"]), int(c["final_horizon"]),
                            np.random.default_rng([7, 31]))
        n = len(results)
        for i, r in enumerate(results, start=1):
            r.extra["final_eval"] = {k: float(v[i]) for k, v in ev.items()}
        for i, r in enumerate(best, start=n + 1):
            r.extra["best_eval"] = {k: float(v[i]) for k, v in ev.items()}
        table: dict[str, Any] = {"start": {k: float(v[0]) for k, v in ev.items()},
                                 "runs": int(c["final_runs"]), "horizon": int(c["final_horizon"])}
        for key in dict.fromkeys(r.method for r in results):
            idx = [i for i, r in enumerate(results, start=1) if r.method == key]
            table[key] = {k: stats(v[idx]) for k, v in ev.items()}
            table[key]["per_seed_eq31"] = [float(ev["eq31_per_step"][i]) for i in idx]
            bidx = [i for i, r in enumerate(best, start=n + 1) if r.method == key]
            if bidx:
                table[f"{key}/theta_best"] = {k: stats(v[bidx]) for k, v in ev.items()}
                table[f"{key}/theta_best"]["per_seed_eq31"] = [float(ev["eq31_per_step"][i]) for i in bidx]
        return {"final_evaluation": table}

    primary_metric = "learn_reward_per_step"
    summary_metrics = ("learn_native_per_step", "learn_crashes", "eq31_per_step", "native_per_step",
                       "crashes")

    def plots(self):
        return [("learn_reward_per_step", "helicopter.png",
                 "Helicopter: eq-31 reward per step of the learning episodes", "eq-31 reward / step"),
                ("learn_native_per_step", "helicopter_native.png",
                 "Helicopter: native reward per step of the learning episodes", "native reward / step")]

    def claims(self, results):
        crashes = {k: int(sum(row.get("learn_crashes", 0) for r in results if r.method == k
                              for row in r.rows)) for k in dict.fromkeys(r.method for r in results)}
        return {"learning_crashes": crashes}
