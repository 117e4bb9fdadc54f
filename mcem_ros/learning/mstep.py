"""The M-step of eq 23 (eq 22 in 1-D), vectorized over episodes and steps, per output block.

PoWER is not a separate update: it is this function with a FixedSchedule (section 4), which
makes b(t) = 1/(1+H) and every episode length H+1.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mcem_ros.core.episode import EpisodeBatch
from mcem_ros.learning.policy import LinearGaussianPolicy
from mcem_ros.learning.schedules import Schedule


@dataclass
class MStepResult:
    """New theta, or the old one with ``updated=False`` and the reason."""

    theta: np.ndarray
    updated: bool
    reason: str = ""
    q_sum: float = 0.0  #: sum_i w_i L_i^-1 sum_t Q_it, w_i the episode weight (total weight)
    block_cond: tuple[float, ...] = field(default_factory=tuple)  #: condition number per block


@dataclass
class BlockStats:
    """Per block j: A_j = sum_i c_i/L_i sum_t Q_it W_it, g_j = sum_i c_i/L_i sum_t Q_it W_it eps~_it."""

    A: list[np.ndarray]
    g: list[np.ndarray]
    q_sum: float


def q_values(batch: EpisodeBatch, schedule: Schedule,
             reward_weights: np.ndarray | None = None) -> np.ndarray:
    """Q_it = sum_{tau >= t} b(tau) rho_itau r_itau (eq 21), zero on padding (N, L).

    ``reward_weights`` rho (N, L) are optional per-step importance weights (per-decision).
    """
    n, L = batch.r.shape
    w = batch.r * schedule.b(np.arange(L))[None, :]
    if reward_weights is not None:
        rw = np.asarray(reward_weights, dtype=float)
        if rw.shape != (n, L):
            raise ValueError(f"reward_weights must have shape {(n, L)}, got {rw.shape}")
        if not np.all(np.isfinite(rw)) or np.any(rw < 0):
            raise ValueError("reward_weights must be finite and >= 0")
        w = w * rw
    w = np.where(batch.mask, w, 0.0)
    return np.cumsum(w[:, ::-1], axis=1)[:, ::-1]  # eq 21 via reversed cumsum; 0 after the end


def recentered_rows(batch: EpisodeBatch, theta_old: np.ndarray,
                    rows: np.ndarray | None = None) -> np.ndarray:
    """eps~ = eps_it + (theta_i - theta_old) of the flattened steps (N L, n), or of ``rows`` only
    (a boolean mask over the N L steps): exploration relative to theta_old."""
    n, L, k = batch.eps.shape
    eps = batch.eps.reshape(-1, k)
    if rows is not None:
        eps = eps[rows]
    D = batch.theta - np.asarray(theta_old, dtype=float)[None, :]
    if np.any(D != 0.0):
        d = np.repeat(D, L, axis=0)
        eps = eps + (d if rows is None else d[rows])
    return eps


def recentered_eps(batch: EpisodeBatch, theta_old: np.ndarray) -> np.ndarray:
    """eps~_it = theta_i + eps_it - theta_old: exploration relative to theta_old (N, L, n), 0 on padding."""
    return recentered_rows(batch, theta_old).reshape(batch.eps.shape) * batch.mask[:, :, None]


def episode_factors(batch: EpisodeBatch, episode_weights: np.ndarray | None = None) -> np.ndarray:
    """c_i = w_i / (1 + |xi_i|): the per-episode factor of eq 23 times its importance weight (N,)."""
    c = 1.0 / (batch.lengths if batch.norm_lengths is None else batch.norm_lengths).astype(float)
    if episode_weights is None:
        return c
    ew = np.asarray(episode_weights, dtype=float)
    if ew.shape != c.shape:
        raise ValueError(f"episode_weights must have shape ({c.size},), got {ew.shape}")
    if not np.all(np.isfinite(ew)) or np.any(ew < 0):
        raise ValueError("episode_weights must be finite and >= 0")
    return c * ew


def episode_scores(batch: EpisodeBatch, schedule: Schedule,
                   reward_weights: np.ndarray | None = None) -> np.ndarray:
    """s_i = (1 + |xi_i|)^-1 sum_t Q_it: the weight episode i carries in eq 23 before its
    importance weight, the E-step's score that :mod:`mcem_ros.learning.shaping` maps to utilities (N,)."""
    return q_values(batch, schedule, reward_weights).sum(axis=1) * episode_factors(batch)


