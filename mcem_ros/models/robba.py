"""Robba: a planar two-wheeled inverted pendulum driven by two DC motors (NXTway-GS model).

The per-row dynamics, observation and reward are numba kernels (see mcem_ros.models.jit).

Internal state s (N, 5) in SI: [theta wheel angle (rad), psi body pitch (rad), theta-dot, psi-dot,
kick time left (s)]; psi > 0 leans forward (the direction of theta > 0). Both motors get the same
voltage u (V). reset() starts upright plus noise and arms the start kick: for the first
kick_duration seconds step() applies kick_voltage instead of u (as the real robot's start
routine does), so sensors and estimators see the kick as it happens.
The controller's state x (observe) is [tilt (deg), tilt rate (deg/s), linear velocity (m/s),
position (m)]: degrees so that eq 32's exp(-x1^2) separates 1 deg from 3 deg (in radians it
would be ~1 for any tilt short of falling), metres per second so that exp(-x3^2) halves near
0.83 m/s, about the speed the start kick produces.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Optional, Tuple

import numpy as np

from .base import check_batch, check_step
from .jit import B1C, F1C, F2, F2C, ensure_compiled, kernel

DEG = 180.0 / np.pi


@dataclass(frozen=True)
class RobbaParams:
    """Physical and episode parameters (see config/robba_model.yaml for sources)."""

    wheel_radius: float = 0.06  #: R (m)
    wheel_mass: float = 0.1  #: m, each wheel (kg)
    wheel_inertia: Optional[float] = None  #: Jw (kg m^2); None = m R^2 / 2
    body_mass: float = 1.8  #: M (kg)
    body_com_height: float = 0.09  #: L, axle to centre of mass (m)
    body_inertia: Optional[float] = None  #: J_psi about the axle-parallel axis; None = M L^2 / 3
    motor_inertia: float = 1e-3  #: n^2 Jm reflected to the wheel shaft (kg m^2)
    torque_constant: float = 0.75  #: n Kt at the shaft (N m / A)
    back_emf_constant: float = 0.75  #: n Kb at the shaft (V s / rad)
    motor_resistance: float = 9.0  #: Rm (ohm)
    motor_friction: float = 0.0  #: fm, body-motor viscous friction (N m s / rad)
    wheel_friction: float = 0.0  #: fw, wheel-floor viscous friction (N m s / rad)
    gravity: float = 9.81
    max_voltage: float = 12.0  #: |u| limit (V)
    dt: float = 0.02  #: control period (s)
    substeps: int = 4  #: RK4 substeps per control step
    fall_angle_deg: float = 45.0  #: |tilt| beyond this is fallen (terminal)
    tilt_noise_deg: float = 1.0  #: std of the start tilt (deg)
    rate_noise_deg: float = 2.0  #: std of the start tilt rate (deg/s)
    kick_voltage: float = 12.0  #: equal voltage on both motors at the start (V)
    kick_duration: float = 0.06  #: how long the kick is held (s)
    voltage_noise_std: float = 0.05  #: process noise on the applied voltage (V)
    max_steps: int = 0  #: episode limit in steps; 0 = none

    def __post_init__(self) -> None:
        positive = ("wheel_radius", "wheel_mass", "body_mass", "body_com_height",
                    "torque_constant", "back_emf_constant", "motor_resistance", "gravity",
                    "max_voltage", "dt")
        for f in positive:
            v = getattr(self, f)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{f} must be finite and > 0, got {v}")
        for f in ("motor_inertia", "motor_friction", "wheel_friction", "tilt_noise_deg",
                  "rate_noise_deg", "kick_duration", "voltage_noise_std"):
            v = getattr(self, f)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{f} must be finite and >= 0, got {v}")
        for f in ("wheel_inertia", "body_inertia"):
            v = getattr(self, f)
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{f} must be finite and >= 0 or null, got {v}")
        if not np.isfinite(self.kick_voltage):
            raise ValueError(f"kick_voltage must be finite, got {self.kick_voltage}")
        if not (0 < self.fall_angle_deg < 90):
            raise ValueError(f"fall_angle_deg must be in (0, 90), got {self.fall_angle_deg}")
        if int(self.substeps) != self.substeps or not 1 <= self.substeps <= 1000:
            raise ValueError(f"substeps must be an integer in [1, 1000], got {self.substeps}")
        if int(self.max_steps) != self.max_steps or self.max_steps < 0:
            raise ValueError(f"max_steps must be an integer >= 0, got {self.max_steps}")

    @property
    def Jw(self) -> float:
        """Wheel moment of inertia about the axle [kg m^2] (solid disc unless given)."""
        return (self.wheel_inertia if self.wheel_inertia is not None
                else self.wheel_mass * self.wheel_radius ** 2 / 2)

    @property
    def Jpsi(self) -> float:
        """Body moment of inertia about the axle [kg m^2] (thin rod unless given)."""
        return (self.body_inertia if self.body_inertia is not None
                else self.body_mass * self.body_com_height ** 2 / 3)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RobbaParams":
        """From a flat mapping; unknown keys are a ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown Robba parameter(s) {unknown}; allowed: {sorted(names)}")
        return cls(**dict(d))

    @classmethod
    def from_yaml(cls, path: str) -> "RobbaParams":
        """From a YAML file: a flat mapping, or one under a 'robba' key."""
        import yaml
        with open(path) as fh:
            d = yaml.safe_load(fh) or {}
        if "robba" in d and isinstance(d["robba"], Mapping):
            d = d["robba"]
        return cls.from_dict(d)

