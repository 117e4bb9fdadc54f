"""Augmented Random Search (Mania, Guy & Recht 2018) over the parameters of a linear policy:
the update of one iteration, the running moments of the observed states (V2) and their fold
into theta.

One iteration draws N directions delta_k ~ N(0, I), runs theta +- nu delta_k (2N episodes),
keeps the b directions with the largest max(r+_k, r-_k) (the "-t" variants; b = N keeps all)
and steps theta += alpha / (b sigma_R) sum_k (r+_k - r-_k) delta_k, sigma_R the std of the 2b
returns it used. V1 acts on the raw state; V2 on the state normalized by the running mean and
std of every state the ARS episodes have met so far, (x - mu) / s. With the experiment's linear
policy (u_j = theta_j^T phi_j(x), phi_j a subset of x plus a constant) the normalization is
folded into theta (:func:`fold_normalization`): the controller that runs is the policy's own,
with theta' = theta / s on the state columns and mu / s moved into the constant. ROS-free.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcem_ros.core.checks import check_int

#: ARS's variants: v1 (raw state), v2 (state normalized by its running mean and std)
ARS_VERSIONS = ("v1", "v2")
#: a state coordinate whose std is below this is not scaled (s = 1), e.g. one that never moves
MIN_STD = 1e-8


@dataclass(frozen=True)
class ArsSettings:
    """N directions per iteration, the top b kept, step alpha, noise nu, version v1 / v2."""

    directions: int
    top: int
    step: float
    noise: float
    version: str

    def __post_init__(self) -> None:
        check_int("ars_directions", self.directions, 1)
        check_int("ars_top", self.top, 1)
        if self.top > self.directions:
            raise ValueError(f"ars_top = {self.top}: must be in [1, ars_directions = {self.directions}]")
        for name, v in (("ars_step", self.step), ("ars_noise", self.noise)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: must be in (0, inf)")
        if self.version not in ARS_VERSIONS:
            raise ValueError(f"ars_version = {self.version!r}: must be one of {list(ARS_VERSIONS)}")


class RunningMoments:
    """Mean and std per coordinate of every state added so far (parallel merge of batches)."""

    def __init__(self, dim: int) -> None:
        self.count = 0
        self.mean = np.zeros(dim)
        self._m2 = np.zeros(dim)

    def add(self, x: np.ndarray) -> None:
        """Add the rows of ``x`` (n, dim)."""
        x = np.asarray(x, dtype=float)
        n = x.shape[0]
        if n == 0:
            return
        mean_b = x.mean(axis=0)
        m2_b = ((x - mean_b) ** 2).sum(axis=0)
        total = self.count + n
        d = mean_b - self.mean
        self.mean = self.mean + d * (n / total)
        self._m2 = self._m2 + m2_b + d * d * (self.count * n / total)
        self.count = total

    @property
    def std(self) -> np.ndarray:
        """The std per coordinate (1 before any state, and where it is below :data:`MIN_STD`)."""
        if self.count == 0:
            return np.ones_like(self.mean)
        s = np.sqrt(self._m2 / self.count)
        return np.where(s < MIN_STD, 1.0, s)


def theta_sources(policy) -> np.ndarray:
    """The state coordinate each theta entry of ``policy`` (a LinearGaussianPolicy) multiplies,
    -1 for a constant feature."""
    return np.array([i for blk in policy.blocks for i in (*blk.indices, *([-1] if blk.constant else []))],
                    dtype=int)


def check_foldable(policy) -> None:
    """V2 folds the state's mean into each output's constant: ValueError if one has none."""
    for j, blk in enumerate(policy.blocks):
        if not blk.constant:
            raise ValueError(f"ars_version = v2: output {j}'s features have no constant to carry the "
                             "state's mean; add 'const' to them or use ars_version v1")


def fold_normalization(policy, theta: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    """theta' (..., n_theta) with theta'^T phi(x) = theta^T phi((x - mean) / std) for every x, for
    ``theta`` (..., n_theta) of ``policy`` (every output with a constant: :func:`check_foldable`)
    acting on the normalized state."""
    theta = np.asarray(theta, dtype=float)
    src = theta_sources(policy)
    obs = src >= 0
    out = theta.copy()
    out[..., obs] = theta[..., obs] / std[src[obs]]
    for sl in policy.block_slices:
        cols = np.arange(sl.start, sl.stop)
        xs, const = cols[src[cols] >= 0], cols[src[cols] < 0]
        out[..., const[0]] = theta[..., const[0]] - (out[..., xs] * mean[src[xs]]).sum(axis=-1)
    return out


def ars_step(theta: np.ndarray, deltas: np.ndarray, r_plus: np.ndarray, r_minus: np.ndarray,
             settings: ArsSettings) -> tuple[np.ndarray, dict[str, float]]:
    """theta after one ARS update from the returns r+_k, r-_k of theta +- nu delta_k; and its
    figures (sigma_R, the step's norm). The top b directions by max(r+, r-), ties by index; no
    step when the 2b returns are all equal."""
    b = settings.top
    order = np.argsort(-np.maximum(r_plus, r_minus), kind="stable")[:b]
    used = np.concatenate([r_plus[order], r_minus[order]])
    sigma_r = float(np.std(used))
    if sigma_r <= 0.0:
        return np.asarray(theta, dtype=float).copy(), {"ars_sigma_r": 0.0, "ars_step_norm": 0.0}
    step = settings.step / (b * sigma_r) * ((r_plus[order] - r_minus[order]) @ deltas[order])
    return theta + step, {"ars_sigma_r": sigma_r, "ars_step_norm": float(np.linalg.norm(step))}
