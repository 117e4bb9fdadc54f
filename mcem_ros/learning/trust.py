"""A bounded step: the new sampling distribution N(theta, sigma) stays close to the old one.

The M-step gives (theta*, sigma*). The bounded step moves along
theta(a) = theta_old + a (theta* - theta_old), sigma(a) = sigma_old (sigma* / sigma_old)^a and
takes the largest a in [0, 1] (bisection) that keeps

- ``ess``: the effective sample size of this iteration's episodes, importance-weighted (eq 16,
  :func:`mcem_ros.learning.importance.episode_importance`) for (theta(a), sigma(a)), >= ``bound`` times
  their number: the batch just collected is worth at least that much at the next iteration,
  on the very episodes (a = 0 gives ESS = N, so the floor always holds);
- ``kl``: KL(N(theta_old, sigma_old) || N(theta(a), sigma(a))) <= ``bound`` (diagonal Gaussians
  in parameter space; the trust region of REPS / TRPO on the sampling distribution).

With a full covariance (factors L_old, L_new of Sigma = L L^T) the path is the same in theta and
sigma = sqrt(diag Sigma), with the correlation linear in a
(:func:`mcem_ros.learning.covariance.interpolate_factor`), and both bounds use the full Gaussian:
:func:`mcem_ros.learning.covariance.kl_full` and eq-16 weights with the full density.

a = 1 returns (theta*, sigma*) unchanged, so a step inside the bound is the plain M-step.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from mcem_ros.core.episode import Episode
from mcem_ros.learning.covariance import correlation, interpolate_factor, kl_full
from mcem_ros.learning.importance import ImportanceAt
from mcem_ros.learning.policy import LinearGaussianPolicy

TRUST_REGIONS = ("none", "ess", "kl")


def kl_diag(theta0: np.ndarray, sigma0: np.ndarray, theta1: np.ndarray, sigma1: np.ndarray) -> float:
    """KL(N(theta0, diag sigma0^2) || N(theta1, diag sigma1^2)); components with sigma0 = sigma1 = 0
    and no move count 0, a move of a point mass counts inf."""
    t0, s0, t1, s1 = (np.asarray(a, dtype=float) for a in (theta0, sigma0, theta1, sigma1))
    d = t1 - t0
    pos = (s0 > 0) & (s1 > 0)
    if np.any(~pos & ((d != 0) | (s0 != s1))):
        return float("inf")
    s0, s1, d = s0[pos], s1[pos], d[pos]
    return float(np.sum(np.log(s1 / s0) + (s0 * s0 + d * d) / (2.0 * s1 * s1) - 0.5))


def interpolate(theta_old: np.ndarray, sigma_old: np.ndarray, theta_new: np.ndarray,
                sigma_new: np.ndarray, a: float) -> tuple[np.ndarray, np.ndarray]:
    """(theta(a), sigma(a)): linear in theta, geometric in sigma (exact at a = 0 and a = 1)."""
    if a >= 1.0:
        return theta_new.copy(), sigma_new.copy()
    if a <= 0.0:
        return theta_old.copy(), sigma_old.copy()
    theta = theta_old + a * (theta_new - theta_old)
    ok = (sigma_old > 0) & (sigma_new > 0)
    ratio = np.where(ok, sigma_new / np.where(ok, sigma_old, 1.0), 1.0)
    sigma = np.where(ok, sigma_old * ratio ** a, sigma_old + a * (sigma_new - sigma_old))
    return theta, sigma


def largest_step(ok: Callable[[float], bool], steps: int = 30) -> float:
    """The largest a in [0, 1] found by bisection with ok(a) true (a = 0 is taken as ok)."""
    if ok(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(int(steps)):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass
class BoundedStep:
    """The step actually taken: theta, sigma, the fraction a of the M-step and the bounded figure
    (ESS / N of the batch, or the KL) at it."""

    theta: np.ndarray
    sigma: np.ndarray
    fraction: float
    figure: float
    factor: np.ndarray | None = None  #: the covariance factor at the step (None: diagonal)


def bounded_step(kind: str, bound: float, episodes: Sequence[Episode], policy: LinearGaussianPolicy,
                 theta_old: np.ndarray, sigma_old: np.ndarray, theta_new: np.ndarray,
                 sigma_new: np.ndarray, importance: str = "standard",
                 factor_old: np.ndarray | None = None,
                 factor_new: np.ndarray | None = None) -> BoundedStep:
    """The step from (theta_old, sigma_old) toward (theta_new, sigma_new) within the trust region
    ``kind`` ('none', 'ess' on ``episodes``, 'kl'); with ``factor_old`` / ``factor_new`` (both or
    neither) the full Gaussians N(theta, L L^T). Deterministic given its inputs."""
    if kind not in TRUST_REGIONS:
        raise ValueError(f"trust_region must be one of {list(TRUST_REGIONS)}, got {kind!r}")
    if (factor_old is None) != (factor_new is None):
        raise ValueError("bounded_step: give both covariance factors or neither")
    theta_old, sigma_old, theta_new, sigma_new = (np.asarray(a, dtype=float).copy() for a in
                                                  (theta_old, sigma_old, theta_new, sigma_new))
    ends = (None if factor_old is None or factor_new is None
            else (correlation(factor_old @ factor_old.T), correlation(factor_new @ factor_new.T)))

    def at(a: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        th, sg = interpolate(theta_old, sigma_old, theta_new, sigma_new, a)
        if factor_old is None or factor_new is None:
            return th, sg, None
        return th, sg, interpolate_factor(factor_old, factor_new, sg, a, ends)

    if kind == "none" or (kind == "ess" and not episodes):
        return BoundedStep(theta_new, sigma_new, 1.0, float("nan"), at(1.0)[2])
    if kind == "kl":
        def kl_at(a: float) -> float:
            th, sg, fa = at(a)
            if factor_old is None or fa is None:
                return kl_diag(theta_old, sigma_old, th, sg)
            return kl_full(theta_old, factor_old, th, fa)
        a = largest_step(lambda a: kl_at(a) <= bound)
        return BoundedStep(*at(a)[:2], a, kl_at(a), at(a)[2])
    n = len(episodes)
    weights_at = ImportanceAt(episodes, policy, importance)

    def ess_at(a: float) -> float:
        return weights_at(*at(a)).ess / n

    a = largest_step(lambda a: ess_at(a) >= bound)
    return BoundedStep(*at(a)[:2], a, ess_at(a) if a > 0 else 1.0, at(a)[2])


__all__ = ["TRUST_REGIONS", "kl_diag", "kl_full", "interpolate", "largest_step", "BoundedStep", "bounded_step"]
