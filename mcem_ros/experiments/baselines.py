"""Baselines a user would pick instead of MCEM, on the same episode budget.

- CMA-ES (the ``cma`` package) over theta: each generation has ``popsize`` candidates, each
  evaluated by ``m`` deterministic episodes (eps = 0, noisy dynamics) of a fixed horizon, with
  popsize * m = episodes per iteration of the EM methods; fitness = the mean of the
  experiment's :meth:`~mcem_ros.experiments.common.Experiment.cma_fitness` (the discounted return).
- PoWER with Kober's best-N importance sampling: the Learner with a FixedSchedule and best_n.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from mcem_ros.core.checks import check_int
from mcem_ros.experiments.results import Method, RunResult, Timing
from mcem_ros.learning.rollout import deterministic_episodes

if TYPE_CHECKING:
    from mcem_ros.experiments.common import Experiment


def power_best_n(H: int, best_n: int) -> Method:
    """PoWER (fixed horizon H) updating from the best N episodes seen so far (Kober & Peters)."""
    check_int("best_n", best_n, 1)
    return Method(f"power_best{best_n}_h{H}", f"PoWER H={H}, best {best_n}", "em",
                  {"type": "power", "H": int(H)}, best_n=int(best_n))


def cma_method() -> Method:
    return Method("cma", "CMA-ES", "cma")


def run_cma(exp: Experiment, method: Method, seed: int, iterations: int) -> RunResult:
    """CMA-ES from theta0(seed) with sigma0 = the task's exploration sigma; theta_k = the CMA mean."""
    import cma

    c = exp.config
    popsize, m, horizon = exp.cma_setup()
    if popsize * m != c["episodes_per_iteration"]:
        raise ValueError(f"cma_setup: popsize {popsize} x {m} episodes must equal "
                         f"episodes_per_iteration = {c['episodes_per_iteration']}")
    theta0 = exp.theta0(seed)
    opts = {"popsize": popsize, "seed": int(seed) + 1, "verbose": -9, "tolfun": 0, "tolx": 0,
            "tolfunhist": 0, "tolstagnation": 10 ** 9}
    es = cma.CMAEvolutionStrategy(theta0.tolist(), float(np.max(c["sigma"])), opts)
    fns = exp.learning_rewards()
    timing = Timing()
    rows = []
    for k in range(iterations + 1):
        theta = np.asarray(es.mean, dtype=float).copy()
        row = exp._row(method, seed, k, theta)
        t0 = time.perf_counter()
        row.update(exp.evaluate_theta(theta, seed, k))
        timing.evaluation += time.perf_counter() - t0
        if k < iterations:
            t0 = time.perf_counter()
            cands = np.asarray(es.ask(), dtype=float)
            timing.update += time.perf_counter() - t0
            t0 = time.perf_counter()
            rng = np.random.default_rng([int(seed), 99, k])
            sums = deterministic_episodes(exp.model, exp.policy, np.repeat(cands, m, axis=0), horizon,
                                          c["gamma"], rng, fns)
            timing.simulation += time.perf_counter() - t0
            t0 = time.perf_counter()
            fitness = exp.cma_fitness(sums).reshape(popsize, m).mean(axis=1)
            es.tell(list(cands), list(-fitness))  # cma minimizes
            timing.update += time.perf_counter() - t0
            row.update(exp.learning_metrics(sums))
            row.update({"cma_sigma": float(es.sigma)})
        rows.append(row)
    return RunResult(method.key, seed, rows, [float(v) for v in es.mean], timing)