#: indices into the constants vector c of the kernels (Robba._c)
(_ALPHA, _BETA, _FW, _MLR, _JM2, _E11, _E22, _MGL,
 _KICK_V, _MAX_V, _V_NOISE, _DT, _LIM, _NSUB) = range(14)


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
def _accel_rows(th_d, psi, psi_d, v, c, tdd, pdd):
    """Accelerations of every element of the 1-D arrays th_d, psi, psi_d, v."""
    n = th_d.shape[0]
    if psi.shape[0] != n or psi_d.shape[0] != n or v.shape[0] != n:
        raise ValueError("robba accelerations: shapes")
    a, b, fw = c[_ALPHA], c[_BETA], c[_FW]
    mlr, jm2, e11, e22, mgl = c[_MLR], c[_JM2], c[_E11], c[_E22], c[_MGL]
    for i in range(n):
        tdd[i], pdd[i] = _accel_cs(th_d[i], psi_d[i], v[i], math.cos(psi[i]), math.sin(psi[i]),
                                   a, b, fw, mlr, jm2, e11, e22, mgl)


@kernel
def _cos_sin(x, cs, sn, m):
    """cs[:m], sn[:m] = cos(x[:m]), sin(x[:m])."""
    for i in range(m):
        cs[i] = math.cos(x[i])
        sn[i] = math.sin(x[i])


#: rows stepped together, one variable per scratch row, so the compiler vectorizes across rows
_CHUNK = 64


@kernel
def _step_rows(s, u, w, c, out, fell):
    """Hold voltage u (+ noise) for dt on every row: RK4 substeps, kick voltage while kick > 0."""
    n = s.shape[0]
    if (s.shape[1] != 5 or u.shape[1] != 1 or w.shape[1] != 1 or u.shape[0] != n
            or w.shape[0] != n or out.shape[0] != n or fell.shape[0] != n):
        raise ValueError("robba step: shapes")
    a, b, fw = c[_ALPHA], c[_BETA], c[_FW]
    mlr, jm2, e11, e22, mgl = c[_MLR], c[_JM2], c[_E11], c[_E22], c[_MGL]
    max_v, kick_v, lim, v_noise = c[_MAX_V], c[_KICK_V], c[_LIM], c[_V_NOISE]
    n_sub = int(c[_NSUB])
    h = c[_DT] / n_sub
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
            for i in range(m):
                th_d, psi_d = thd_[i], psid_[i]
                k2a, k2b = _accel_cs(th_d + 0.5 * h * k1a_[i], psi_d + 0.5 * h * k1b_[i], v_[i],
                                     cs_[i], sn_[i], a, b, fw, mlr, jm2, e11, e22, mgl)
                k2a_[i], k2b_[i] = k2a, k2b
                arg_[i] = psi_[i] + 0.5 * h * (psi_d + 0.5 * h * k1b_[i])
            _cos_sin(arg_, cs_, sn_, m)
            for i in range(m):
                th_d, psi_d = thd_[i], psid_[i]
                k3a, k3b = _accel_cs(th_d + 0.5 * h * k2a_[i], psi_d + 0.5 * h * k2b_[i], v_[i],
                                     cs_[i], sn_[i], a, b, fw, mlr, jm2, e11, e22, mgl)
                k3a_[i], k3b_[i] = k3a, k3b
                arg_[i] = psi_[i] + h * (psi_d + 0.5 * h * k2b_[i])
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
def _observe_rows(s, wheel_radius, x):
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
def _reward_exponents(x, e):
    """e = [-(x1 * x1), -(x3 * x3)] of every row (eq 32 before the exponential)."""
    n = x.shape[0]
    if x.shape[1] != 4 or e.shape[0] != n:
        raise ValueError("robba reward: shapes")
    for i in range(n):
        e[i, 0] = -(x[i, 0] * x[i, 0])
        e[i, 1] = -(x[i, 2] * x[i, 2])


