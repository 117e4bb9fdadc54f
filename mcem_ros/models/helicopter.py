"""RL-Competition helicopter hover (Abbeel, Coates, Ng): the BatchModel and the competition's
controller; the per-row numba kernels and physical constants are in helicopter_kernels.

Internal state s (N, 19): NED velocity (0:3), NED position (3:6), body rates p, q, r (6:9),
attitude quaternion x, y, z, w (9:13), AR(1) noise n for (u, v, w, p, q, r) (13:19).
Observation x (N, 12), clipped: body-frame velocity u, v, w (0:3, +-5 m/s); position error in
the body frame (3:6, +-20 m); p, q, r (6:9, +-MAX_RATE); quaternion x, y, z (9:12, +-1).
Actions (N, 4) in [-1, 1]: a0 aileron, a1 elevator, a2 rudder, a3 collective.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from mcem_ros.models import helicopter_kernels as K
from mcem_ros.models.base import check_batch, exp_reward, run_step
from mcem_ros.models.helicopter_kernels import (  # noqa: F401 (re-export: the model's constants)
    DT,
    GRAVITY,
    MAX_POS,
    MAX_QUAT,
    MAX_RATE,
    MAX_STEPS,
    MAX_VEL,
    MIN_QW,
    NOISE_MULT,
    NOISE_STD,
    P_DRAG,
    P_U_COEFF,
    Q_DRAG,
    Q_U_COEFF,
    R_DRAG,
    R_U_COEFF,
    REWARD_INDICES,
    SUBSTEPS,
    TAIL_SIDE_THRUST,
    U_DRAG,
    V_DRAG,
    W_DRAG,
    W_U_COEFF,
)
from mcem_ros.models.jit import ensure_compiled

#: per-step native penalty of the worst state, multiplied by the remaining steps on a crash
CRASH_COST = 3 * MAX_POS ** 2 + 3 * MAX_RATE ** 2 + 3 * MAX_VEL ** 2 + (1.0 - MIN_QW ** 2)

#: the competition's hand-tuned controller weights (the paper's w of eqs 27-30, another order)
COMPETITION_W = np.array([0.0196, 0.7475, 0.0367, 0.0185, 0.7904, 0.0322,
                          0.1969, 0.0513, 0.1348, 0.02, 0.0, 0.23])

#: eqs 27-30 as LinearGaussianPolicy blocks, one per action in action order:
#: (observation indices, constant feature appended last). Signs are folded into theta.
HELI_BLOCKS: list[tuple[tuple[int, ...], bool]] = [
    ((4, 1, 9), True),   # a0 aileron    eq 28: y error, v (y-dot), qx (roll), trim
    ((3, 0, 10), True),  # a1 elevator   eq 27: x error, u (x-dot), qy (pitch), trim
    ((11,), False),      # a2 rudder     eq 30: qz (yaw)
    ((5, 2), True),      # a3 collective eq 29: z error, w (z-dot), trim
]



def competition_theta() -> np.ndarray:
    """theta (12,) for HELI_BLOCKS that reproduces the competition controller exactly."""
    w = COMPETITION_W
    return np.array([-w[0], -w[2], -w[1], w[9],    # aileron
                     -w[3], -w[5], w[4], w[10],    # elevator
                     -w[6],                        # rudder
                     w[7], w[8], w[11]])           # collective


def competition_action(obs: np.ndarray) -> np.ndarray:
    """The competition controller written out directly (N, 12) -> unclipped (N, 4)."""
    o = np.asarray(obs, dtype=np.float64)
    w = COMPETITION_W
    u = np.empty((o.shape[0], 4))
    u[:, 0] = -w[0] * o[:, 4] - w[2] * o[:, 1] - w[1] * o[:, 9] + w[9]
    u[:, 1] = -w[3] * o[:, 3] - w[5] * o[:, 0] + w[4] * o[:, 10] + w[10]
    u[:, 2] = -w[6] * o[:, 11]
    u[:, 3] = w[7] * o[:, 5] + w[8] * o[:, 2] + w[11]
    return u


class Helicopter:
    """The hover task: 10 Euler substeps of 0.01 s per 0.1 s control step, noise held per step.

    step() returns terminal only for a crash; the 6000-step limit is ``max_steps`` for the caller.
    """

    name = "helicopter"
    obs_dim = 12
    action_dim = 4
    noise_dim = 6
    reset_noise_dim = 0
    state_dim = 19
    dt = DT
    max_steps = MAX_STEPS
    terminal_reason = "crash"  #: step() is terminal only for a crash

    def __init__(self, noise: bool = True, wind: ArrayLike = (0.0, 0.0)) -> None:
        w = np.asarray(wind, dtype=np.float64)
        if w.shape != (2,) or not np.all(np.isfinite(w)):
            raise ValueError(f"wind must be two finite numbers (north, east) in m/s, got {w}")
        self.noise = bool(noise)
        self.wind = w
        self.u_low = -np.ones(4)
        self.u_high = np.ones(4)
        self._p = np.array([float(self.noise), w[0], w[1]])
        ensure_compiled("helicopter", K.KERNELS)

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Zero velocity, position, rates and noise; identity attitude q = (0, 0, 0, 1)."""
        w0 = check_batch("w0", w0, 0)
        s = np.zeros((w0.shape[0], self.state_dim))
        s[:, 12] = 1.0
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One control step; terminal (N,) marks a crash at any substep."""
        return run_step(K.step_rows, self._p, s, u, w, 19, 4, 6)

    def observe(self, s: np.ndarray) -> np.ndarray:
        """The 12 clipped observations (target = origin, so the position error is the position)."""
        s = check_batch("s", s, self.state_dim)
        o = np.empty((s.shape[0], 12))
        K.observe_rows(s, o)
        return o

    def reward(self, x: np.ndarray) -> np.ndarray:
        """eq 31: sum of exp(-e^2) over the nine error components REWARD_INDICES; in [0, 9]."""
        return exp_reward(x, 12, 9, K.reward_exponents, K.row_sums)

    @staticmethod
    def native_reward(s: np.ndarray, crashed: np.ndarray, t) -> np.ndarray:
        """The competition's (negative) reward of step t; on a crash the worst cost times (6000 - t)."""
        s = check_batch("s", s, Helicopter.state_dim)
        crashed = np.asarray(crashed, dtype=bool)
        t = np.asarray(t, dtype=np.float64)
        cost = np.zeros(s.shape[0])
        for j in range(12):  # velocity, position, rates, qx, qy, qz
            cost = cost + s[:, j] * s[:, j]
        crash_cost = CRASH_COST * (MAX_STEPS - t)
        return -np.where(crashed, crash_cost, cost)
