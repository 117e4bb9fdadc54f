"""Exploration std sigma: its scale-aware initial value and its adaptation between iterations.

Initial sigma: given per parameter, or ``sigma_relative = c``: sigma_k = c |theta0_k|, and for
theta0_k = 0 the floor c * max(mean_k |theta0_k|, 1e-3) (a zero gain still gets explored, on the
scale of the other gains).

Adaptation schemes (sigma is kept in [lo, hi] * sigma0, ``bounds`` = (lo, hi)):

- ``none``: the paper's fixed sigma.
- ``em``: the plain EM variance sigma_k^2 = sum G eps~_k^2 / sum G over the episodes of the
  update (PoWER's; shrinks fast, premature convergence), floored at ``sigma_min`` only.
- ``power``: the EM variance over the ``pool`` best episodes by weighted return among the
  fresh and reused ones (more episodes than the mean uses; Kober's best 100 vs best 10),
  then clipped to the bounds.
- ``csa``: cumulative step-size adaptation (CMA-ES's path length control) on the mean's step:
  p <- (1 - c) p + sqrt(c (2 - c) mu_eff) (theta_new - theta_old) / sigma,
  sigma <- sigma * exp((c / d) (|p| / E|N(0, I)| - 1)), mu_eff = 1 / sum w_i^2 of the
  normalized episode weights of the update (so the step is N(0, I)-scaled under random weights).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mcem_ros.core.checks import check_int

ADAPTATIONS = ("none", "em", "power", "csa")


def relative_sigma(theta0: np.ndarray, c: float) -> np.ndarray:
    """sigma_k = c |theta0_k|; c max(mean |theta0|, 1e-3) where theta0_k = 0."""
    if not (np.isfinite(c) and c > 0):
        raise ValueError(f"sigma_relative must be a finite number > 0, got {c}")
    a = np.abs(np.asarray(theta0, dtype=float))
    floor = float(c) * max(float(np.sum(a / a.size)) if a.size else 0.0, 1e-3)  # mean, no overflow
    return np.where(a > 0, float(c) * a, floor)


def expected_norm(n: int) -> float:
    """E|N(0, I_n)|, the usual approximation sqrt(n) (1 - 1/(4n) + 1/(21 n^2))."""
    return float(np.sqrt(n) * (1.0 - 1.0 / (4.0 * n) + 1.0 / (21.0 * n * n)))


class SigmaAdaptation:
    """sigma_{k+1} from sigma_k and the update's data; state (the CSA path) is checkpointed."""

    def __init__(self, scheme: str, sigma0: np.ndarray, bounds: Sequence[float] = (0.1, 3.0),
                 pool: int = 0, sigma_min: float = 1e-6) -> None:
        if scheme not in ADAPTATIONS:
            raise ValueError(f"sigma_adaptation must be one of {list(ADAPTATIONS)}, got {scheme!r}")
        lo, hi = (float(b) for b in bounds)
        if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= 1 <= hi):
            raise ValueError(f"sigma_bounds must be [lo, hi] with 0 < lo <= 1 <= hi, got {list(bounds)}")
        check_int("sigma_pool", pool, 0, " (0 = all episodes of the update)")
        self.scheme, self.bounds, self.pool, self.sigma_min = scheme, (lo, hi), int(pool), float(sigma_min)
        self.sigma0 = np.asarray(sigma0, dtype=float).copy()
        self.path = np.zeros(self.sigma0.size)

    def clip(self, sigma: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds
        return np.clip(sigma, lo * self.sigma0, hi * self.sigma0)

    def update(self, sigma: np.ndarray, theta_old: np.ndarray, theta_new: np.ndarray,
               weights: np.ndarray) -> np.ndarray:
        """CSA's new sigma from the mean's step; ``weights`` (N,) are the episodes' total
        weights in the mean update (for mu_eff). 'em' / 'power' use the M-step's variance
        (:func:`mcem_ros.learning.mstep.exploration_update`) and :meth:`clip`."""
        sigma = np.asarray(sigma, dtype=float)
        if self.scheme == "none":
            return sigma.copy()
        if self.scheme != "csa":
            raise ValueError(f"SigmaAdaptation.update handles 'csa'; '{self.scheme}' is the M-step's variance")
        # csa
        w = np.asarray(weights, dtype=float)
        tot = float(w.sum()) if w.size else 0.0
        if not (np.isfinite(tot) and tot > 0):
            return sigma.copy()
        w = w / tot
        mu_eff = 1.0 / float(np.sum(w * w))
        n = sigma.size
        c = (mu_eff + 2.0) / (n + mu_eff + 5.0)
        d = 1.0 + 2.0 * max(0.0, np.sqrt((mu_eff - 1.0) / (n + 1.0)) - 1.0) + c
        safe = np.where(sigma > 0, sigma, 1.0)
        z = np.where(sigma > 0, (np.asarray(theta_new) - np.asarray(theta_old)) / safe, 0.0)
        self.path = (1.0 - c) * self.path + np.sqrt(c * (2.0 - c) * mu_eff) * z
        factor = float(np.exp((c / d) * (np.linalg.norm(self.path) / expected_norm(n) - 1.0)))
        return self.clip(sigma * factor)

    def state(self) -> dict[str, Any]:
        return {"scheme": self.scheme, "bounds": list(self.bounds), "pool": self.pool,
                "sigma_min": self.sigma_min, "sigma0": self.sigma0.tolist(), "path": self.path.tolist()}

    def load(self, st: dict[str, Any]) -> None:
        self.sigma0 = np.asarray(st["sigma0"], dtype=float)
        self.path = np.asarray(st["path"], dtype=float)
