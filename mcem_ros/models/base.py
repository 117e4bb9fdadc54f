"""The protocol every batch dynamics model implements (2-D MDP, helicopter, Robba)."""
from __future__ import annotations

from typing import Protocol, Tuple, runtime_checkable

import numpy as np


@runtime_checkable
class BatchModel(Protocol):
    """N independent systems stepped at once; all arrays have a leading batch axis N.

    Noise comes in as arguments (standard normal draws) so that the caller owns the random
    streams: ``reset(w0)`` with ``w0`` of shape (N, reset_noise_dim), ``step(s, u, w)`` with
    ``w`` of shape (N, noise_dim). Operations are elementwise per row (no BLAS reductions across
    the batch), so a batch of one gives bit-identical results to a row of a larger batch.
    """

    name: str
    obs_dim: int  #: length of observe(s) per system
    action_dim: int
    noise_dim: int  #: standard normals consumed per step per system
    reset_noise_dim: int  #: standard normals consumed by reset per system
    u_low: np.ndarray  #: (action_dim,) saturation limits
    u_high: np.ndarray
    dt: float  #: seconds per control step
    max_steps: int  #: task's own episode limit (steps); 0 = none

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Initial internal states s (N, state_dim) from reset noise w0 (N, reset_noise_dim)."""

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Advance one control step with saturated actions u (N, action_dim): (s', terminal (N,))."""

    def observe(self, s: np.ndarray) -> np.ndarray:
        """Observation x (N, obs_dim) the controller sees."""

    def reward(self, x: np.ndarray) -> np.ndarray:
        """Learning reward r(x) >= 0 of observations x (N, obs_dim): (N,)."""


def check_batch(name: str, a: np.ndarray, width: int) -> np.ndarray:
    """``a`` as float64 (N, width), or a ValueError naming ``name`` and the expected shape."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width:
        raise ValueError(f"{name} must have shape (N, {width}), got {a.shape}")
    return a
