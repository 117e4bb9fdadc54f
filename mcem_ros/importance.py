"""Importance weights for reusing episodes sampled under other parameters (eq 16).

p(xi; theta_old) / p(xi; theta_other) = prod_t pi_old(u_t|x_t) / pi_other(u_t|x_t): the dynamics
cancel. Everything is computed in log space; the weights can be self-normalized, and the
effective sample size reports how much the reused data is worth.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from .episode import EpisodeBatch
from .mstep import recentered_eps
from .policy import LinearGaussianPolicy

__all__ = [
    "ImportanceWeights", "recentered_eps", "projected_exploration", "step_log_ratios",
    "log_importance_weights", "self_normalize", "effective_sample_size", "importance_weights",
]


def projected_exploration(batch: EpisodeBatch, policy: LinearGaussianPolicy,
                          theta_old: np.ndarray) -> np.ndarray:
    """phi_j^T eps~_j per block from the logged pre-saturation u: u_raw_j - theta_old_j^T phi_j (N, L, A).

    This is the only part of eps~ that enters eq 23 (W eps~ = phi phi^T eps~ / phi^T phi).
    """
    n, L, k = batch.phi.shape
    mean = policy.mean_action(theta_old, batch.phi.reshape(-1, k)).reshape(n, L, -1)
    return (batch.u_raw - mean) * batch.mask[:, :, None]


def step_log_ratios(batch: EpisodeBatch, policy: LinearGaussianPolicy, theta_old: np.ndarray,
                    sigma_old: np.ndarray) -> np.ndarray:
    """log pi_old(u_it|x_it) - log pi_i(u_it|x_it) under each episode's own theta_i, sigma_i (N, L).

    Zero on padding. ValueError if a logged u_raw is impossible under its own parameters.
    """
    n, L, k = batch.phi.shape
    phi = batch.phi.reshape(-1, k)
    u = batch.u_raw.reshape(-1, batch.u_raw.shape[2])
    th_i = np.repeat(batch.theta, L, axis=0)
    sg_i = np.repeat(batch.sigma, L, axis=0)
    lp_old = policy.log_prob(theta_old, np.broadcast_to(sigma_old, phi.shape), phi, u).reshape(n, L)
    lp_i = policy.log_prob(th_i, sg_i, phi, u).reshape(n, L)
    bad = batch.mask & ~np.isfinite(lp_i)
    if bad.any():
        i, t = np.argwhere(bad)[0]
        raise ValueError(
            f"episode {int(batch.episode_ids[i]) if len(batch.episode_ids) else int(i)} step {int(t)}: "
            "logged u_raw is impossible under the episode's own theta/sigma"
        )
    lr = np.where(batch.mask, lp_old - np.where(batch.mask, lp_i, 0.0), 0.0)
    return lr


def log_importance_weights(batch: EpisodeBatch, policy: LinearGaussianPolicy,
                           theta_old: np.ndarray, sigma_old: np.ndarray,
                           per_decision: bool = False) -> np.ndarray:
    """Trajectory log ratios (N,) (eq 16), or prefix log ratios log rho_{i,0:t} (N, L)."""
    lr = step_log_ratios(batch, policy, theta_old, sigma_old)
    if per_decision:
        return np.cumsum(lr, axis=1)
    return lr.sum(axis=1)


def self_normalize(log_w: np.ndarray, mask: Optional[np.ndarray] = None) -> np.ndarray:
    """exp(log_w) scaled to mean 1 over episodes (per column for (N, L) prefix weights).

    For prefix weights an episode that has ended keeps its last ratio in the normalizer of
    later steps (its reward there is zero); padded entries come back as 0. All -inf -> all 0.
    """
    log_w = np.asarray(log_w, dtype=float)
    if log_w.ndim == 1:
        m = np.max(log_w) if log_w.size else -np.inf
        if not np.isfinite(m):
            return np.zeros_like(log_w)
        w = np.exp(log_w - m)
        return w / w.mean()
    if mask is None:
        raise ValueError("self_normalize: (N, L) prefix weights need the step mask")
    lengths = mask.sum(axis=1)
    L = log_w.shape[1]
    idx = np.minimum(np.arange(L)[None, :], np.maximum(lengths[:, None] - 1, 0))
    ext = np.take_along_axis(log_w, idx, axis=1)  # carry each episode's last ratio forward
    m = ext.max(axis=0)
    ok = np.isfinite(m)
    w = np.exp(ext - np.where(ok, m, 0.0)[None, :])
    w[:, ~ok] = 0.0
    mean = w.mean(axis=0)
    w = np.divide(w, mean[None, :], out=np.zeros_like(w), where=mean[None, :] > 0)
    return w * mask


def effective_sample_size(w: np.ndarray) -> float:
    """(sum w)^2 / sum w^2 of non-negative weights (N,); 0 if all are zero."""
    w = np.asarray(w, dtype=float)
    s2 = float(np.sum(w * w))
    return float(np.sum(w)) ** 2 / s2 if s2 > 0 else 0.0


@dataclass
class ImportanceWeights:
    """Weights ready for :func:`mcem_ros.mstep.mstep`."""

    episode: Optional[np.ndarray]  #: (N,) trajectory weights, or None in per-decision mode
    reward: Optional[np.ndarray]  #: (N, L) prefix weights in per-decision mode, else None
    log_w: np.ndarray  #: (N,) trajectory log ratios
    ess: float  #: effective sample size of the trajectory weights


def importance_weights(batch: EpisodeBatch, policy: LinearGaussianPolicy, theta_old: np.ndarray,
                       sigma_old: np.ndarray, per_decision: bool = False,
                       self_normalized: bool = True) -> ImportanceWeights:
    """Eq 16 weights of every episode in ``batch`` for an update at (theta_old, sigma_old)."""
    lr = step_log_ratios(batch, policy, theta_old, sigma_old)
    log_traj = lr.sum(axis=1)
    w_traj = self_normalize(log_traj) if self_normalized else np.exp(log_traj)
    ess = effective_sample_size(w_traj)
    if not per_decision:
        return ImportanceWeights(episode=w_traj, reward=None, log_w=log_traj, ess=ess)
    log_pd = np.cumsum(lr, axis=1)
    w_pd = self_normalize(log_pd, batch.mask) if self_normalized else np.exp(log_pd) * batch.mask
    return ImportanceWeights(episode=None, reward=w_pd, log_w=log_traj, ess=ess)
