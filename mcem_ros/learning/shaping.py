"""Return shaping in the E-step: the weight each episode carries in eq 23.

The paper's E-step weights episode i by its score s_i = (1 + |xi_i|)^-1 sum_t Q_it (eq 23's
per-episode factor times its Q values) times its importance weight w_i (eq 16). With MCEM's
random horizons that score mostly measures how long T_i was, not how good theta_i + eps_i was.
Shaping therefore ranks episodes by their horizon-free return, the b-weighted mean reward
R_i / c_i (R_i = sum_t b(t) r_it, c_i = sum_{t <= T_i} b(t) the b-weight the horizon covers;
PoWER: c_i = 1, the plain mean reward), counts each episode with the mass w_i c_i (a short
episode says less about the objective), and keeps w_i as a factor of its utility, so reused
episodes stay importance-weighted:

- ``return``: u_i = w_i s_i (the paper; the update is the Q-weighted mean of eps~);
- ``rank``: u_i = w_i c_i max(0, log(rho / p_i)), p_i the mass fraction of the batch ranking
  above i (mid-point for ties): CMA-ES's log-rank weights (Hansen 2016, eq 49) in quantile
  form, so that only the order of the returns matters;
- ``elite``: u_i = w_i s_i m_i, m_i the share of episode i's mass inside the top ``rho`` of the
  batch: Kober's best-N rollouts as a weighted quantile (a reused elite counts with its
  importance weight, not as a fresh episode), Q-weighted inside the elite as in PoWER;
- ``exp``: u_i = w_i c_i exp((R_i / c_i - max) / eta), the temperature eta set so that the
  utilities keep ``ess`` times the masses' effective sample size (REPS's exponential weighting,
  its step bounded through the ESS instead of the dual).

Episodes with return 0 get utility 0 under every option, and a batch whose returns are all
equal gets none at all (there is nothing to select on): the update then keeps theta, as the
paper's does for a batch without reward.
"""
from __future__ import annotations

import numpy as np

WEIGHTINGS = ("return", "rank", "elite", "exp")


def upper_fractions(scores: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per episode: the weight fraction of the batch scoring strictly above it, and
    that plus the fraction of its tie group (so [lo, hi) is the group's share of the top)."""
    s = np.asarray(scores, dtype=float)
    w = np.asarray(weights, dtype=float)
    tot = float(w.sum())
    if not tot > 0.0:
        return np.zeros_like(s), np.zeros_like(s)
    order = np.argsort(-s, kind="stable")  # best first
    ss, ws = s[order], w[order] / tot
    # tie groups: runs of equal scores (to rounding) in the sorted order
    tol = 1e-12 * float(np.max(np.abs(s))) if s.size else 0.0
    starts = np.flatnonzero(np.r_[True, ss[1:] < ss[:-1] - tol])
    cum = np.r_[0.0, np.cumsum(ws)]
    ends = np.r_[starts[1:], ss.size]
    lo_g, hi_g = cum[starts], cum[ends]
    group = np.repeat(np.arange(starts.size), ends - starts)
    lo, hi = np.empty_like(s), np.empty_like(s)
    lo[order], hi[order] = lo_g[group], hi_g[group]
    return lo, np.minimum(hi, 1.0)


def rank_utilities(scores: np.ndarray, weights: np.ndarray, rho: float) -> np.ndarray:
    """max(0, log(rho / p_i)), p_i the mid-point of episode i's tie group in the weighted upper
    tail; depends on the scores only through their order."""
    lo, hi = upper_fractions(scores, weights)
    p = 0.5 * (lo + hi)
    return np.where(p > 0.0, np.log(rho / np.where(p > 0.0, p, 1.0)).clip(min=0.0), 0.0)


def elite_share(scores: np.ndarray, weights: np.ndarray, rho: float) -> np.ndarray:
    """m_i in [0, 1]: the share of episode i's weight mass inside the top ``rho`` of the batch."""
    lo, hi = upper_fractions(scores, weights)
    width = hi - lo
    return np.where(width > 0.0, np.clip((rho - lo) / np.where(width > 0.0, width, 1.0), 0.0, 1.0), 0.0)


def _ess(u: np.ndarray) -> float:
    s2 = float(np.sum(u * u))
    return float(np.sum(u)) ** 2 / s2 if s2 > 0.0 else 0.0


def exp_utilities(scores: np.ndarray, weights: np.ndarray, ess: float,
                  steps: int = 60) -> tuple[np.ndarray, float]:
    """(w_i exp((s_i - max s) / eta), eta) with eta the largest temperature (bisection in log eta,
    ``steps`` halvings) whose utilities have an ESS <= ``ess`` x ESS(w); eta = inf when even
    eta -> inf (u = w) meets it."""
    s = np.asarray(scores, dtype=float)
    w = np.asarray(weights, dtype=float)
    target = float(ess) * _ess(w)
    spread = float(s.max() - s.min())
    if target >= _ess(w) or spread <= 0.0:
        return w.copy(), float("inf")
    z = (s - s.max()) / spread  # in [-1, 0]: eta is in units of the score spread

    def util(log_eta: float) -> np.ndarray:
        return w * np.exp(z / np.exp(log_eta))

    lo, hi = np.log(1e-4), np.log(1e4)  # ESS grows with eta
    if _ess(util(hi)) <= target:
        lo = hi
    elif _ess(util(lo)) > target:
        hi = lo
    else:
        for _ in range(int(steps)):
            mid = 0.5 * (lo + hi)
            if _ess(util(mid)) > target:
                hi = mid
            else:
                lo = mid
    return util(lo), float(np.exp(lo)) * spread


def utilities(returns: np.ndarray, coverage: np.ndarray, scores: np.ndarray,
              weights: np.ndarray | None, weighting: str, rho: float = 0.5,
              ess: float = 0.5) -> np.ndarray:
    """u_i >= 0 of every episode (N,) from its return R_i, coverage c_i > 0, eq-23 score s_i and
    importance weight w_i (None = 1)."""
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {list(WEIGHTINGS)}, got {weighting!r}")
    R, c, s = (np.asarray(a, dtype=float) for a in (returns, coverage, scores))
    w = np.ones_like(s) if weights is None else np.asarray(weights, dtype=float)
    if not (R.shape == c.shape == s.shape == w.shape):
        raise ValueError(f"utilities: shapes differ ({R.shape}, {c.shape}, {s.shape}, {w.shape})")
    if not all(np.all(np.isfinite(a)) for a in (R, c, s, w)) or np.any(w < 0) or np.any(c <= 0):
        raise ValueError("utilities: inputs must be finite, weights >= 0, coverage > 0")
    if weighting == "return":
        return w * s
    mean_r = R / c  # the horizon-free return that is ranked
    mass = w * c
    live = (mean_r > 0.0) & (mass > 0.0)
    if not live.any() or (bool(live.all()) and np.ptp(mean_r) <= 1e-12 * float(np.max(mean_r))):
        return np.zeros_like(s)  # nothing to select on
    if weighting == "rank":
        u = mass * rank_utilities(mean_r, mass, rho)
    elif weighting == "elite":
        u = w * s * elite_share(mean_r, mass, rho)
    else:
        u, _ = exp_utilities(mean_r, np.where(live, mass, 0.0), ess)
    return np.where(live, u, 0.0)


__all__ = ["WEIGHTINGS", "upper_fractions", "rank_utilities", "elite_share", "exp_utilities",
           "utilities"]