def episode_coverage(batch: EpisodeBatch, schedule: Schedule) -> np.ndarray:
    """c_i = sum_{t <= |xi_i|} b(t): the share of the objective's b-weight that episode i has
    seen (N,); MCEM: 1 - (gamma / delta)^(|xi_i| + 1), PoWER: 1. An episode that ended on an
    absorbing terminal state (``batch.norm_lengths`` set) has seen all of it: its rewards after
    the end are known to be 0, so c_i = sum_t b(t) = 1."""
    lengths = batch.lengths.astype(int)
    cb = np.r_[0.0, np.cumsum(schedule.b(np.arange(int(lengths.max()))))]
    c = cb[lengths]
    if batch.norm_lengths is not None and batch.terminal.size:
        c = np.where(batch.terminal, 1.0, c)
    return c


def episode_returns(batch: EpisodeBatch, schedule: Schedule) -> np.ndarray:
    """R_i = sum_t b(t) r_it: episode i's estimate of the b-weighted objective (N,)."""
    return np.sum(np.where(batch.mask, batch.r * schedule.b(np.arange(batch.r.shape[1]))[None, :], 0.0),
                  axis=1)


def weighted_q(batch: EpisodeBatch, schedule: Schedule, episode_weights: np.ndarray | None = None,
               reward_weights: np.ndarray | None = None) -> np.ndarray:
    """G_it = c_i Q_it: the weight of step t of episode i in both sums of eq 23 (N, L)."""
    return q_values(batch, schedule, reward_weights) * episode_factors(batch, episode_weights)[:, None]


def _block_indicator(policy: LinearGaussianPolicy) -> np.ndarray:
    B = np.zeros((policy.n_theta, policy.action_dim))
    for j, sl in enumerate(policy.block_slices):
        B[sl, j] = 1.0
    return B


METRICS = ("phi", "identity")


def block_stats(batch: EpisodeBatch, theta_old: np.ndarray, schedule: Schedule,
                policy: LinearGaussianPolicy, episode_weights: np.ndarray | None = None,
                reward_weights: np.ndarray | None = None, metric: str = "phi") -> BlockStats:
    """The two sums of eq 23 for every block, and the total weight.

    ``metric`` 'phi' = eq 23's W_it = phi phi^T / phi^T phi; 'identity' = W_it = I, which makes
    the update the Q-weighted mean of eps~ (Kober's PoWER code for exploration held per
    episode; with W = phi phi^T / phi^T phi and a held eps the directions with small features
    are badly conditioned and the update can leave the span of the samples).
    """
    if metric not in METRICS:
        raise ValueError(f"mstep metric must be one of {list(METRICS)}, got {metric!r}")
    theta_old = np.asarray(theta_old, dtype=float)
    n, L, k = batch.phi.shape
    if k != policy.n_theta or theta_old.shape != (policy.n_theta,):
        raise ValueError(
            f"mstep: phi has {k} columns and theta_old shape {theta_old.shape}; "
            f"policy has n_theta={policy.n_theta}"
        )
    G = weighted_q(batch, schedule, episode_weights, reward_weights).reshape(-1)  # (N L,)
    q_sum = float(G.sum())
    live = G > 0.0  # steps with Q = 0 (and the padding) add nothing to either sum
    if not live.all():
        G = G[live]
    phi_all = batch.phi.reshape(-1, k)
    phi = phi_all if live.all() else phi_all[live]
    eps = recentered_rows(batch, theta_old, None if live.all() else live)
    A, g = [], []
    if metric == "identity":
        for sl in policy.block_slices:
            A.append(np.eye(sl.stop - sl.start) * float(G.sum()))
            g.append(G @ eps[:, sl])
        return BlockStats(A=A, g=g, q_sum=q_sum)
    for sl in policy.block_slices:  # the sums decompose per output block
        p = phi[:, sl]
        nrm = np.einsum("rk,rk->r", p, p)  # phi_j^T phi_j
        h = np.divide(G, nrm, out=np.zeros_like(G), where=nrm > 0.0)  # Q / phi_j^T phi_j
        ph = p * h[:, None]
        A.append(ph.T @ p)  # sum Q W
        g.append(ph.T @ np.einsum("rk,rk->r", p, eps[:, sl]))  # sum Q W eps~
    return BlockStats(A=A, g=g, q_sum=q_sum)


