"""Vectorized eq-23 M-step vs a per-step Python loop: 100 episodes x 200 steps x 12 parameters;
and the learner's update with a full exploration covariance against the diagonal one on the same
episodes: d = 108 (a HalfCheetah-sized policy), 50 episodes (20 fresh + 30 reused).

Run: .venv/bin/python bench/bench_mstep.py   (prints ms per update and the speed ratios)
"""
from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from mcem_ros.core.episode import Episode, EpisodeBatch  # noqa: E402
from mcem_ros.learning.covariance import factor_sigma  # noqa: E402
from mcem_ros.learning.importance import episode_importance  # noqa: E402
from mcem_ros.learning.learner import Learner  # noqa: E402
from mcem_ros.learning.mstep import mstep  # noqa: E402
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy  # noqa: E402
from mcem_ros.learning.schedules import GeometricSchedule  # noqa: E402
from mcem_ros.learning.settings import LearnerSettings  # noqa: E402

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


def held_episodes(policy: LinearGaussianPolicy, rng: np.random.Generator, specs: Sequence[tuple],
                  steps: int, full: bool) -> list[Episode]:
    """Episodes with eps held, under (first id, iteration, theta, factor, count) per spec; the
    diagonal ones carry only sigma = sqrt(diag Sigma)."""
    out: list[Episode] = []
    for first, it, theta, L, count in specs:
        for i in range(first, first + count):
            x = rng.normal(size=(steps, policy.obs_dim))
            phi = policy.features(x)
            eps = np.repeat((L @ rng.standard_normal(policy.n_theta))[None, :], steps, axis=0)
            u = policy.action(theta, eps, phi)
            r = np.exp(-np.sum(x ** 2, axis=1) / policy.obs_dim - 0.01 * np.sum((theta + eps[0]) ** 2))
            out.append(Episode(i, it, theta.copy(), factor_sigma(L), steps - 1, x, phi, eps, u, u, r,
                               exploration="episode", factor=L.copy() if full else None))
    return out


def update_time(covariance: str, trust: str, policy: LinearGaussianPolicy, steps: int, repeats: int) -> float:
    """Best time of the update's math (eq-16 weights of fresh + reused, shaping, eq 23, sigma or
    Sigma, the bounded step) at iteration 2 with 20 fresh and 30 reused episodes."""
    n = policy.n_theta
    rng = np.random.default_rng(5)
    Ls = [np.linalg.cholesky(0.01 * (A @ A.T / n + np.eye(n))) for A in rng.normal(size=(3, n, n))]
    thetas = [rng.normal(size=n) * 0.1 for _ in range(3)]
    full = covariance == "full"
    eps = held_episodes(policy, rng, [(0, 0, thetas[0], Ls[0], 15), (15, 1, thetas[1], Ls[1], 15),
                                      (30, 2, thetas[2], Ls[2], 20)], steps, full)
    st = LearnerSettings.from_params({"covariance": covariance, "trust_region": trust, "sigma": [0.1],
                                      "theta0": thetas[2].tolist(), "episodes_per_iteration": 20},
                                     section=None)
    lr = Learner.from_settings(policy, st)
    fresh = eps[30:]
    factor = Ls[2] if full else None
    sigma = factor_sigma(Ls[2])

    def one() -> None:
        batch = EpisodeBatch.from_episodes(eps, lr.absorbing_terminal)
        iw = episode_importance(eps, policy, thetas[2], sigma, lr.importance, factor=factor)
        lr.em_step(batch, eps, fresh, thetas[2], sigma, iw.episode, iw.reward, factor_old=factor)
    return best_time(one, repeats)


def bench_full_covariance(steps: int = 100) -> None:
    """The update with a full Sigma against the diagonal one, d = 108, 50 episodes."""
    policy = LinearGaussianPolicy([FeatureBlock(tuple(range(17)), True) for _ in range(6)], obs_dim=17)
    print(f"update, {policy.n_theta} parameters, 50 episodes (20 fresh + 30 reused) x {steps} steps, "
          f"eps held, default settings")
    for trust in ("ess", "none"):
        t_diag = update_time("diagonal", trust, policy, steps, 20)
        t_full = update_time("full", trust, policy, steps, 20)
        print(f"  trust_region {trust:>4}: diagonal {t_diag * 1e3:7.2f} ms, full {t_full * 1e3:7.2f} ms "
              f"per update, full / diagonal = {t_full / t_diag:.2f}, full - diagonal = "
              f"{(t_full - t_diag) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
    bench_full_covariance()
