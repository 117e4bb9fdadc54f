"""RL-Competition helicopter hover (Abbeel, Coates, Ng), vectorized over a batch.

Internal state s (N, 19): NED velocity (0:3), NED position (3:6), body rates p, q, r (6:9),
attitude quaternion x, y, z, w (9:13), AR(1) noise n for (u, v, w, p, q, r) (13:19).
Observation x (N, 12), clipped: body-frame velocity u, v, w (0:3, +-5 m/s); position error in
the body frame (3:6, +-20 m); p, q, r (6:9, +-MAX_RATE); quaternion x, y, z (9:12, +-1).
Actions (N, 4) in [-1, 1]: a0 aileron, a1 elevator, a2 rudder, a3 collective.
"""
from __future__ import annotations

from typing import List, Sequence, Tuple

import numpy as np

from .base import check_batch

DT = 0.1  #: seconds per control step
SUBSTEPS = 10  #: Euler substeps per control step
MAX_STEPS = 6000
MAX_VEL = 5.0
MAX_POS = 20.0
MAX_RATE = 2 * 3.1415 * 2  # the reference's value of 4*pi
MAX_QUAT = 1.0
MIN_QW = float(np.cos(15.0 * np.pi / 180.0))
NOISE_STD = np.array([0.1941, 0.2975, 0.6058, 0.1508, 0.2492, 0.0734])  # (u, v, w, p, q, r)
NOISE_MULT = 2.0
U_DRAG, V_DRAG, W_DRAG = 0.18, 0.43, 0.49
TAIL_SIDE_THRUST = -0.54
W_U_COEFF = -42.15
P_DRAG, Q_DRAG, R_DRAG = 12.78, 10.12, 8.16
P_U_COEFF, Q_U_COEFF, R_U_COEFF = 33.04, -33.32, 70.54
GRAVITY = 9.81
#: per-step native penalty of the worst state, multiplied by the remaining steps on a crash
CRASH_COST = 3 * MAX_POS ** 2 + 3 * MAX_RATE ** 2 + 3 * MAX_VEL ** 2 + (1.0 - MIN_QW ** 2)

#: the competition's hand-tuned controller weights (the paper's w of eqs 27-30, another order)
COMPETITION_W = np.array([0.0196, 0.7475, 0.0367, 0.0185, 0.7904, 0.0322,
                          0.1969, 0.0513, 0.1348, 0.02, 0.0, 0.23])

#: eqs 27-30 as LinearGaussianPolicy blocks, one per action in action order:
#: (observation indices, constant feature appended last). Signs are folded into theta.
HELI_BLOCKS: List[Tuple[Tuple[int, ...], bool]] = [
    ((4, 1, 9), True),   # a0 aileron    eq 28: y error, v (y-dot), qx (roll), trim
    ((3, 0, 10), True),  # a1 elevator   eq 27: x error, u (x-dot), qy (pitch), trim
    ((11,), False),      # a2 rudder     eq 30: qz (yaw)
    ((5, 2), True),      # a3 collective eq 29: z error, w (z-dot), trim
]

#: the nine error components of eq 31 as observation indices:
#: x err, x-dot, pitch(qy), y err, y-dot, roll(qx), z err, z-dot, yaw(qz)
REWARD_INDICES = (3, 0, 10, 4, 1, 9, 5, 2, 11)

_OBS_LIMITS = np.array([MAX_VEL] * 3 + [MAX_POS] * 3 + [MAX_RATE] * 3 + [MAX_QUAT] * 3)


def competition_theta() -> np.ndarray:
    """theta (12,) for HELI_BLOCKS that reproduces the competition controller exactly."""
    w = COMPETITION_W
    return np.array([-w[0], -w[2], -w[1], w[9],    # aileron
                     -w[3], -w[5], w[4], w[10],    # elevator
                     -w[6],                        # rudder
                     w[7], w[8], w[11]])           # collective


def competition_feature_blocks() -> list:
    """HELI_BLOCKS as mcem_ros.policy.FeatureBlock objects."""
    from mcem_ros.policy import FeatureBlock  # imported here: the policy core is separate
    return [FeatureBlock(indices=idx, constant=const) for idx, const in HELI_BLOCKS]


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


def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    """Hamilton product a * b of quaternions given as (x, y, z, w) component arrays."""
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _rotate(vx, vy, vz, qx, qy, qz, qw):
    """q v q* : a body-frame vector expressed in the world (NED) frame."""
    tx, ty, tz, tw = _qmul(qx, qy, qz, qw, vx, vy, vz, 0.0)
    rx, ry, rz, _ = _qmul(tx, ty, tz, tw, -qx, -qy, -qz, qw)
    return rx, ry, rz


def _express_in_body(vx, vy, vz, qx, qy, qz, qw):
    """q* v q : a world (NED) vector expressed in the body frame."""
    return _rotate(vx, vy, vz, -qx, -qy, -qz, qw)


