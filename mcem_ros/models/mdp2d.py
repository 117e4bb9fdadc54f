"""The paper's two-dimensional toy MDP (section 5, eqs 25-26), vectorized over a batch."""
from __future__ import annotations

from typing import Tuple

import numpy as np

from .base import check_batch


class MDP2D:
    """State x = [x1 position, x2 velocity]; the action u produces acceleration.

    The observation is the state itself; reward r = 1 if ||x|| <= goal_radius else 0 (rare event).
    """

    name = "mdp2d"
    obs_dim = 2
    action_dim = 1
    noise_dim = 2  #: kappa for x2 then kappa for x1
    reset_noise_dim = 1  #: start noise of x1
    dt = 1.0
    max_steps = 0

    def __init__(self, goal_terminates: bool = False, sigma_kappa: float = 0.02,
                 x1_start: float = 1.0, sigma_start: float = 0.001,
                 goal_radius: float = 0.1) -> None:
        for field, value in (("sigma_kappa", sigma_kappa), ("sigma_start", sigma_start)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"{field} must be finite and >= 0, got {value}")
        if not (np.isfinite(goal_radius) and goal_radius > 0.0):
            raise ValueError(f"goal_radius must be finite and > 0, got {goal_radius}")
        if not np.isfinite(x1_start):
            raise ValueError(f"x1_start must be finite, got {x1_start}")
        self.goal_terminates = bool(goal_terminates)
        self.sigma_kappa = float(sigma_kappa)
        self.x1_start = float(x1_start)
        self.sigma_start = float(sigma_start)
        self.goal_radius = float(goal_radius)
        self.state_dim = 2
        self.u_low = np.array([-np.inf])
        self.u_high = np.array([np.inf])

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """x1 = x1_start + N(0, sigma_start^2), x2 = 0."""
        w0 = check_batch("w0", w0, self.reset_noise_dim)
        s = np.zeros((w0.shape[0], 2))
        s[:, 0] = self.x1_start + self.sigma_start * w0[:, 0]
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """One transition; terminal only if goal_terminates and the new state is in the goal."""
        s = check_batch("s", s, 2)
        u = check_batch("u", u, 1)
        w = check_batch("w", w, 2)
        if not (u.shape[0] == w.shape[0] == s.shape[0]):
            raise ValueError(f"s, u, w must share N, got {s.shape[0]}, {u.shape[0]}, {w.shape[0]}")
        x1, x2 = s[:, 0], s[:, 1]
        with np.errstate(over="ignore"):
            sig = 1.0 / (1.0 + np.exp(-u[:, 0]))
        x2n = x2 + sig - 0.5 + self.sigma_kappa * w[:, 0]  # eq 25
        x1n = x1 - 0.1 * x2n + self.sigma_kappa * w[:, 1]  # eq 26
        sn = np.empty_like(s)
        sn[:, 0] = x1n
        sn[:, 1] = x2n
        if self.goal_terminates:
            terminal = self._in_goal(sn)
        else:
            terminal = np.zeros(s.shape[0], dtype=bool)
        return sn, terminal

    def observe(self, s: np.ndarray) -> np.ndarray:
        """The controller sees the full state."""
        return check_batch("s", s, 2).copy()

    def _in_goal(self, x: np.ndarray) -> np.ndarray:
        return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1]) <= self.goal_radius

    def reward(self, x: np.ndarray) -> np.ndarray:
        """r = 1 if ||x|| <= 0.1 else 0."""
        x = check_batch("x", x, 2)
        return self._in_goal(x).astype(np.float64)
