"""RL-Competition helicopter hover (Abbeel, Coates, Ng), batch rows compiled with numba.

Internal state s (N, 19): NED velocity (0:3), NED position (3:6), body rates p, q, r (6:9),
attitude quaternion x, y, z, w (9:13), AR(1) noise n for (u, v, w, p, q, r) (13:19).
Observation x (N, 12), clipped: body-frame velocity u, v, w (0:3, +-5 m/s); position error in
the body frame (3:6, +-20 m); p, q, r (6:9, +-MAX_RATE); quaternion x, y, z (9:12, +-1).
Actions (N, 4) in [-1, 1]: a0 aileron, a1 elevator, a2 rudder, a3 collective.
"""
from __future__ import annotations

import math
from typing import List, Tuple

import numpy as np
from numpy.typing import ArrayLike

from .base import check_batch, check_step
from .jit import B1C, F1C, F2, F2C, ensure_compiled, kernel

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


@kernel
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    """Hamilton product a * b of quaternions given as (x, y, z, w) components."""
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


@kernel
def _rotate(vx, vy, vz, qx, qy, qz, qw):
    """q v q* : a body-frame vector expressed in the world (NED) frame."""
    tx, ty, tz, tw = _qmul(qx, qy, qz, qw, vx, vy, vz, 0.0)
    rx, ry, rz, _ = _qmul(tx, ty, tz, tw, -qx, -qy, -qz, qw)
    return rx, ry, rz


@kernel
def _express_in_body(vx, vy, vz, qx, qy, qz, qw):
    """q* v q : a world (NED) vector expressed in the body frame."""
    return _rotate(vx, vy, vz, -qx, -qy, -qz, qw)


@kernel
def _axis_angle_quat(ax, ay, az):
    """Quaternion of the rotation vector (ax, ay, az); small angles use the first-order form."""
    angle = math.sqrt(ax * ax + ay * ay + az * az)
    if angle < 1e-4:
        hx, hy, hz = 0.5 * ax, 0.5 * ay, 0.5 * az
        return hx, hy, hz, math.sqrt(max(1.0 - (hx * hx + hy * hy + hz * hz), 0.0))
    sh = math.sin(0.5 * angle) / angle
    return ax * sh, ay * sh, az * sh, math.cos(0.5 * angle)


