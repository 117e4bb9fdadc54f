"""Robba's per-row numba kernels: the NXTway-GS accelerations, the RK4 step with the start
kick, the observation and eq 32's reward (see mcem_ros.models.jit).

Every kernel and every helper or constant it uses lives in this file: numba keys a kernel's
disk cache by its own source file, so an edit here invalidates them all. The model's numbers
come in as the constants vector c (indices below), filled by :class:`mcem_ros.models.robba.Robba`.
"""
from __future__ import annotations

import math

import numpy as np

from mcem_ros.models.jit import B1C, F1C, F2, F2C, kernel

DEG = 180.0 / np.pi

#: indices into the constants vector c of the kernels (Robba._c)
(ALPHA, BETA, FW, MLR, JM2, E11, E22, MGL,
 KICK_V, MAX_V, V_NOISE, DT, LIM, NSUB) = range(14)
N_CONSTANTS = 14


@kernel
def _accel_cs(th_d, psi_d, v, cs, sn, a, b, fw, mlr, jm2, e11, e22, mgl):
    """(theta-ddot, psi-ddot) of the two NXTway-GS equations for equal voltages v, given
    cs = cos(psi), sn = sin(psi) and the constants of the model."""
    e12 = mlr * cs - jm2
    r1 = 2 * a * v - 2 * (b + fw) * th_d + 2 * b * psi_d + mlr * psi_d * psi_d * sn
    r2 = -2 * a * v + 2 * b * th_d - 2 * b * psi_d + mgl * sn
    det = e11 * e22 - e12 * e12
    return (e22 * r1 - e12 * r2) / det, (e11 * r2 - e12 * r1) / det


@kernel
def accel_rows(th_d, psi, psi_d, v, c, tdd, pdd):
    """Accelerations of every element of the 1-D arrays th_d, psi, psi_d, v."""
    n = th_d.shape[0]
    if psi.shape[0] != n or psi_d.shape[0] != n or v.shape[0] != n:
        raise ValueError("robba accelerations: shapes")
    a, b, fw = c[ALPHA], c[BETA], c[FW]
    mlr, jm2, e11, e22, mgl = c[MLR], c[JM2], c[E11], c[E22], c[MGL]
    for i in range(n):
        tdd[i], pdd[i] = _accel_cs(th_d[i], psi_d[i], v[i], math.cos(psi[i]), math.sin(psi[i]),
                                   a, b, fw, mlr, jm2, e11, e22, mgl)


@kernel
def _cos_sin(x, cs, sn, m):
    """cs[:m], sn[:m] = cos(x[:m]), sin(x[:m])."""
    for i in range(m):
        cs[i] = math.cos(x[i])
        sn[i] = math.sin(x[i])


@kernel
def _mid_stage(th_d, psi_d, psi, v, cs, sn, ka, kb, h, h_arg, a, b, fw, mlr, jm2, e11, e22, mgl):
    """A middle RK4 stage (k2 or k3) of one row from the previous stage's (ka, kb), with cs, sn
    of this stage's angle: (theta-ddot, psi-ddot, the next stage's angle psi + h_arg (...))."""
    tdd, pdd = _accel_cs(th_d + 0.5 * h * ka, psi_d + 0.5 * h * kb, v, cs, sn, a, b, fw, mlr, jm2,
                         e11, e22, mgl)
    return tdd, pdd, psi + h_arg * (psi_d + 0.5 * h * kb)


#: rows stepped together, one variable per scratch row, so the compiler vectorizes across rows
_CHUNK = 64


