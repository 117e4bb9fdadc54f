"""The models' former pure-numpy step / observe / reward, kept as the reference of their kernels.

Used by test_model_kernels.py (the kernels must reproduce these bit for bit) and by
bench/bench_models.py (old-vs-new throughput in one run). Parameters and validation come from
the real models; only the numerics are the former numpy code, column by column.
"""
from __future__ import annotations

import math
from typing import Callable, Tuple

import numpy as np

from mcem_ros.models.base import check_batch, check_step
from mcem_ros.models.helicopter import (DT, GRAVITY, MAX_POS, MAX_QUAT, MAX_RATE, MAX_VEL,
                                        MIN_QW, NOISE_MULT, NOISE_STD, P_DRAG, P_U_COEFF, Q_DRAG,
                                        Q_U_COEFF, R_DRAG, R_U_COEFF, REWARD_INDICES, SUBSTEPS,
                                        TAIL_SIDE_THRUST, U_DRAG, V_DRAG, W_DRAG, W_U_COEFF,
                                        Helicopter)
from mcem_ros.models.mdp2d import MDP2D
from mcem_ros.models.robba import DEG, Robba

_OBS_LIMITS = np.array([MAX_VEL] * 3 + [MAX_POS] * 3 + [MAX_RATE] * 3 + [MAX_QUAT] * 3)


def libm_exp(a: np.ndarray) -> np.ndarray:
    """Elementwise exp through the C library (math.exp), the exponential the kernels use."""
    return np.array([math.exp(v) for v in np.asarray(a, dtype=np.float64).ravel()]).reshape(np.shape(a))