@kernel
def _clip(x, lo, hi):
    """np.clip of one value (NaN stays NaN)."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


#: rows stepped together, one variable per scratch row, so the compiler vectorizes across rows
_CHUNK = 64
#: scratch rows: state (0:19, as in s), saturated actions a0..a3 (19:23)
_A0 = 19


@kernel
def _step_rows(s, u, w, p, out, crashed):
    """One control step of every row; p = [noise on (1/0), wind north, wind east]."""
    n = s.shape[0]
    if (s.shape[1] != 19 or u.shape[1] != 4 or w.shape[1] != 6 or u.shape[0] != n
            or w.shape[0] != n or out.shape[0] != n or crashed.shape[0] != n):
        raise ValueError("helicopter step: shapes")
    noise, wn, we = p[0] != 0.0, p[1], p[2]
    h = DT / SUBSTEPS
    X = np.empty((_A0 + 4, _CHUNK))
    Q = np.empty((4, _CHUNK))  # rotation of one substep
    vn_, ve_, vd_, pn_, pe_, pd_ = X[0], X[1], X[2], X[3], X[4], X[5]
    pr_, qr_, rr_, qx_, qy_, qz_, qw_ = X[6], X[7], X[8], X[9], X[10], X[11], X[12]
    n0_, n1_, n2_, n3_, n4_, n5_ = X[13], X[14], X[15], X[16], X[17], X[18]
    a0_, a1_, a2_, a3_ = X[_A0], X[_A0 + 1], X[_A0 + 2], X[_A0 + 3]
    rx_, ry_, rz_, rw_ = Q[0], Q[1], Q[2], Q[3]
    for c0 in range(0, n, _CHUNK):
        m = min(_CHUNK, n - c0)
        for i in range(m):
            for j in range(13):
                X[j, i] = s[c0 + i, j]
            for k in range(6):  # AR(1) noise, drawn once per control step
                if noise:
                    X[13 + k, i] = (0.8 * s[c0 + i, 13 + k]
                                    + 0.2 * NOISE_MULT * NOISE_STD[k] * w[c0 + i, k])
                else:
                    X[13 + k, i] = 0.8 * s[c0 + i, 13 + k]
            for j in range(4):
                X[_A0 + j, i] = _clip(u[c0 + i, j], -1.0, 1.0)
            crashed[c0 + i] = False
        for _ in range(SUBSTEPS):
            for i in range(m):  # position, forces, velocity
                vn, ve, vd = vn_[i], ve_[i], vd_[i]
                qx, qy, qz, qw = qx_[i], qy_[i], qz_[i], qw_[i]
                pn_[i] = pn_[i] + h * vn
                pe_[i] = pe_[i] + h * ve
                pd_[i] = pd_[i] + h * vd
                bu, bv, bw = _express_in_body(vn, ve, vd, qx, qy, qz, qw)
                wu, wv, _ = _express_in_body(wn, we, 0.0, qx, qy, qz, qw)
                fu = -U_DRAG * (bu + wu) + n0_[i]
                fv = -V_DRAG * (bv + wv) + TAIL_SIDE_THRUST + n1_[i]
                fw = -W_DRAG * bw + W_U_COEFF * a3_[i] + n2_[i]
                fn, fe, fd = _rotate(fu, fv, fw, qx, qy, qz, qw)
                vn_[i] = vn + h * fn
                ve_[i] = ve + h * fe
                vd_[i] = vd + h * (fd + GRAVITY)
            for i in range(m):  # the substep's rotation (sin / cos: not vectorized)
                rx_[i], ry_[i], rz_[i], rw_[i] = _axis_angle_quat(h * pr_[i], h * qr_[i], h * rr_[i])
            for i in range(m):  # attitude, rates, crash
                qx, qy, qz, qw = _qmul(qx_[i], qy_[i], qz_[i], qw_[i], rx_[i], ry_[i], rz_[i], rw_[i])
                qx_[i], qy_[i], qz_[i], qw_[i] = qx, qy, qz, qw
                pr, qr, rr = pr_[i], qr_[i], rr_[i]
                p_dot = -P_DRAG * pr + P_U_COEFF * a0_[i] + n3_[i]
                q_dot = -Q_DRAG * qr + Q_U_COEFF * a1_[i] + n4_[i]
                r_dot = -R_DRAG * rr + R_U_COEFF * a2_[i] + n5_[i]
                pr = pr + h * p_dot
                qr = qr + h * q_dot
                rr = rr + h * r_dot
                pr_[i], qr_[i], rr_[i] = pr, qr, rr
                # the reference checks north and east position only, never down (its quirk)
                if (abs(vn_[i]) > MAX_VEL or abs(ve_[i]) > MAX_VEL or abs(vd_[i]) > MAX_VEL
                        or abs(pn_[i]) > MAX_POS or abs(pe_[i]) > MAX_POS
                        or abs(pr) > MAX_RATE or abs(qr) > MAX_RATE or abs(rr) > MAX_RATE
                        or abs(qw) < MIN_QW):
                    crashed[c0 + i] = True
        for i in range(m):
            for j in range(19):
                out[c0 + i, j] = X[j, i]


@kernel
def _observe_rows(s, o):
    """The 12 clipped observations of every row."""
    n = s.shape[0]
    if s.shape[1] != 19 or o.shape[0] != n:
        raise ValueError("helicopter observe: shapes")
    for i in range(n):
        qx, qy, qz, qw = s[i, 9], s[i, 10], s[i, 11], s[i, 12]
        bu, bv, bw = _express_in_body(s[i, 0], s[i, 1], s[i, 2], qx, qy, qz, qw)
        ex, ey, ez = _express_in_body(s[i, 3], s[i, 4], s[i, 5], qx, qy, qz, qw)
        o[i, 0] = _clip(bu, -MAX_VEL, MAX_VEL)
        o[i, 1] = _clip(bv, -MAX_VEL, MAX_VEL)
        o[i, 2] = _clip(bw, -MAX_VEL, MAX_VEL)
        o[i, 3] = _clip(ex, -MAX_POS, MAX_POS)
        o[i, 4] = _clip(ey, -MAX_POS, MAX_POS)
        o[i, 5] = _clip(ez, -MAX_POS, MAX_POS)
        for j in range(3):
            o[i, 6 + j] = _clip(s[i, 6 + j], -MAX_RATE, MAX_RATE)
            o[i, 9 + j] = _clip(s[i, 9 + j], -MAX_QUAT, MAX_QUAT)


@kernel
def _reward_exponents(x, e):
    """e[:, k] = -(x_j * x_j) of the k-th eq-31 error component j = REWARD_INDICES[k]."""
    n = x.shape[0]
    if x.shape[1] != 12 or e.shape[0] != n or e.shape[1] != 9:
        raise ValueError("helicopter reward: shapes")
    for i in range(n):
        for k in range(9):
            v = x[i, _REWARD_IDX[k]]
            e[i, k] = -(v * v)


@kernel
def _row_sums(e, r):
    """r[i] = sum of e[i, :] added left to right (not numpy's pairwise order)."""
    for i in range(e.shape[0]):
        acc = 0.0
        for k in range(e.shape[1]):
            acc = acc + e[i, k]
        r[i] = acc


_REWARD_IDX = np.array(REWARD_INDICES, dtype=np.int64)
_KERNELS = [(_step_rows, f"void({F2}, {F2}, {F2}, {F1C}, {F2C}, {B1C})"),
            (_observe_rows, f"void({F2}, {F2C})"),
            (_reward_exponents, f"void({F2}, {F2C})"),
            (_row_sums, f"void({F2C}, {F1C})")]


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
        ensure_compiled("helicopter", _KERNELS)

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Zero velocity, position, rates and noise; identity attitude q = (0, 0, 0, 1)."""
        w0 = check_batch("w0", w0, 0)
        s = np.zeros((w0.shape[0], self.state_dim))
        s[:, 12] = 1.0
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """One control step; terminal (N,) marks a crash at any substep."""
        try:
            n = s.shape[0]
            out, crashed = np.empty((n, 19)), np.empty(n, dtype=np.bool_)
            _step_rows(s, u, w, self._p, out, crashed)
        except (AttributeError, IndexError, TypeError, ValueError):
            s, u, w = check_step(s, u, w, 19, 4, 6)  # the clear error, or inputs converted
            n = s.shape[0]
            out, crashed = np.empty((n, 19)), np.empty(n, dtype=np.bool_)
            _step_rows(s, u, w, self._p, out, crashed)
        return out, crashed

    def observe(self, s: np.ndarray) -> np.ndarray:
        """The 12 clipped observations (target = origin, so the position error is the position)."""
        s = check_batch("s", s, self.state_dim)
        o = np.empty((s.shape[0], 12))
        _observe_rows(s, o)
        return o

    def reward(self, x: np.ndarray) -> np.ndarray:
        """eq 31: sum of exp(-e^2) over the nine error components REWARD_INDICES; in [0, 9]."""
        x = check_batch("x", x, 12)
        e = np.empty((x.shape[0], 9))
        _reward_exponents(x, e)
        np.exp(e, out=e)  # numpy's exp, as before (it may differ from libm's in the last bit)
        r = np.empty(x.shape[0])
        _row_sums(e, r)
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
