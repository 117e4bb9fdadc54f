"""Importance weights for reusing episodes sampled under other parameters (eq 16).

p(xi; theta_old) / p(xi; theta_other) = prod_t pi_old(u_t|x_t) / pi_other(u_t|x_t): the dynamics
cancel. With exploration held per episode the ratio is one density ratio in parameter space,
N(theta_i + eps_i; theta_old, sigma_old) / N(theta_i + eps_i; theta_i, sigma_i), optionally with
the balance-heuristic mixture over the reused iterations' sampling distributions. Everything is
computed in log space; the weights can be self-normalized, and the effective sample size reports
how much the reused data is worth.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mcem_ros.core.episode import Episode, EpisodeBatch
from mcem_ros.learning.covariance import batch_log_density, log_density, same_rows
from mcem_ros.learning.policy import _LOG_2PI, HELD_MODES, LinearGaussianPolicy

__all__ = [
    "ImportanceWeights", "step_log_ratios", "self_normalize", "effective_sample_size", "importance_weights",
    "sampled_parameters", "sampling_log_density", "parameter_log_density", "parameter_log_ratios", "ImportanceAt",
    "episode_importance", "IMPORTANCE_KINDS",
]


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


def self_normalize(log_w: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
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
    """Weights ready for :func:`mcem_ros.learning.mstep.mstep`."""

    episode: np.ndarray | None  #: (N,) trajectory weights, or None in per-decision mode
    reward: np.ndarray | None  #: (N, L) prefix weights in per-decision mode, else None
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


# -- parameter space (exploration 'episode') ---------------------------------------------------
def _diag_log_density(x: np.ndarray, mean: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """log N(x; mean, diag sigma^2) per row (N,); a component with sigma = 0 is a point mass."""
    x, mean, sigma = (np.asarray(a, dtype=float) for a in (x, mean, sigma))
    mean, sigma = np.broadcast_to(mean, x.shape), np.broadcast_to(sigma, x.shape)
    pos = sigma > 0
    s = np.where(pos, sigma, 1.0)
    z = (x - mean) / s
    lp = np.where(pos, -0.5 * (_LOG_2PI + 2.0 * np.log(s) + z * z), 0.0)
    tol = 1e-12 * np.maximum(1.0, np.abs(x))
    lp = np.where(~pos & (np.abs(x - mean) > tol), -np.inf, lp)
    return lp.sum(axis=1)


def parameter_log_density(x: np.ndarray, mean: np.ndarray, sigma: np.ndarray,
                          factor: np.ndarray | None = None) -> np.ndarray:
    """log N(x; mean, Sigma) per row (N,): Sigma = diag(sigma^2), or L L^T for a ``factor`` L
    (:func:`mcem_ros.learning.covariance.log_density`)."""
    if factor is None:
        return _diag_log_density(x, mean, sigma)
    return log_density(x, mean, factor)


def sampled_parameters(batch: EpisodeBatch) -> np.ndarray:
    """theta'_i = theta_i + eps_i of episodes with exploration held per episode (N, n)."""
    return batch.theta + batch.eps[:, 0, :]


def sampling_log_density(batch: EpisodeBatch, mixture: bool = False) -> np.ndarray:
    """log q(theta'_i) (N,): the episode's own N(theta_i, sigma_i) (standard), or with ``mixture``
    the balance heuristic over the batch's sampling distributions,
    sum_k (n_k / N) N(theta'_i; theta_k, sigma_k) (Owen & Zhou); episodes with a covariance
    factor: N(theta_i, L_i L_i^T). ValueError if impossible."""
    tp = sampled_parameters(batch)
    full = batch.factor is not None
    if not mixture:
        lq = (batch_log_density(tp, batch.theta, batch.factor) if batch.factor is not None
              else _diag_log_density(tp, batch.theta, batch.sigma))
    else:
        n = batch.theta.shape[1]
        cols = [batch.theta, batch.sigma] + ([batch.factor.reshape(-1, n * n)] if batch.factor is not None else [])
        dists = np.concatenate(cols, axis=1)
        if full:  # wide rows: grouped by their bytes (np.unique sorts them)
            groups = same_rows(dists)
            dists, counts = dists[[int(g[0]) for g in groups]], np.array([len(g) for g in groups])
        else:
            dists, counts = np.unique(dists, axis=0, return_counts=True)
        comps = np.stack([parameter_log_density(tp, d[:n], d[n:2 * n],
                                                d[2 * n:].reshape(n, n) if full else None)
                          + np.log(c / tp.shape[0]) for d, c in zip(dists, counts)], axis=1)
        m = comps.max(axis=1, keepdims=True)
        lq = (m + np.log(np.exp(comps - np.where(np.isfinite(m), m, 0.0)).sum(axis=1, keepdims=True)))[:, 0]
    if not np.all(np.isfinite(lq)):
        i = int(np.flatnonzero(~np.isfinite(lq))[0])
        raise ValueError(f"episode {int(batch.episode_ids[i]) if len(batch.episode_ids) else i}: "
                         "its theta + eps is impossible under its own theta/sigma")
    return lq