@kernel
def step_rows(s, u, w, c, out, fell):
    """Hold voltage u (+ noise) for dt on every row: RK4 substeps, kick voltage while kick > 0."""
    n = s.shape[0]
    if (s.shape[1] != 5 or u.shape[1] != 1 or w.shape[1] != 1 or u.shape[0] != n
            or w.shape[0] != n or out.shape[0] != n or fell.shape[0] != n):
        raise ValueError("robba step: shapes")
    a, b, fw = c[ALPHA], c[BETA], c[FW]
    mlr, jm2, e11, e22, mgl = c[MLR], c[JM2], c[E11], c[E22], c[MGL]
    max_v, kick_v, lim, v_noise = c[MAX_V], c[KICK_V], c[LIM], c[V_NOISE]
    n_sub = int(c[NSUB])
    h = c[DT] / n_sub
    X = np.empty((16, _CHUNK))
    th_, psi_, thd_, psid_, kick_, vfree_, v_ = X[0], X[1], X[2], X[3], X[4], X[5], X[6]
    k1a_, k1b_, k2a_, k2b_, k3a_, k3b_ = X[7], X[8], X[9], X[10], X[11], X[12]
    arg_, cs_, sn_ = X[13], X[14], X[15]  # argument of cos / sin at the next RK4 stage
    for c0 in range(0, n, _CHUNK):
        m = min(_CHUNK, n - c0)
        for i in range(m):
            vf = u[c0 + i, 0]
            if vf < -max_v:  # np.clip (NaN stays NaN)
                vf = -max_v
            elif vf > max_v:
                vf = max_v
            vfree_[i] = vf + v_noise * w[c0 + i, 0]
            th_[i], psi_[i], thd_[i], psid_[i] = s[c0 + i, 0], s[c0 + i, 1], s[c0 + i, 2], s[c0 + i, 3]
            kick_[i] = s[c0 + i, 4]
            fell[c0 + i] = False
        for _ in range(n_sub):
            for i in range(m):
                kick = kick_[i]
                v_[i] = kick_v if kick > 1e-12 else vfree_[i]
                kick = kick - h
                if not (kick >= 0.0 or kick != kick):  # np.maximum(kick - h, 0.0)
                    kick = 0.0
                kick_[i] = kick
            _cos_sin(psi_, cs_, sn_, m)
            for i in range(m):
                th_d, psi_d = thd_[i], psid_[i]
                k1a, k1b = _accel_cs(th_d, psi_d, v_[i], cs_[i], sn_[i], a, b, fw, mlr, jm2, e11,
                                     e22, mgl)
                k1a_[i], k1b_[i] = k1a, k1b
                arg_[i] = psi_[i] + 0.5 * h * psi_d
            _cos_sin(arg_, cs_, sn_, m)
            for i in range(m):  # k2 from k1; arg_ = the angle of k3's stage
                k2a_[i], k2b_[i], arg_[i] = _mid_stage(
                    thd_[i], psid_[i], psi_[i], v_[i], cs_[i], sn_[i], k1a_[i], k1b_[i], h, 0.5 * h,
                    a, b, fw, mlr, jm2, e11, e22, mgl)
            _cos_sin(arg_, cs_, sn_, m)
            for i in range(m):  # k3 from k2; arg_ = the angle of k4's stage
                k3a_[i], k3b_[i], arg_[i] = _mid_stage(
                    thd_[i], psid_[i], psi_[i], v_[i], cs_[i], sn_[i], k2a_[i], k2b_[i], h, h,
                    a, b, fw, mlr, jm2, e11, e22, mgl)
            _cos_sin(arg_, cs_, sn_, m)
            for i in range(m):
                th_d, psi_d = thd_[i], psid_[i]
                k1a, k1b, k2a, k2b, k3a, k3b = k1a_[i], k1b_[i], k2a_[i], k2b_[i], k3a_[i], k3b_[i]
                k4a, k4b = _accel_cs(th_d + h * k3a, psi_d + h * k3b, v_[i], cs_[i], sn_[i],
                                     a, b, fw, mlr, jm2, e11, e22, mgl)
                th_[i] = th_[i] + h * (th_d + h / 6 * (k1a + k2a + k3a))
                psi = psi_[i] + h * (psi_d + h / 6 * (k1b + k2b + k3b))
                psi_[i] = psi
                thd_[i] = th_d + h / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
                psid_[i] = psi_d + h / 6 * (k1b + 2 * k2b + 2 * k3b + k4b)
                if abs(psi) > lim:
                    fell[c0 + i] = True
        for i in range(m):
            out[c0 + i, 0], out[c0 + i, 1], out[c0 + i, 2] = th_[i], psi_[i], thd_[i]
            out[c0 + i, 3], out[c0 + i, 4] = psid_[i], kick_[i]


@kernel
def observe_rows(s, wheel_radius, x):
    """x = [tilt (deg), tilt rate (deg/s), R theta-dot (m/s), R theta (m)] of every row."""
    n = s.shape[0]
    if s.shape[1] != 5 or x.shape[0] != n:
        raise ValueError("robba observe: shapes")
    for i in range(n):
        x[i, 0] = s[i, 1] * DEG
        x[i, 1] = s[i, 3] * DEG
        x[i, 2] = wheel_radius * s[i, 2]
        x[i, 3] = wheel_radius * s[i, 0]


@kernel
def reward_exponents(x, e):
    """e = [-(x1 * x1), -(x3 * x3)] of every row (eq 32 before the exponential)."""
    n = x.shape[0]
    if x.shape[1] != 4 or e.shape[0] != n:
        raise ValueError("robba reward: shapes")
    for i in range(n):
        e[i, 0] = -(x[i, 0] * x[i, 0])
        e[i, 1] = -(x[i, 2] * x[i, 2])


@kernel
def reward_combine(e, r):
    """eq 32 from the exponentials: r = exp(-x1^2)/2 + exp(-x3^2)/2."""
    for i in range(e.shape[0]):
        r[i] = 0.5 * e[i, 0] + 0.5 * e[i, 1]


#: (kernel, signature) of each entry point, compiled by ensure_compiled
KERNELS = [(step_rows, f"void({F2}, {F2}, {F2}, {F1C}, {F2C}, {B1C})"),
           (accel_rows, f"void(float64[:], float64[:], float64[:], float64[:], {F1C}, {F1C}, {F1C})"),
           (observe_rows, f"void({F2}, float64, {F2C})"),
           (reward_exponents, f"void({F2}, {F2C})"),
           (reward_combine, f"void({F2C}, {F1C})")]
