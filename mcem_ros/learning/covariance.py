"""Full-covariance exploration for eps held per episode: eps ~ N(0, Sigma), Sigma = L L^T kept as
its lower-triangular Cholesky factor L (``factor``; None everywhere means the diagonal
Sigma = diag(sigma^2)).

- The draw: eps = L z with z the same N(0, I) values the diagonal draw scales by sigma
  (:func:`mcem_ros.learning.policy.draw_eps`), so L = diag(sigma) gives the diagonal eps bit for bit.
- The M-step for Sigma from the E-step's weights w_i (the ones the mean's update uses):
  C* = sum_i w_i eps~_i eps~_i^T / sum_i w_i, the weighted second moment of eps~ = theta_i + eps_i
  - theta_old (its diagonal is the EM variance of :func:`mcem_ros.learning.mstep.exploration_update`).
  It is blended with the old Sigma at a learning rate c, Sigma_b = (1 - c) Sigma + c C*: with
  fewer episodes than parameters C* has rank < d, and the blend keeps Sigma positive definite.
  The automatic rate is CMA-ES's rank-mu rate c = min(1, 2 (mu_eff - 2 + 1/mu_eff) / ((d + 2)^2
  + mu_eff)), mu_eff = (sum w)^2 / sum w^2 (:func:`rank_mu_rate`).
- Sigma_b is the next Sigma, scale and shape: the learner clips its sqrt(diag) to sigma_bounds
  times sigma0 (rows of L rescaled, so the bounds keep their meaning), and the correlation R of
  every new Sigma is shrunk toward I until cond(R) <= ``max_condition`` (:func:`cap_condition`).
  With a given ``sigma_new`` (the learner's sigma_adaptation 'none') only the correlation is
  learned: Sigma = D R D, D = diag(sigma_new).
- The density log N(x; mu, L L^T) (eq 16's importance weights) and KL(N0 || N1) (the bounded
  step) through the factors; a parameter with sigma_k = 0 is a point mass there, as in the
  diagonal forms.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

from mcem_ros.learning.policy import _LOG_2PI

#: diagonal: eps ~ N(0, diag sigma^2) (the paper's and the earlier form); full: N(0, L L^T)
COVARIANCES = ("diagonal", "full")


def pack_factor(L: np.ndarray) -> np.ndarray:
    """The lower triangle of L, row by row (n (n + 1) / 2 values): the message's and the
    checkpoint's form."""
    L = np.asarray(L, dtype=float)
    return L[np.tril_indices(L.shape[0])].copy()


def unpack_factor(flat: np.ndarray, n: int, field: str = "sigma_factor") -> np.ndarray:
    """L (n, n) from :func:`pack_factor`'s values; ValueError naming ``field`` if there are not
    n (n + 1) / 2 finite numbers."""
    flat = np.asarray(flat, dtype=float).reshape(-1)
    m = n * (n + 1) // 2
    if flat.size != m or not np.all(np.isfinite(flat)):
        raise ValueError(f"{field} has {flat.size} values: expected {m} finite numbers (the lower "
                         f"triangle of the {n} x {n} factor, row by row) or none (diagonal)")
    L = np.zeros((n, n))
    L[np.tril_indices(n)] = flat
    return L


def factor_sigma(L: np.ndarray) -> np.ndarray:
    """sqrt(diag(L L^T)) (n,): the std of each parameter."""
    L = np.asarray(L, dtype=float)
    return np.sqrt(np.einsum("ij,ij->i", L, L))


def condition(L: np.ndarray | None, sigma: np.ndarray | None = None) -> float:
    """cond(Sigma) = (s_max / s_min)^2 of L's singular values (diagonal: (max sigma / min sigma)^2;
    inf when a direction has no exploration)."""
    if L is None:
        s = np.abs(np.asarray(sigma, dtype=float))
    else:
        s = np.linalg.svd(np.asarray(L, dtype=float), compute_uv=False)
    lo = float(np.min(s)) if s.size else 0.0
    return float((np.max(s) / lo) ** 2) if lo > 0 else float("inf")


def _positive(L: np.ndarray) -> np.ndarray:
    return np.diag(L) > 0


