"""The paper's two-dimensional toy MDP (section 5, eqs 25-26), batch rows compiled with numba."""
from __future__ import annotations

import math

import numpy as np

from mcem_ros.models.base import check_batch, run_step
from mcem_ros.models.jit import B1C, F1C, F2, F2C, ensure_compiled, kernel


@kernel
def _step_rows(s, u, w, p, sn, terminal):
    """eqs 25-26 per row; p = [sigma_kappa, goal_radius, goal_terminates]; fills sn, terminal."""
    n = s.shape[0]
    if (s.shape[1] != 2 or u.shape[1] != 1 or w.shape[1] != 2 or u.shape[0] != n
            or w.shape[0] != n or sn.shape[0] != n or terminal.shape[0] != n):
        raise ValueError("mdp2d step: shapes")
    sigma_kappa, goal_radius, goal_terminates = p[0], p[1], p[2] != 0.0
    for i in range(n):
        sig = 1.0 / (1.0 + math.exp(-u[i, 0]))
        x2n = s[i, 1] + sig - 0.5 + sigma_kappa * w[i, 0]  # eq 25
        x1n = s[i, 0] - 0.1 * x2n + sigma_kappa * w[i, 1]  # eq 26
        sn[i, 0] = x1n
        sn[i, 1] = x2n
        terminal[i] = goal_terminates and math.sqrt(x1n * x1n + x2n * x2n) <= goal_radius


@kernel
def _reward_rows(x, goal_radius, r):
    """r = 1 where ||x|| <= goal_radius, else 0."""
    n = x.shape[0]
    if x.shape[1] != 2 or r.shape[0] != n:
        raise ValueError("mdp2d reward: shapes")
    for i in range(n):
        r[i] = 1.0 if math.sqrt(x[i, 0] * x[i, 0] + x[i, 1] * x[i, 1]) <= goal_radius else 0.0


_KERNELS = [(_step_rows, f"void({F2}, {F2}, {F2}, {F1C}, {F2C}, {B1C})"),
            (_reward_rows, f"void({F2}, float64, {F1C})")]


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
    terminal_reason = "goal"  #: step() is terminal only in the goal (with goal_terminates)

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
        self._p = np.array([self.sigma_kappa, self.goal_radius, float(self.goal_terminates)])
        ensure_compiled("mdp2d", _KERNELS)

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """x1 = x1_start + N(0, sigma_start^2), x2 = 0."""
        w0 = check_batch("w0", w0, self.reset_noise_dim)
        s = np.zeros((w0.shape[0], 2))
        s[:, 0] = self.x1_start + self.sigma_start * w0[:, 0]
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One transition; terminal only if goal_terminates and the new state is in the goal."""
        return run_step(_step_rows, self._p, s, u, w, 2, 1, 2)

    def observe(self, s: np.ndarray) -> np.ndarray:
        """The controller sees the full state."""
        return check_batch("s", s, 2).copy()

    def reward(self, x: np.ndarray) -> np.ndarray:
        """r = 1 if ||x|| <= 0.1 else 0."""
        x = check_batch("x", x, 2)
        r = np.empty(x.shape[0])
        _reward_rows(x, self.goal_radius, r)
        return r