@kernel
def _reward_combine(e, r):
    """eq 32 from the exponentials: r = exp(-x1^2)/2 + exp(-x3^2)/2."""
    for i in range(e.shape[0]):
        r[i] = 0.5 * e[i, 0] + 0.5 * e[i, 1]


_KERNELS = [(_step_rows, f"void({F2}, {F2}, {F2}, {F1C}, {F2C}, {B1C})"),
            (_accel_rows, f"void(float64[:], float64[:], float64[:], float64[:], {F1C}, {F1C}, {F1C})"),
            (_observe_rows, f"void({F2}, float64, {F2C})"),
            (_reward_exponents, f"void({F2}, {F2C})"),
            (_reward_combine, f"void({F2C}, {F1C})")]



class Robba:
    """Batch model of the balancing robot; reset() arms the start kick, step() applies it."""

    name = "robba"
    obs_dim = 4
    action_dim = 1
    noise_dim = 1  #: voltage disturbance
    reset_noise_dim = 2  #: start tilt, start tilt rate
    state_dim = 5
    terminal_reason = "fallen"  #: step() is terminal when |tilt| > fall_angle_deg

    def __init__(self, params: Optional[RobbaParams] = None) -> None:
        self.params = params if params is not None else RobbaParams()
        p = self.params
        self.dt = float(p.dt)
        self.max_steps = int(p.max_steps)
        self.u_low = np.array([-p.max_voltage])
        self.u_high = np.array([p.max_voltage])
        self.alpha = p.torque_constant / p.motor_resistance  # n Kt / Rm
        self.beta = p.torque_constant * p.back_emf_constant / p.motor_resistance + p.motor_friction
        M, m, R, L = p.body_mass, p.wheel_mass, p.wheel_radius, p.body_com_height
        self._e11 = (2 * m + M) * R * R + 2 * p.Jw + 2 * p.motor_inertia
        self._mlr = M * L * R
        self._jm2 = 2 * p.motor_inertia
        self._e22 = M * L * L + p.Jpsi + 2 * p.motor_inertia
        self._mgl = M * p.gravity * L
        c = np.zeros(14)
        c[[_ALPHA, _BETA, _FW, _MLR, _JM2, _E11, _E22, _MGL]] = (
            self.alpha, self.beta, p.wheel_friction, self._mlr, self._jm2, self._e11, self._e22,
            self._mgl)
        c[[_KICK_V, _MAX_V, _V_NOISE, _DT, _LIM, _NSUB]] = (
            p.kick_voltage, p.max_voltage, p.voltage_noise_std, p.dt, p.fall_angle_deg / DEG,
            int(p.substeps))
        self._c = c  #: constants of the kernels
        ensure_compiled("robba", _KERNELS)

    # -- dynamics ------------------------------------------------------------------------------
    def accelerations(self, th_d, psi, psi_d, v) -> Tuple[np.ndarray, np.ndarray]:
        """(theta-ddot, psi-ddot) of the two NXTway-GS equations for equal voltages v (arrays)."""
        args = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (th_d, psi, psi_d, v)))
        shape = args[0].shape
        flat = [np.ascontiguousarray(a).reshape(-1) for a in args]
        tdd, pdd = np.empty(flat[0].size), np.empty(flat[0].size)
        _accel_rows(*flat, self._c, tdd, pdd)
        return tdd.reshape(shape), pdd.reshape(shape)

    def applied_voltage(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Voltage (N,) the motors get now: kick_voltage while the kick lasts, else clipped u."""
        p = self.params
        v = np.clip(np.asarray(u, dtype=np.float64)[:, 0], -p.max_voltage, p.max_voltage)
        return np.where(s[:, 4] > 1e-12, p.kick_voltage, v)

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """Upright plus noise, kick armed: kick_voltage on both motors for kick_duration."""
        w0 = check_batch("w0", w0, self.reset_noise_dim)
        p = self.params
        s = np.zeros((w0.shape[0], 5))
        s[:, 1] = p.tilt_noise_deg / DEG * w0[:, 0]
        s[:, 3] = p.rate_noise_deg / DEG * w0[:, 1]
        s[:, 4] = p.kick_duration
        return s

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """Hold voltage u (+ noise) for dt; terminal when |tilt| > fall_angle_deg."""
        try:
            n = s.shape[0]
            out, fell = np.empty((n, 5)), np.empty(n, dtype=np.bool_)
            _step_rows(s, u, w, self._c, out, fell)
        except (AttributeError, IndexError, TypeError, ValueError):
            s, u, w = check_step(s, u, w, 5, 1, 1)  # the clear error, or inputs converted
            n = s.shape[0]
            out, fell = np.empty((n, 5)), np.empty(n, dtype=np.bool_)
            _step_rows(s, u, w, self._c, out, fell)
        return out, fell

    def observe(self, s: np.ndarray) -> np.ndarray:
        """x = [tilt (deg), tilt rate (deg/s), velocity R theta-dot (m/s), position R theta (m)]."""
        s = check_batch("s", s, 5)
        x = np.empty((s.shape[0], 4))
        _observe_rows(s, self.params.wheel_radius, x)
        return x

    def reward(self, x: np.ndarray) -> np.ndarray:
        """eq 32: r = exp(-x1^2)/2 + exp(-x3^2)/2 with x1 in deg, x3 in m/s."""
        x = check_batch("x", x, 4)
        e = np.empty((x.shape[0], 2))
        _reward_exponents(x, e)
        np.exp(e, out=e)  # numpy's exp, as before (it may differ from libm's in the last bit)
        r = np.empty(x.shape[0])
        _reward_combine(e, r)
        return r

    # -- linear design -------------------------------------------------------------------------
    def linearize(self) -> Tuple[np.ndarray, np.ndarray]:
        """Continuous (A, B) about upright rest in observation units: x' = A x + B u."""
        a, b, fw = self.alpha, self.beta, self.params.wheel_friction
        e12 = self._mlr - self._jm2
        det = self._e11 * self._e22 - e12 * e12
        # rows of E^-1 applied to [r1, r2]; r1, r2 linear in (th_d, psi, psi_d, v)
        r1 = np.array([-2 * (b + fw), 0.0, 2 * b, 2 * a])  # coefficients of th_d, psi, psi_d, v
        r2 = np.array([2 * b, self._mgl, -2 * b, -2 * a])
        tdd = (self._e22 * r1 - e12 * r2) / det
        pdd = (self._e11 * r2 - e12 * r1) / det
        R = self.params.wheel_radius
        # x = [DEG psi, DEG psi_d, R th_d, R th]
        A = np.zeros((4, 4))
        B = np.zeros((4, 1))
        A[0, 1] = 1.0
        A[1, :] = [pdd[1], pdd[2], DEG * pdd[0] / R, 0.0]
        A[2, :] = [R * tdd[1] / DEG, R * tdd[2] / DEG, tdd[0], 0.0]
        A[3, 2] = 1.0
        B[1, 0] = DEG * pdd[3]
        B[2, 0] = R * tdd[3]
        return A, B

    def discretize(self) -> Tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold (Ad, Bd) at dt."""
        from scipy.linalg import expm
        A, B = self.linearize()
        big = np.zeros((5, 5))
        big[:4, :4] = A * self.dt
        big[:4, 4:] = B * self.dt
        e = expm(big)
        return e[:4, :4], e[:4, 4:]

    def lqr_gain(self, q: Tuple[float, float, float, float] = (1.0, 0.0, 4.0, 1.0),
                 r: float = 0.05) -> np.ndarray:
        """theta (4,) with u = theta . x: discrete LQR on the ZOH model, cost sum x'Qx + r u^2.

        Default weights in observation units: Q = diag(1/deg^2, 0, 4/(m/s)^2, 1/m^2), r = 0.05/V^2.
        """
        from scipy.linalg import solve_discrete_are
        Ad, Bd = self.discretize()
        Q = np.diag(np.asarray(q, dtype=float))
        Rm = np.array([[float(r)]])
        P = solve_discrete_are(Ad, Bd, Q, Rm)
        K = np.linalg.solve(Rm + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        return -K[0]


#: a hand-tuned start gain u = theta . x (V per deg, V per deg/s, V per m/s, V per m): balances
#: near upright but recovers poorly from the start kick (the learning start point)
HAND_TUNED_THETA = np.array([1.0, 0.1, 16.0, 2.0])