def log_density(x: np.ndarray, mean: np.ndarray, L: np.ndarray) -> np.ndarray:
    """log N(x; mean, L L^T) per row of x (N,), through the triangular solve z = L^-1 (x - mean);
    a parameter with L_kk = 0 (its row and column 0) is a point mass: 0 where x_k = mean_k
    (to 1e-12 relative), -inf otherwise."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    d = x - np.asarray(mean, dtype=float)
    L = np.asarray(L, dtype=float)
    pos = _positive(L)
    lp = np.zeros(x.shape[0])
    if pos.any():
        Lp = L[np.ix_(pos, pos)]
        z = solve_triangular(Lp, d[:, pos].T, lower=True, check_finite=False)
        lp = -0.5 * (int(pos.sum()) * _LOG_2PI + 2.0 * float(np.sum(np.log(np.diag(Lp))))
                     + np.einsum("ki,ki->i", z, z))
    if not pos.all():
        tol = 1e-12 * np.maximum(1.0, np.abs(x[:, ~pos]))
        lp = np.where(np.any(np.abs(d[:, ~pos]) > tol, axis=1), -np.inf, lp)
    return lp


def batch_log_density(x: np.ndarray, mean: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """log N(x_i; mean_i, L_i L_i^T) per row (N,), each row with its own mean and factor (one
    triangular solve per distinct factor: the episodes of one iteration share theirs)."""
    x, mean, factors = (np.asarray(a, dtype=float) for a in (x, mean, factors))
    out = np.empty(x.shape[0])
    for rows in same_rows(factors.reshape(factors.shape[0], -1)):
        out[rows] = log_density(x[rows], mean[rows], factors[rows[0]])
    return out


def same_rows(a: np.ndarray) -> list[np.ndarray]:
    """The indices of each group of equal rows of ``a`` (by their bytes), in order of first
    appearance: what np.unique(axis=0) finds, without sorting wide rows."""
    groups: dict[bytes, list[int]] = {}
    for i, row in enumerate(np.ascontiguousarray(a)):
        groups.setdefault(row.tobytes(), []).append(i)
    return [np.array(g) for g in groups.values()]


def kl_full(theta0: np.ndarray, L0: np.ndarray, theta1: np.ndarray, L1: np.ndarray) -> float:
    """KL(N(theta0, L0 L0^T) || N(theta1, L1 L1^T)) = 1/2 (|L1^-1 L0|_F^2 + |L1^-1 d|^2 - n
    + 2 sum log diag L1 - 2 sum log diag L0); point masses (L_kk = 0) as in
    :func:`mcem_ros.learning.trust.kl_diag`: the same ones and no move count 0, else inf."""
    L0, L1 = np.asarray(L0, dtype=float), np.asarray(L1, dtype=float)
    d = np.asarray(theta1, dtype=float) - np.asarray(theta0, dtype=float)
    p0, p1 = _positive(L0), _positive(L1)
    if np.any(p0 != p1) or np.any(d[~p0] != 0):
        return float("inf")
    A, B, dp = L0[np.ix_(p0, p0)], L1[np.ix_(p0, p0)], d[p0]
    M = solve_triangular(B, A, lower=True, check_finite=False)
    v = solve_triangular(B, dp, lower=True, check_finite=False)
    return float(0.5 * (np.sum(M * M) + v @ v - dp.size)
                 + np.sum(np.log(np.diag(B))) - np.sum(np.log(np.diag(A))))


def weighted_second_moment(et: np.ndarray, w: np.ndarray) -> np.ndarray:
    """C* = sum_i w_i et_i et_i^T / sum_i w_i of recentered eps~ (N, n) with weights w (N,)."""
    et, w = np.asarray(et, dtype=float), np.asarray(w, dtype=float)
    return (et * (w / w.sum())[:, None]).T @ et


def rank_mu_rate(mu_eff: float, n: int) -> float:
    """CMA-ES's rank-mu learning rate min(1, 2 (mu_eff - 2 + 1/mu_eff) / ((n + 2)^2 + mu_eff))."""
    return float(min(1.0, 2.0 * (mu_eff - 2.0 + 1.0 / mu_eff) / ((n + 2.0) ** 2 + mu_eff)))