def mstep(batch: EpisodeBatch, theta_old: np.ndarray, schedule: Schedule,
          policy: LinearGaussianPolicy, episode_weights: np.ndarray | None = None,
          reward_weights: np.ndarray | None = None, rcond: float = 1e-10,
          metric: str = "phi") -> MStepResult:
    """theta* = theta_old + [sum_i L_i^-1 sum_t Q W]^-1 [sum_i L_i^-1 sum_t Q W eps~] per block (eq 23).

    ``episode_weights`` (N,) multiply each episode (trajectory importance weights, eq 16);
    ``reward_weights`` (N, L) multiply b(t) r_t (per-decision weights). A batch with no weight
    (all Q = 0) or a singular block keeps theta_old with ``updated=False``; never NaN.
    """
    if not (np.isfinite(rcond) and 0.0 <= rcond < 1.0):
        raise ValueError(f"mstep.rcond must be in [0, 1), got {rcond}")
    theta_old = np.asarray(theta_old, dtype=float)
    st = block_stats(batch, theta_old, schedule, policy, episode_weights, reward_weights, metric)
    keep = theta_old.copy()
    if not (np.isfinite(st.q_sum) and st.q_sum > 0.0):
        return MStepResult(keep, False, "all Q = 0: no reward in the batch", st.q_sum)
    theta = theta_old.copy()
    conds: list[float] = []
    for j, (sl, A, g) in enumerate(zip(policy.block_slices, st.A, st.g)):
        # rescale by the total weight so the thresholds below do not depend on reward units
        A, g = A / st.q_sum, g / st.q_sum
        ev = np.linalg.eigvalsh(0.5 * (A + A.T))
        top = float(ev[-1])
        if not (np.isfinite(top) and top > 0.0):
            return MStepResult(keep, False, f"block {j}: no weighted features (all phi = 0 where Q > 0)",
                               st.q_sum, tuple(conds))
        cond = top / ev[0] if ev[0] > 0 else np.inf
        conds.append(float(cond))
        if not ev[0] > rcond * top:
            return MStepResult(keep, False, f"block {j}: singular sum of Q W (condition {cond:.3g})",
                               st.q_sum, tuple(conds))
        delta = np.linalg.solve(A, g)
        if not np.all(np.isfinite(delta)):
            return MStepResult(keep, False, f"block {j}: non-finite update", st.q_sum, tuple(conds))
        theta[sl] = theta_old[sl] + delta
    return MStepResult(theta, True, "", st.q_sum, tuple(conds))


def exploration_update(batch: EpisodeBatch, theta_old: np.ndarray, schedule: Schedule,
                       sigma_old: np.ndarray, episode_weights: np.ndarray | None = None,
                       reward_weights: np.ndarray | None = None,
                       sigma_min: float = 1e-6) -> np.ndarray:
    """sigma_k^2 = sum_i L_i^-1 sum_t Q eps~_k^2 / sum_i L_i^-1 sum_t Q (PoWER's variance update).

    Keeps ``sigma_old`` when the batch carries no weight; floors at ``sigma_min``.
    """
    G = weighted_q(batch, schedule, episode_weights, reward_weights)
    tot = float(G.sum())
    sigma_old = np.asarray(sigma_old, dtype=float)
    if not (np.isfinite(tot) and tot > 0.0):
        return sigma_old.copy()
    et = recentered_eps(batch, theta_old)
    var = np.einsum("nl,nlk->k", G, et * et) / tot
    out = np.sqrt(var)
    if not np.all(np.isfinite(out)):
        return sigma_old.copy()
    return np.maximum(out, sigma_min)
