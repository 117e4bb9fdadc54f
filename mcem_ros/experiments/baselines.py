"""Baselines a user would pick instead of MCEM, on the same episode budget.

- CMA-ES (the ``cma`` package) over theta: each generation has ``popsize`` candidates, each
  evaluated by ``m`` deterministic episodes (eps = 0, noisy dynamics) of a fixed horizon, with
  popsize * m = episodes per iteration of the EM methods; fitness = the mean of the
  experiment's :meth:`~mcem_ros.experiments.common.Experiment.cma_fitness` (the discounted return).
- ARS (Mania, Guy & Recht 2018, V1-t / V2-t, :mod:`mcem_ros.learning.ars`) over theta from
  theta0(seed): each iteration runs 2N deterministic episodes (theta +- nu delta_k, the
  baselines' horizon), as many iterations as make the EM methods' episodes
  (episodes_per_iteration x iterations); fitness = :meth:`Experiment.cma_fitness`; V2's state
  normalization folded into theta.
- PoWER with Kober's best-N importance sampling: the Learner with a FixedSchedule and best_n.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from mcem_ros.core.checks import check_int
from mcem_ros.experiments.results import Method, RunResult, Timing
from mcem_ros.learning.ars import RunningMoments, ars_step, check_foldable, fold_normalization
from mcem_ros.learning.rollout import deterministic_episodes

if TYPE_CHECKING:
    from mcem_ros.experiments.common import Experiment  # type only


def power_best_n(H: int, best_n: int) -> Method:
    """PoWER (fixed horizon H) updating from the best N episodes seen so far (Kober & Peters)."""
    check_int("best_n", best_n, 1)
    return Method(f"power_best{best_n}_h{H}", f"PoWER H={H}, best {best_n}", "em",
                  {"type": "power", "H": int(H)}, best_n=int(best_n))


def cma_method() -> Method:
    return Method("cma", "CMA-ES", "cma")


def run_cma(exp: Experiment, method: Method, seed: int, iterations: int) -> RunResult:
    """CMA-ES from theta0(seed) with sigma0 = the task's exploration sigma; theta_k = the CMA mean."""
    import cma  # cma: only for the CMA-ES baseline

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


def ars_method() -> Method:
    return Method("ars", "ARS", "ars")


def ars_iterations(exp: Experiment, iterations: int) -> int:
    """ARS iterations of a run of ``iterations`` EM iterations: the same episodes in all, 2N per
    ARS iteration; ValueError if 2N does not divide them."""
    settings, _ = exp.ars_setup()
    total = int(exp.config["episodes_per_iteration"]) * int(iterations)
    per = 2 * settings.directions
    if total % per:
        raise ValueError(f"ars_directions = {settings.directions}: 2N = {per} episodes per ARS "
                         f"iteration must divide the run's {total} episodes (episodes_per_iteration "
                         f"x iterations)")
    return total // per


def run_ars(exp: Experiment, method: Method, seed: int, iterations: int) -> RunResult:
    """ARS from theta0(seed); the row of EM iteration k has the theta of the ARS iterations whose
    episodes fit in k x episodes_per_iteration (its 'episodes' column: those spent)."""

    c = exp.config
    st, horizon = exp.ars_setup()
    steps, per = ars_iterations(exp, iterations), 2 * st.directions
    v2 = st.version == "v2"
    if v2:
        check_foldable(exp.policy)
    moments = RunningMoments(exp.policy.obs_dim)
    theta = exp.theta0(seed).astype(float)  # on the normalized state (mu = 0, s = 1 at the start)
    fns = exp.learning_rewards()
    timing = Timing()
    rows: list[dict[str, Any]] = []
    j = 0
    for k in range(iterations + 1):
        deployed = fold_normalization(exp.policy, theta, moments.mean, moments.std) if v2 else theta
        row = exp._row(method, seed, k, deployed)
        row["episodes"] = j * per
        t0 = time.perf_counter()
        row.update(exp.evaluate_theta(deployed, seed, k))
        timing.evaluation += time.perf_counter() - t0
        if k == iterations:
            rows.append(row)
            break
        sums: list[dict[str, np.ndarray]] = []
        while j < steps and (j + 1) * per <= (k + 1) * c["episodes_per_iteration"]:
            theta, s, figures = _ars_iteration(exp, st, theta, moments, horizon, seed, j, fns, timing)
            sums.append(s)
            j += 1
        if sums:
            row.update(exp.learning_metrics({key: np.concatenate([s[key] for s in sums]) for key in sums[0]}))
            row.update(figures)
        rows.append(row)
    final = fold_normalization(exp.policy, theta, moments.mean, moments.std) if v2 else theta
    return RunResult(method.key, seed, rows, [float(v) for v in final], timing,
                     {"ars_state_mean": moments.mean.tolist(), "ars_state_std": moments.std.tolist()})


def _ars_iteration(exp: Experiment, st: Any, theta: np.ndarray, moments: Any, horizon: int,
                   seed: int, j: int, fns: Any, timing: Timing) -> tuple[np.ndarray, dict, dict]:
    """ARS iteration j: N directions from (seed, 98, j), the 2N episodes' env streams from
    (seed, 97, j), the states they meet added to ``moments`` (V2) after the step."""

    t0 = time.perf_counter()
    deltas = np.random.default_rng([int(seed), 98, j]).standard_normal((st.directions, theta.size))
    cands = np.concatenate([theta + st.noise * deltas, theta - st.noise * deltas])
    v2 = st.version == "v2"
    if v2:
        cands = fold_normalization(exp.policy, cands, moments.mean, moments.std)
    timing.update += time.perf_counter() - t0
    t0 = time.perf_counter()
    seen: list[np.ndarray] = []
    sums = deterministic_episodes(exp.model, exp.policy, cands, horizon, exp.config["gamma"],
                                  np.random.default_rng([int(seed), 97, j]), fns,
                                  on_states=(lambda x: seen.append(np.array(x))) if v2 else None)
    timing.simulation += time.perf_counter() - t0
    t0 = time.perf_counter()
    r = exp.cma_fitness(sums)
    new, figures = ars_step(theta, deltas, r[:st.directions], r[st.directions:], st)
    if v2:
        moments.add(np.concatenate(seen))
    timing.update += time.perf_counter() - t0
    return new, sums, figures
