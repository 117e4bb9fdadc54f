"""The helicopter's per-row numba kernels (step, observation, eq 31's reward) and the
physical constants they use (see mcem_ros.models.jit).

Every kernel and every helper or constant it uses lives in this file: numba freezes module
constants into the compiled code and keys a kernel's disk cache by its own source file, so an
edit here invalidates them all. :class:`mcem_ros.models.helicopter.Helicopter` calls them.
"""
from __future__ import annotations

import math

import numpy as np

from mcem_ros.models.jit import B1C, F1C, F2, F2C, kernel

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
#: the nine error components of eq 31 as observation indices:
#: x err, x-dot, pitch(qy), y err, y-dot, roll(qx), z err, z-dot, yaw(qz)
REWARD_INDICES = (3, 0, 10, 4, 1, 9, 5, 2, 11)
_REWARD_IDX = np.array(REWARD_INDICES, dtype=np.int64)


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
def step_rows(s, u, w, p, out, crashed):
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
def observe_rows(s, o):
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
def reward_exponents(x, e):
    """e[:, k] = -(x_j * x_j) of the k-th eq-31 error component j = REWARD_INDICES[k]."""
    n = x.shape[0]
    if x.shape[1] != 12 or e.shape[0] != n or e.shape[1] != 9:
        raise ValueError("helicopter reward: shapes")
    for i in range(n):
        for k in range(9):
            v = x[i, _REWARD_IDX[k]]
            e[i, k] = -(v * v)


@kernel
def row_sums(e, r):
    """r[i] = sum of e[i, :] added left to right (not numpy's pairwise order)."""
    for i in range(e.shape[0]):
        acc = 0.0
        for k in range(e.shape[1]):
            acc = acc + e[i, k]
        r[i] = acc


#: (kernel, signature) of each entry point, compiled by ensure_compiled
KERNELS = [(step_rows, f"void({F2}, {F2}, {F2}, {F1C}, {F2C}, {B1C})"),
           (observe_rows, f"void({F2}, {F2C})"),
           (reward_exponents, f"void({F2}, {F2C})"),
           (row_sums, f"void({F2C}, {F1C})")]