def parameter_log_ratios(batch: EpisodeBatch, theta_old: np.ndarray, sigma_old: np.ndarray,
                         mixture: bool = False, factor_old: np.ndarray | None = None) -> np.ndarray:
    """log N(theta'_i; theta_old, sigma_old) - log q(theta'_i) (N,), one density ratio per episode
    (q: :func:`sampling_log_density`). The trajectory given theta' does not depend on how
    theta' was sampled."""
    lq = sampling_log_density(batch, mixture)
    return parameter_log_density(sampled_parameters(batch), theta_old, sigma_old, factor_old) - lq


IMPORTANCE_KINDS = ("standard", "balance")


class ImportanceAt:
    """Eq-16 weights of fixed ``episodes`` for any (theta_old, sigma_old): the padded batch and
    the sampling densities are computed once (what a bounded step evaluates many times)."""

    def __init__(self, episodes: Sequence[Episode], policy: LinearGaussianPolicy, kind: str = "standard",
                 per_decision: bool = False) -> None:
        if kind not in IMPORTANCE_KINDS:
            raise ValueError(f"importance must be one of {list(IMPORTANCE_KINDS)}, got {kind!r}")
        modes = {e.exploration for e in episodes}
        if len(modes) > 1:
            raise ValueError(f"episodes mix exploration modes {sorted(modes)}: weight each mode separately")
        self.policy, self.per_decision = policy, bool(per_decision)
        self.batch = EpisodeBatch.from_episodes(list(episodes))
        self.held = len(modes) == 1 and modes <= set(HELD_MODES)
        if self.held:
            self._tp = sampled_parameters(self.batch)
            self._lq = sampling_log_density(self.batch, mixture=(kind == "balance"))

    def __call__(self, theta_old: np.ndarray, sigma_old: np.ndarray,
                 factor_old: np.ndarray | None = None) -> ImportanceWeights:
        """The weights for an update at N(theta_old, diag sigma_old^2), or at N(theta_old, L L^T)
        with the covariance factor ``factor_old`` L (exploration held per episode)."""
        theta_old = np.asarray(theta_old, dtype=float)
        sigma_old = np.broadcast_to(np.asarray(sigma_old, dtype=float), theta_old.shape)
        if factor_old is not None and not self.held:
            raise ValueError("a covariance factor needs episodes with exploration held per episode")
        if self.held:
            log_w = parameter_log_density(self._tp, theta_old, sigma_old, factor_old) - self._lq
            w = self_normalize(log_w)
            return ImportanceWeights(episode=w, reward=None, log_w=log_w, ess=effective_sample_size(w))
        return importance_weights(self.batch, self.policy, theta_old, sigma_old, self.per_decision)


def episode_importance(episodes: Sequence[Episode], policy: LinearGaussianPolicy, theta_old: np.ndarray,
                       sigma_old: np.ndarray, kind: str = "standard",
                       per_decision: bool = False, factor: np.ndarray | None = None) -> ImportanceWeights:
    """Self-normalized weights and ESS of ``episodes`` for an update at (theta_old, sigma_old).

    Exploration 'episode': one parameter-space ratio per episode (``kind`` 'standard' or the
    'balance' mixture); 'step': eq 16's product of per-step ratios (``per_decision`` prefix
    ratios optional). ``factor``: the update's full covariance L (Sigma_old = L L^T) instead of
    diag(sigma_old^2). Used by the learner's reuse buffer, bag reuse and ``mcem offline``.
    """
    return ImportanceAt(episodes, policy, kind, per_decision)(theta_old, sigma_old, factor)
