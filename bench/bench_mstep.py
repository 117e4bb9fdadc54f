"""Vectorized eq-23 M-step vs a per-step Python loop: 100 episodes x 200 steps x 12 parameters.

Run: .venv/bin/python bench/bench_mstep.py   (prints ms per update and the speed ratio)
"""
from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mcem_ros.core.episode import Episode, EpisodeBatch  # noqa: E402
from mcem_ros.learning.mstep import mstep  # noqa: E402
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy  # noqa: E402
from mcem_ros.learning.schedules import GeometricSchedule  # noqa: E402

N_EPISODES, N_STEPS = 100, 200


def make_batch(policy: LinearGaussianPolicy, theta: np.ndarray, seed: int = 0) -> list[Episode]:
    """N_EPISODES synthetic episodes of N_STEPS steps sampled under theta with eps ~ N(0, 0.05)."""
    rng = np.random.default_rng(seed)
    eps_list: list[Episode] = []
    for i in range(N_EPISODES):
        x = rng.normal(size=(N_STEPS, policy.obs_dim))
        phi = policy.features(x)
        eps = rng.normal(size=(N_STEPS, policy.n_theta)) * 0.05
        u = policy.action(theta, eps, phi)
        r = np.exp(-np.sum(x[:, :9] ** 2, axis=1) / 9)
        eps_list.append(Episode(i, 0, theta.copy(), np.full(policy.n_theta, 0.05), N_STEPS - 1, x, phi, eps,
                                u, u, r))
    return eps_list


def loop_mstep(episodes: Sequence[Episode], theta_old: np.ndarray, schedule: GeometricSchedule,
               policy: LinearGaussianPolicy) -> np.ndarray:
    """Eq 23, one step at a time."""
    theta = theta_old.copy()
    for sl in policy.block_slices:
        k = sl.stop - sl.start
        A, g = np.zeros((k, k)), np.zeros(k)
        for e in episodes:
            L = e.length
            Q = 0.0
            for t in range(L - 1, -1, -1):
                Q += schedule.b(np.asarray(t)) * e.r[t]
                ph = e.phi[t, sl]
                W = np.outer(ph, ph) / (ph @ ph)
                et = e.theta[sl] + e.eps[t, sl] - theta_old[sl]
                A += Q * W / L
                g += Q * (W @ et) / L
        theta[sl] = theta_old[sl] + np.linalg.solve(A, g)
    return theta


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """Shortest wall time of ``repeats`` calls of fn (s)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    """Check the vectorized M-step against the loop, then print both timings and their ratio."""
    policy = LinearGaussianPolicy([FeatureBlock((4, 1, 9), True), FeatureBlock((3, 0, 10), True),
                                   FeatureBlock((11,)), FeatureBlock((5, 2), True)], obs_dim=12)
    theta = np.random.default_rng(1).normal(size=policy.n_theta) * 0.1
    schedule = GeometricSchedule(0.95, 0.99)
    episodes = make_batch(policy, theta)
    batch = EpisodeBatch.from_episodes(episodes)
    vec = mstep(batch, theta, schedule, policy)
    ref = loop_mstep(episodes, theta, schedule, policy)
    assert vec.updated and np.allclose(vec.theta, ref, rtol=1e-8, atol=1e-12), "vectorized != loop"
    t_vec = best_time(lambda: mstep(batch, theta, schedule, policy), 50)
    t_pack = best_time(lambda: mstep(EpisodeBatch.from_episodes(episodes), theta, schedule, policy), 20)
    t_loop = best_time(lambda: loop_mstep(episodes, theta, schedule, policy), 2)
    print(f"M-step, {N_EPISODES} episodes x {N_STEPS} steps x {policy.n_theta} parameters "
          f"({policy.action_dim} blocks)")
    print(f"  vectorized:               {t_vec * 1e3:8.3f} ms per update")
    print(f"  vectorized incl. padding: {t_pack * 1e3:8.3f} ms per update")
    print(f"  per-step Python loop:     {t_loop * 1e3:8.1f} ms per update")
    print(f"  ratio loop / vectorized:  {t_loop / t_vec:8.0f}x  (incl. padding: {t_loop / t_pack:.0f}x)")


if __name__ == "__main__":
    main()