def correlation(S: np.ndarray) -> np.ndarray:
    """The correlation matrix of covariance S; a parameter with no variance is uncorrelated
    (its row and column those of I)."""
    S = 0.5 * (S + S.T)
    s = np.sqrt(np.maximum(np.diag(S), 0.0))
    pos = s > 0
    R = np.eye(S.shape[0])
    sp = s[pos]
    R[np.ix_(pos, pos)] = S[np.ix_(pos, pos)] / np.outer(sp, sp)
    np.fill_diagonal(R, 1.0)
    return R


def cap_condition(R: np.ndarray, max_condition: float) -> np.ndarray:
    """R shrunk toward I, (1 - lam) R + lam I with the smallest lam in [0, 1] that makes its
    condition number <= ``max_condition`` (closed form from R's extreme eigenvalues; a
    correlation matrix stays one)."""
    ev = np.linalg.eigvalsh(R)
    lo, hi, k = float(ev[0]), float(ev[-1]), float(max_condition)
    if lo > 0 and hi <= k * lo:
        return R
    excess = hi - k * lo
    lam = min(1.0, excess / (excess + k - 1.0)) if k > 1 else 1.0
    lam = min(1.0, lam * (1.0 + 1e-9) + 1e-15)  # the cap holds after rounding too
    return (1.0 - lam) * R + lam * np.eye(R.shape[0])


def shape_factor(sigma: np.ndarray, R: np.ndarray) -> np.ndarray:
    """L = diag(sigma) chol(R): Sigma = D R D (a parameter with sigma_k = 0 gets a zero row and
    column)."""
    sigma = np.asarray(sigma, dtype=float)
    pos = sigma > 0
    C = np.zeros_like(R)
    C[np.ix_(pos, pos)] = np.linalg.cholesky(R[np.ix_(pos, pos)])
    return sigma[:, None] * C


def covariance_step(L_old: np.ndarray, et: np.ndarray, w: np.ndarray, sigma_new: np.ndarray | None,
                    rate: float = 0.0, max_condition: float = 1e4) -> np.ndarray:
    """The new factor from the old one, the episodes' recentered eps~ (N, n) and their E-step
    weights w (N,): Sigma_b = (1 - c) L_old L_old^T + c C*, c = ``rate`` (0: :func:`rank_mu_rate`
    of the weights), as D R D with R Sigma_b's correlation capped at ``max_condition`` and D
    = sqrt(diag Sigma_b), or diag(``sigma_new``) when given. No usable weight: Sigma_b = Sigma_old."""
    L_old, w = np.asarray(L_old, dtype=float), np.asarray(w, dtype=float)
    tot = float(w.sum()) if w.size else 0.0
    S_old = L_old @ L_old.T
    if np.isfinite(tot) and tot > 0:
        c = float(rate) if rate > 0 else rank_mu_rate(tot * tot / float(w @ w), L_old.shape[0])
        S = (1.0 - c) * S_old + c * weighted_second_moment(et, w)
    else:
        S = S_old
    R = correlation(S)
    if sigma_new is None:
        sigma_new = np.sqrt(np.maximum(np.diag(S), 0.0))
    zero = np.asarray(sigma_new) <= 0
    R[zero, :] = R[:, zero] = 0.0
    R[zero, zero] = 1.0
    return shape_factor(sigma_new, cap_condition(R, max_condition))


def interpolate_factor(L_old: np.ndarray, L_new: np.ndarray, sigma: np.ndarray, a: float,
                       correlations: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The factor at fraction ``a`` of a step from L_old to L_new with std ``sigma`` (the
    interpolated sqrt(diag)): correlation linear in a (a mix of correlations is one), exact at
    a = 0 and a = 1; ``correlations``: the two ends' correlation matrices, if computed already."""
    if a >= 1.0:
        return np.array(L_new, dtype=float)
    if a <= 0.0:
        return np.array(L_old, dtype=float)
    R0, R1 = correlations or (correlation(L_old @ L_old.T), correlation(L_new @ L_new.T))
    return shape_factor(sigma, (1.0 - a) * R0 + a * R1)


__all__ = ["COVARIANCES", "pack_factor", "unpack_factor", "factor_sigma", "condition", "log_density",
           "batch_log_density", "kl_full", "weighted_second_moment", "rank_mu_rate", "correlation",
           "cap_condition", "shape_factor", "covariance_step", "interpolate_factor"]