class NumpyMDP2D(MDP2D):
    """eqs 25-26 in numpy; ``exp`` = np.exp (the former code) or libm_exp (the kernel's exp)."""

    def __init__(self, *args, exp: Callable[[np.ndarray], np.ndarray] = np.exp, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.exp = exp

    def step(self, s, u, w) -> Tuple[np.ndarray, np.ndarray]:
        s, u, w = check_step(s, u, w, 2, 1, 2)
        x1, x2 = s[:, 0], s[:, 1]
        with np.errstate(over="ignore"):
            sig = 1.0 / (1.0 + self.exp(-u[:, 0]))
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

    def _in_goal(self, x: np.ndarray) -> np.ndarray:
        return np.sqrt(x[:, 0] * x[:, 0] + x[:, 1] * x[:, 1]) <= self.goal_radius

    def reward(self, x: np.ndarray) -> np.ndarray:
        x = check_batch("x", x, 2)
        return self._in_goal(x).astype(np.float64)


def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _rotate(vx, vy, vz, qx, qy, qz, qw):
    tx, ty, tz, tw = _qmul(qx, qy, qz, qw, vx, vy, vz, 0.0)
    rx, ry, rz, _ = _qmul(tx, ty, tz, tw, -qx, -qy, -qz, qw)
    return rx, ry, rz


def _express_in_body(vx, vy, vz, qx, qy, qz, qw):
    return _rotate(vx, vy, vz, -qx, -qy, -qz, qw)


def _axis_angle_quat(ax, ay, az):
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


class NumpyHelicopter(Helicopter):
    """The hover equations in numpy, one column array per state component."""

    def step(self, s, u, w) -> Tuple[np.ndarray, np.ndarray]:
        s, u, w = check_step(s, u, w, self.state_dim, 4, 6)
        a = np.clip(u, -1.0, 1.0)
        a0, a1, a2, a3 = (np.ascontiguousarray(a[:, j]) for j in range(4))
        c = [np.ascontiguousarray(s[:, j]) for j in range(self.state_dim)]
        vn, ve, vd, pn, pe, pd, p, q, r, qx, qy, qz, qw = c[:13]
        n = c[13:19]
        if self.noise:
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
            crashed |= ((np.abs(vn) > MAX_VEL) | (np.abs(ve) > MAX_VEL) | (np.abs(vd) > MAX_VEL)
                        | (np.abs(pn) > MAX_POS) | (np.abs(pe) > MAX_POS)
                        | (np.abs(p) > MAX_RATE) | (np.abs(q) > MAX_RATE) | (np.abs(r) > MAX_RATE)
                        | (np.abs(qw) < MIN_QW))
        out = np.empty_like(s)
        for j, col in enumerate((vn, ve, vd, pn, pe, pd, p, q, r, qx, qy, qz, qw, *n)):
            out[:, j] = col
        return out, crashed

    def observe(self, s) -> np.ndarray:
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

    def reward(self, x) -> np.ndarray:
        x = check_batch("x", x, 12)
        r = np.zeros(x.shape[0])
        for j in REWARD_INDICES:
            e = x[:, j]
            r = r + np.exp(-(e * e))
        return r


class NumpyRobba(Robba):
    """The NXTway-GS equations and RK4 in numpy, one column array per state component."""

    def accelerations(self, th_d, psi, psi_d, v):
        a, b, fw = self.alpha, self.beta, self.params.wheel_friction
        c, sn = np.cos(psi), np.sin(psi)
        e12 = self._mlr * c - self._jm2
        r1 = 2 * a * v - 2 * (b + fw) * th_d + 2 * b * psi_d + self._mlr * psi_d * psi_d * sn
        r2 = -2 * a * v + 2 * b * th_d - 2 * b * psi_d + self._mgl * sn
        det = self._e11 * self._e22 - e12 * e12
        return (self._e22 * r1 - e12 * r2) / det, (self._e11 * r2 - e12 * r1) / det

    def _integrate(self, th, psi, th_d, psi_d, kick, v, duration: float, n_sub: int):
        h = duration / n_sub
        lim = self.params.fall_angle_deg / DEG
        fell = np.zeros(np.shape(th), dtype=bool)
        v_free = v
        for _ in range(n_sub):
            v = np.where(kick > 1e-12, self.params.kick_voltage, v_free)
            kick = np.maximum(kick - h, 0.0)
            k1a, k1b = self.accelerations(th_d, psi, psi_d, v)
            k2a, k2b = self.accelerations(th_d + 0.5 * h * k1a, psi + 0.5 * h * psi_d,
                                          psi_d + 0.5 * h * k1b, v)
            k3a, k3b = self.accelerations(th_d + 0.5 * h * k2a,
                                          psi + 0.5 * h * (psi_d + 0.5 * h * k1b),
                                          psi_d + 0.5 * h * k2b, v)
            k4a, k4b = self.accelerations(th_d + h * k3a, psi + h * (psi_d + 0.5 * h * k2b),
                                          psi_d + h * k3b, v)
            th = th + h * (th_d + h / 6 * (k1a + k2a + k3a))
            psi = psi + h * (psi_d + h / 6 * (k1b + k2b + k3b))
            th_d = th_d + h / 6 * (k1a + 2 * k2a + 2 * k3a + k4a)
            psi_d = psi_d + h / 6 * (k1b + 2 * k2b + 2 * k3b + k4b)
            fell |= np.abs(psi) > lim
        return th, psi, th_d, psi_d, kick, fell

    def step(self, s, u, w) -> Tuple[np.ndarray, np.ndarray]:
        s, u, w = check_step(s, u, w, 5, 1, 1)
        p = self.params
        v = np.clip(u[:, 0], -p.max_voltage, p.max_voltage) + p.voltage_noise_std * w[:, 0]
        cols = [np.ascontiguousarray(s[:, j]) for j in range(5)]
        out = self._integrate(*cols, v, p.dt, int(p.substeps))
        return np.stack(out[:5], axis=1), out[5]

    def observe(self, s) -> np.ndarray:
        s = check_batch("s", s, 5)
        R = self.params.wheel_radius
        return np.stack([s[:, 1] * DEG, s[:, 3] * DEG, R * s[:, 2], R * s[:, 0]], axis=1)

    def reward(self, x) -> np.ndarray:
        x = check_batch("x", x, 4)
        return 0.5 * np.exp(-(x[:, 0] * x[:, 0])) + 0.5 * np.exp(-(x[:, 2] * x[:, 2]))