def _axis_angle_quat(ax, ay, az):
    """Quaternion of the rotation vector (ax, ay, az); small angles use the first-order form."""
    angle = np.sqrt(ax * ax + ay * ay + az * az)
    small = angle < 1e-4
    safe = np.where(small, 1.0, angle)
    sh = np.sin(0.5 * safe) / safe
    hx = np.where(small, 0.5 * ax, ax * sh)
    hy = np.where(small, 0.5 * ay, ay * sh)
    hz = np.where(small, 0.5 * az, az * sh)
    hw = np.where(small, np.sqrt(np.maximum(1.0 - (hx * hx + hy * hy + hz * hz), 0.0)),
                  np.cos(0.5 * safe))
    return hx, hy, hz, hw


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

    def __init__(self, noise: bool = True, wind: Sequence[float] = (0.0, 0.0)) -> None:
        wind = np.asarray(wind, dtype=np.float64)
        if wind.shape != (2,) or not np.all(np.isfinite(wind)):
            raise ValueError(f"wind must be two finite numbers (north, east) in m/s, got {wind}")
        self.noise = bool(noise)
        self.wind = wind
        self.u_low = -np.ones(4)
        self.u_high = np.ones(4)

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Zero velocity, position, rates and noise; identity attitude q = (0, 0, 0, 1)."""
        w0 = check_batch("w0", w0, 0)
        s = np.zeros((w0.shape[0], self.state_dim))
        s[:, 12] = 1.0
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """One control step; terminal (N,) marks a crash at any substep."""
        s = check_batch("s", s, self.state_dim)
        u = check_batch("u", u, 4)
        w = check_batch("w", w, 6)
        if not (u.shape[0] == w.shape[0] == s.shape[0]):
            raise ValueError(f"s, u, w must share N, got {s.shape[0]}, {u.shape[0]}, {w.shape[0]}")
        a = np.clip(u, -1.0, 1.0)
        a0, a1, a2, a3 = (np.ascontiguousarray(a[:, j]) for j in range(4))
        c = [np.ascontiguousarray(s[:, j]) for j in range(self.state_dim)]
        vn, ve, vd, pn, pe, pd, p, q, r, qx, qy, qz, qw = c[:13]
        n = c[13:19]
        if self.noise:  # AR(1) noise, drawn once per control step
            n = [0.8 * n[i] + 0.2 * NOISE_MULT * NOISE_STD[i] * w[:, i] for i in range(6)]
        else:
            n = [0.8 * n[i] for i in range(6)]
        wn, we = self.wind
        h = DT / SUBSTEPS
        crashed = np.zeros(s.shape[0], dtype=bool)
        for _ in range(SUBSTEPS):
            pn = pn + h * vn
            pe = pe + h * ve
            pd = pd + h * vd
            bu, bv, bw = _express_in_body(vn, ve, vd, qx, qy, qz, qw)
            wu, wv, _ = _express_in_body(wn, we, 0.0, qx, qy, qz, qw)
            fu = -U_DRAG * (bu + wu) + n[0]
            fv = -V_DRAG * (bv + wv) + TAIL_SIDE_THRUST + n[1]
            fw = -W_DRAG * bw + W_U_COEFF * a3 + n[2]
            fn, fe, fd = _rotate(fu, fv, fw, qx, qy, qz, qw)
            vn = vn + h * fn
            ve = ve + h * fe
            vd = vd + h * (fd + GRAVITY)
            rx, ry, rz, rw = _axis_angle_quat(h * p, h * q, h * r)
            qx, qy, qz, qw = _qmul(qx, qy, qz, qw, rx, ry, rz, rw)
            p_dot = -P_DRAG * p + P_U_COEFF * a0 + n[3]
            q_dot = -Q_DRAG * q + Q_U_COEFF * a1 + n[4]
            r_dot = -R_DRAG * r + R_U_COEFF * a2 + n[5]
            p = p + h * p_dot
            q = q + h * q_dot
            r = r + h * r_dot
            crashed |= self._crashed(vn, ve, vd, pn, pe, p, q, r, qw)
        out = np.empty_like(s)
        for j, col in enumerate((vn, ve, vd, pn, pe, pd, p, q, r, qx, qy, qz, qw, *n)):
            out[:, j] = col
        return out, crashed

    @staticmethod
    def _crashed(vn, ve, vd, pn, pe, p, q, r, qw) -> np.ndarray:
        # the reference checks north and east position only, never down (its known quirk)
        return ((np.abs(vn) > MAX_VEL) | (np.abs(ve) > MAX_VEL) | (np.abs(vd) > MAX_VEL)
                | (np.abs(pn) > MAX_POS) | (np.abs(pe) > MAX_POS)
                | (np.abs(p) > MAX_RATE) | (np.abs(q) > MAX_RATE) | (np.abs(r) > MAX_RATE)
                | (np.abs(qw) < MIN_QW))

    def observe(self, s: np.ndarray) -> np.ndarray:
        """The 12 clipped observations (target = origin, so the position error is the position)."""
        s = check_batch("s", s, self.state_dim)
        c = [np.ascontiguousarray(s[:, j]) for j in range(13)]
        qx, qy, qz, qw = c[9:13]
        o = np.empty((s.shape[0], 12))
        for j, col in enumerate(_express_in_body(c[0], c[1], c[2], qx, qy, qz, qw)):
            o[:, j] = col
        for j, col in enumerate(_express_in_body(c[3], c[4], c[5], qx, qy, qz, qw)):
            o[:, 3 + j] = col
        for j in range(3):
            o[:, 6 + j] = c[6 + j]
            o[:, 9 + j] = c[9 + j]
        return np.clip(o, -_OBS_LIMITS, _OBS_LIMITS)

    def reward(self, x: np.ndarray) -> np.ndarray:
        """eq 31: sum of exp(-e^2) over the nine error components REWARD_INDICES; in [0, 9]."""
        x = check_batch("x", x, 12)
        r = np.zeros(x.shape[0])
        for j in REWARD_INDICES:
            e = x[:, j]
            r = r + np.exp(-(e * e))
        return r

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
