"""Linear-Gaussian controller with state-dependent exploration (eq 17), one block per output.

Output j uses its own features phi_j(x) (observation entries, optionally a constant 1) and
weights theta_j: u_j = (theta_j + eps_j)^T phi_j(x), eps ~ N(0, diag(sigma^2)) fresh each step
(exploration 'step', eq 17) or drawn once per episode and held (exploration 'episode').
All operations are elementwise per row (no BLAS), so a batch of one equals a row of a batch.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from mcem_ros.core.checks import check_int
from mcem_ros.core.seeding import episode_streams
from mcem_ros.models.jit import ensure_compiled, kernel

_LOG_2PI = float(np.log(2.0 * np.pi))

#: 'step' = eps_t fresh every step (eq 17, the paper); 'episode' = one eps per episode, held;
#: 'mirrored' = held, in antithetic pairs: episode 2k + 1 runs -eps of episode 2k
EXPLORATION_MODES = ("step", "episode", "mirrored")
#: the modes that hold one eps for the whole episode (parameter-space exploration)
HELD_MODES = ("episode", "mirrored")


def check_exploration(mode: str, field: str = "exploration") -> str:
    """``mode`` if it is one of :data:`EXPLORATION_MODES`, else a ValueError naming ``field``."""
    if mode not in EXPLORATION_MODES:
        raise ValueError(f"{field} must be one of {list(EXPLORATION_MODES)}, got {mode!r}")
    return str(mode)


def draw_eps(rng: np.random.Generator, sigma: np.ndarray, steps: int | None = None,
             factor: np.ndarray | None = None) -> np.ndarray:
    """THE exploration draw: eps = N(0, 1) * sigma, one value per parameter, from ``rng``; with
    ``steps``, that many steps' eps (steps, n) in one call (the same values as one call each).
    With ``factor`` L (n, n; one eps, not per step): eps = L z from the same z, summed per row
    (L = diag(sigma) gives the diagonal draw bit for bit; :mod:`mcem_ros.learning.covariance`)."""
    sigma = np.asarray(sigma, dtype=float)
    shape = sigma.shape[-1] if steps is None else (int(steps), sigma.shape[-1])
    if factor is None:
        return rng.standard_normal(shape) * sigma
    if steps is not None:
        raise ValueError("draw_eps: a full-covariance factor is for eps held per episode, not per step")
    z = rng.standard_normal(shape)
    return np.sum(np.asarray(factor, dtype=float) * z[None, :], axis=1)


#: steps of 'step' exploration drawn at a time by :meth:`Exploration.next`
NEXT_AHEAD = 64


class Exploration:
    """The eps sequence of one episode, from its own policy stream (reproducible from
    (run_seed, episode_id)): a fresh :func:`draw_eps` per step ('step'), or one draw held for
    the whole episode ('episode'; 'mirrored' times ``sign``; with a covariance ``factor`` L,
    eps = L z). Batch rollouts and the
    step-by-step controller both use it (through :meth:`LinearGaussianPolicy.episode_exploration`)."""

    def __init__(self, rng: np.random.Generator, sigma: np.ndarray, mode: str = "step",
                 sign: float = 1.0, factor: np.ndarray | None = None) -> None:
        self.rng, self.sigma = rng, np.asarray(sigma, dtype=float)
        self.mode = check_exploration(mode)
        if factor is not None and self.mode not in HELD_MODES:
            raise ValueError(f"exploration {mode!r} keeps a diagonal sigma: a covariance factor "
                             f"needs one of {list(HELD_MODES)}")
        self.factor = factor
        self.sign = float(sign)
        self._held: np.ndarray | None = None
        self._ahead = np.zeros((0, self.sigma.shape[-1]))  #: 'step': drawn, not yet handed out
        self._pos = 0

    def next(self) -> np.ndarray:
        """eps_t of the next step ('step': drawn NEXT_AHEAD steps at a time, the same values)."""
        if self.mode in HELD_MODES:
            return self.block(1)[0]
        if self._pos == len(self._ahead):
            self._ahead, self._pos = draw_eps(self.rng, self.sigma, NEXT_AHEAD), 0
        self._pos += 1
        return self._ahead[self._pos - 1]

    def block(self, n_steps: int) -> np.ndarray:
        """eps of the next ``n_steps`` steps (n_steps, n_theta) in one draw: the same values, and
        the same stream afterwards, as ``n_steps`` calls of :meth:`next`."""
        if self.mode == "step":
            n = int(n_steps)
            have = self._ahead[self._pos:self._pos + n]
            self._pos += len(have)
            fresh = draw_eps(self.rng, self.sigma, n - len(have))
            return np.concatenate([have, fresh]) if len(have) else fresh
        if self._held is None:
            self._held = self.sign * draw_eps(self.rng, self.sigma, factor=self.factor)
        return np.repeat(self._held[None, :], int(n_steps), axis=0)


def saturation(u_low: npt.ArrayLike, u_high: npt.ArrayLike) -> Callable[[np.ndarray], np.ndarray]:
    """u -> u clipped to [u_low, u_high] (NaN stays NaN; the identity where unbounded)."""
    lo, hi = np.asarray(u_low, dtype=float), np.asarray(u_high, dtype=float)
    if np.all(lo == -np.inf) and np.all(hi == np.inf):
        return lambda u: u
    return lambda u: np.minimum(np.maximum(u, lo), hi)


@kernel
def _block_dot_rows(w, phi, starts, out):
    """out[i, j] = sum_k w[i or 0, k] phi[i, k] over block j = starts[j]..starts[j+1]-1, summed
    left to right: the same operations, in the same order, for every row."""
    n, one = phi.shape[0], w.shape[0] == 1
    for i in range(n):
        r = 0 if one else i
        for j in range(starts.shape[0] - 1):
            a, b = starts[j], starts[j + 1]
            acc = w[r, a] * phi[i, a]
            for k in range(a + 1, b):
                acc += w[r, k] * phi[i, k]
            out[i, j] = acc


def _writable_c(a: npt.ArrayLike) -> np.ndarray:
    """``a`` as a writable C-contiguous float64 array (the kernel's signature), copied if need be."""
    out = np.ascontiguousarray(a, dtype=float)
    return out if out.flags.writeable else out.copy()


ensure_compiled("policy", [(_block_dot_rows, "void(float64[:, ::1], float64[:, ::1], int64[::1], float64[:, ::1])")])


@dataclass(frozen=True)
class FeatureBlock:
    """phi_j(x) = [x[indices[0]], ..., x[indices[-1]]] (+ [1] if constant)."""

    indices: tuple[int, ...]
    constant: bool = False

    def __post_init__(self) -> None:
        idx = tuple(int(i) for i in self.indices)
        object.__setattr__(self, "indices", idx)
        if any(i < 0 for i in idx):
            raise ValueError(f"FeatureBlock.indices must be >= 0, got {idx}")
        if len(set(idx)) != len(idx):
            raise ValueError(f"FeatureBlock.indices must be distinct, got {idx}")
        if not idx and not self.constant:
            raise ValueError("FeatureBlock: needs at least one index or constant=True")

    @property
    def size(self) -> int:
        return len(self.indices) + int(self.constant)


class LinearGaussianPolicy:
    """u_j = (theta_j + eps_j)^T phi_j(x) for blocks j = 0..action_dim-1 (eq 17)."""

    def __init__(self, blocks: Sequence[FeatureBlock], obs_dim: int) -> None:
        check_int("LinearGaussianPolicy.obs_dim", obs_dim, 1)
        blocks = tuple(blocks)
        if not blocks:
            raise ValueError("LinearGaussianPolicy.blocks: need at least one FeatureBlock")
        for j, blk in enumerate(blocks):
            if not isinstance(blk, FeatureBlock):
                raise ValueError(f"LinearGaussianPolicy.blocks[{j}]: expected FeatureBlock, got {blk!r}")
            if any(i >= obs_dim for i in blk.indices):
                raise ValueError(
                    f"LinearGaussianPolicy.blocks[{j}].indices must be in [0, {obs_dim - 1}], "
                    f"got {blk.indices}"
                )
        self.blocks: tuple[FeatureBlock, ...] = blocks
        self.obs_dim = int(obs_dim)
        self.block_sizes: tuple[int, ...] = tuple(b.size for b in blocks)
        starts = np.concatenate([[0], np.cumsum(self.block_sizes)]).astype(np.int64)
        self._starts = np.ascontiguousarray(starts)
        self.block_slices: tuple[slice, ...] = tuple(
            slice(int(a), int(b)) for a, b in zip(starts[:-1], starts[1:])
        )
        self.n_theta = int(starts[-1])
        self.action_dim = len(blocks)
        # column j of phi is x[:, _src[j]], or 1 where _src[j] < 0
        src: list[int] = []
        for blk in blocks:
            src.extend(blk.indices)
            if blk.constant:
                src.append(-1)
        self._src = np.array(src, dtype=int)
        self._const = self._src < 0
        self._gather = np.where(self._const, 0, self._src)  #: the x column of each phi column
        self._has_const = bool(self._const.any())

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> LinearGaussianPolicy:
        """{'obs_dim': n, 'blocks': [{'indices': [...], 'constant': bool}, ...]}.

        Without 'blocks', one block over all observation entries and no constant.
        """
        if not isinstance(spec, dict) or "obs_dim" not in spec:
            raise ValueError(f"policy spec must be a dict with 'obs_dim', got {spec!r}")
        obs_dim = spec["obs_dim"]
        if isinstance(obs_dim, bool) or not isinstance(obs_dim, (int, np.integer)) or obs_dim < 1:
            raise ValueError(f"policy spec obs_dim must be an integer >= 1, got {obs_dim!r}")
        raw = spec.get("blocks")
        if raw is None:
            return cls([FeatureBlock(tuple(range(int(obs_dim))))], int(obs_dim))
        if not isinstance(raw, (list, tuple)):
            raise ValueError(f"policy spec 'blocks' must be a list, got {raw!r}")
        blocks = []
        for j, b in enumerate(raw):
            if not isinstance(b, dict) or "indices" not in b:
                raise ValueError(f"policy spec blocks[{j}] must be a dict with 'indices', got {b!r}")
            unknown = set(b) - {"indices", "constant"}
            if unknown:
                raise ValueError(f"policy spec blocks[{j}]: unknown keys {sorted(unknown)}")
            blocks.append(FeatureBlock(tuple(b["indices"]), bool(b.get("constant", False))))
        return cls(blocks, int(obs_dim))

    def to_spec(self) -> dict[str, Any]:
        return {"obs_dim": self.obs_dim,
                "blocks": [{"indices": list(b.indices), "constant": b.constant} for b in self.blocks]}

    # -- sampling and evaluation -------------------------------------------------------------
    def features(self, x: np.ndarray) -> np.ndarray:
        """phi (N, n_theta) of observations x (N, obs_dim)."""
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"features: x must have shape (N, {self.obs_dim}), got {x.shape}")
        phi = x[:, self._gather]
        if self._has_const:
            phi[:, self._const] = 1.0
        return phi

    def sample_eps(self, rng: np.random.Generator, sigma: np.ndarray) -> np.ndarray:
        """One step of exploration eps (n_theta,) = N(0, 1) * sigma from ``rng`` (:func:`draw_eps`)."""
        return draw_eps(rng, np.broadcast_to(np.asarray(sigma, dtype=float), (self.n_theta,)))

    def exploration(self, rng: np.random.Generator, sigma: np.ndarray, mode: str = "step",
                    sign: float = 1.0, factor: np.ndarray | None = None) -> Exploration:
        """The eps sequence of one episode drawn from ``rng`` (see :class:`Exploration`)."""
        if factor is not None and np.shape(factor) != (self.n_theta, self.n_theta):
            raise ValueError(f"covariance factor must have shape ({self.n_theta}, {self.n_theta}), "
                             f"got {np.shape(factor)}")
        return Exploration(rng, np.broadcast_to(np.asarray(sigma, dtype=float), (self.n_theta,)), mode,
                           sign, factor)

    def episode_exploration(self, run_seed: int, episode_id: int, sigma: np.ndarray,
                            mode: str = "step", factor: np.ndarray | None = None) -> Exploration:
        """THE eps sequence of episode ``episode_id`` of run ``run_seed``: from the episode's
        policy stream; 'mirrored': from the policy stream of its pair's first episode 2k, negated
        for episode 2k + 1 (each eps is still N(0, sigma^2), so importance weights hold); a
        ``factor`` L: eps ~ N(0, L L^T) from the same stream."""
        if check_exploration(mode) == "mirrored":
            first = int(episode_id) - int(episode_id) % 2
            return self.exploration(episode_streams(run_seed, first).policy, sigma, mode,
                                    -1.0 if int(episode_id) % 2 else 1.0, factor)
        return self.exploration(episode_streams(run_seed, episode_id).policy, sigma, mode, factor=factor)

    def _block_dot(self, w: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Per block sum_k w_k phi_k, summed left to right (N, action_dim); ``w`` is (n_theta,)
        for every row, or (N, n_theta)."""
        w2 = _writable_c(w).reshape(-1, self.n_theta)
        if np.ndim(w) > 2 or w2.shape[0] not in (1, phi.shape[0]):
            raise ValueError(f"weights must have shape ({self.n_theta},) or ({phi.shape[0]}, {self.n_theta}), "
                             f"got {np.shape(w)}")
        out = np.empty((phi.shape[0], self.action_dim))
        _block_dot_rows(w2, _writable_c(phi), self._starts, out)
        return out

    def action(self, theta: np.ndarray, eps: npt.ArrayLike, phi: np.ndarray) -> np.ndarray:
        """u_raw (N, action_dim): u_j = sum_k (theta + eps)_k phi_k over block j (eq 17)."""
        phi = self._check_phi(phi)
        w = np.asarray(theta, dtype=float) + np.asarray(eps, dtype=float)
        if w.shape[-1] != self.n_theta:
            raise ValueError(f"action: theta + eps must have length {self.n_theta}, got {w.shape}")
        return self._block_dot(w, phi)

    def mean_action(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """theta_j^T phi_j per block (N, action_dim)."""
        return self.action(theta, 0.0, phi)

    def action_variance(self, sigma: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Var(u_j | x) = sum_k sigma_k^2 phi_k^2 over block j (N, action_dim)."""
        phi = self._check_phi(phi)
        s2 = np.asarray(sigma, dtype=float) ** 2
        return self._block_dot(s2, phi * phi)

    def log_prob(self, theta: np.ndarray, sigma: np.ndarray, phi: np.ndarray,
                 u_raw: np.ndarray) -> np.ndarray:
        """log pi_theta(u_raw | x) (N,), u_j ~ N(theta_j^T phi_j, sum_k sigma_k^2 phi_k^2).

        A block with zero variance (phi_j = 0 or sigma_j = 0) is a point mass: it contributes 0
        when u_j equals its mean (to 1e-12 relative) and -inf otherwise.
        """
        phi = self._check_phi(phi)
        u_raw = np.asarray(u_raw, dtype=float)
        if u_raw.shape != (phi.shape[0], self.action_dim):
            raise ValueError(
                f"log_prob: u_raw must have shape ({phi.shape[0]}, {self.action_dim}), got {u_raw.shape}")
        mean = self.mean_action(theta, phi)
        var = self.action_variance(sigma, phi)
        resid = u_raw - mean
        pos = var > 0.0
        safe = np.where(pos, var, 1.0)
        lp = np.where(pos, -0.5 * (_LOG_2PI + np.log(safe) + resid * resid / safe), 0.0)
        tol = 1e-12 * np.maximum(1.0, np.abs(u_raw))
        lp = np.where(~pos & (np.abs(resid) > tol), -np.inf, lp)
        return lp.sum(axis=1)

    def _check_phi(self, phi: np.ndarray) -> np.ndarray:
        phi = np.asarray(phi, dtype=float)
        if phi.ndim != 2 or phi.shape[1] != self.n_theta:
            raise ValueError(f"phi must have shape (N, {self.n_theta}), got {phi.shape}")
        return phi

    def __repr__(self) -> str:
        return f"LinearGaussianPolicy(blocks={list(self.blocks)}, obs_dim={self.obs_dim})"
