"""Robba: a planar two-wheeled inverted pendulum driven by two DC motors (NXTway-GS model).

The per-row dynamics, observation and reward are the numba kernels of
mcem_ros.models.robba_kernels; this module holds the parameters and the BatchModel.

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
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import yaml

from mcem_ros.core.checks import check_int
from mcem_ros.models import robba_kernels as K
from mcem_ros.models.base import check_batch, exp_reward, run_step
from mcem_ros.models.jit import ensure_compiled
from mcem_ros.models.robba_kernels import DEG


@dataclass(frozen=True)
class RobbaParams:
    """Physical and episode parameters (see config/robba_model.yaml for sources)."""

    wheel_radius: float = 0.06  #: R (m)
    wheel_mass: float = 0.1  #: m, each wheel (kg)
    wheel_inertia: float | None = None  #: Jw (kg m^2); None = m R^2 / 2
    body_mass: float = 1.8  #: M (kg)
    body_com_height: float = 0.09  #: L, axle to centre of mass (m)
    body_inertia: float | None = None  #: J_psi about the axle-parallel axis; None = M L^2 / 3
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
        if check_int("substeps", self.substeps, 1, " and <= 1000") > 1000:
            raise ValueError(f"substeps must be an integer >= 1 and <= 1000, got {self.substeps}")
        check_int("max_steps", self.max_steps, 0)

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
    def from_dict(cls, d: Mapping[str, Any]) -> RobbaParams:
        """From a flat mapping; unknown keys are a ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown Robba parameter(s) {unknown}; allowed: {sorted(names)}")
        return cls(**dict(d))

    @classmethod
    def from_yaml(cls, path: str) -> RobbaParams:
        """From a YAML file: a flat mapping, or one under a 'robba' key."""
        with open(path) as fh:
            d = yaml.safe_load(fh) or {}
        if "robba" in d and isinstance(d["robba"], Mapping):
            d = d["robba"]
        return cls.from_dict(d)

class Robba:
    """Batch model of the balancing robot; reset() arms the start kick, step() applies it."""

    name = "robba"
    obs_dim = 4
    action_dim = 1
    noise_dim = 1  #: voltage disturbance
    reset_noise_dim = 2  #: start tilt, start tilt rate
    state_dim = 5
    terminal_reason = "fallen"  #: step() is terminal when |tilt| > fall_angle_deg

    def __init__(self, params: RobbaParams | None = None) -> None:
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
        c = np.zeros(K.N_CONSTANTS)
        c[[K.ALPHA, K.BETA, K.FW, K.MLR, K.JM2, K.E11, K.E22, K.MGL]] = (
            self.alpha, self.beta, p.wheel_friction, self._mlr, self._jm2, self._e11, self._e22,
            self._mgl)
        c[[K.KICK_V, K.MAX_V, K.V_NOISE, K.DT, K.LIM, K.NSUB]] = (
            p.kick_voltage, p.max_voltage, p.voltage_noise_std, p.dt, p.fall_angle_deg / DEG,
            int(p.substeps))
        self._c = c  #: constants of the kernels
        ensure_compiled("robba", K.KERNELS)

    # -- dynamics ------------------------------------------------------------------------------
    def accelerations(self, th_d, psi, psi_d, v) -> tuple[np.ndarray, np.ndarray]:
        """(theta-ddot, psi-ddot) of the two NXTway-GS equations for equal voltages v (arrays)."""
        args = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (th_d, psi, psi_d, v)))
        shape = args[0].shape
        flat = [np.ascontiguousarray(a).reshape(-1) for a in args]
        tdd, pdd = np.empty(flat[0].size), np.empty(flat[0].size)
        K.accel_rows(*flat, self._c, tdd, pdd)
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

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hold voltage u (+ noise) for dt; terminal when |tilt| > fall_angle_deg."""
        return run_step(K.step_rows, self._c, s, u, w, 5, 1, 1)

    def observe(self, s: np.ndarray) -> np.ndarray:
        """x = [tilt (deg), tilt rate (deg/s), velocity R theta-dot (m/s), position R theta (m)]."""
        s = check_batch("s", s, 5)
        x = np.empty((s.shape[0], 4))
        K.observe_rows(s, self.params.wheel_radius, x)
        return x

    def reward(self, x: np.ndarray) -> np.ndarray:
        """eq 32: r = exp(-x1^2)/2 + exp(-x3^2)/2 with x1 in deg, x3 in m/s."""
        return exp_reward(x, 4, 2, K.reward_exponents, K.reward_combine)

    # -- linear design -------------------------------------------------------------------------
    def linearize(self) -> tuple[np.ndarray, np.ndarray]:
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

    def discretize(self) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold (Ad, Bd) at dt."""
        from scipy.linalg import expm  # scipy: only for the linearised model
        A, B = self.linearize()
        big = np.zeros((5, 5))
        big[:4, :4] = A * self.dt
        big[:4, 4:] = B * self.dt
        e = expm(big)
        return e[:4, :4], e[:4, 4:]

    def lqr_gain(self, q: tuple[float, float, float, float] = (1.0, 0.0, 4.0, 1.0),
                 r: float = 0.05) -> np.ndarray:
        """theta (4,) with u = theta . x: discrete LQR on the ZOH model, cost sum x'Qx + r u^2.

        Default weights in observation units: Q = diag(1/deg^2, 0, 4/(m/s)^2, 1/m^2), r = 0.05/V^2.
        """
        from scipy.linalg import solve_discrete_are  # scipy: only for the linearised model
        Ad, Bd = self.discretize()
        Q = np.diag(np.asarray(q, dtype=float))
        Rm = np.array([[float(r)]])
        P = solve_discrete_are(Ad, Bd, Q, Rm)
        K = np.linalg.solve(Rm + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        return -K[0]


#: a hand-tuned start gain u = theta . x (V per deg, V per deg/s, V per m/s, V per m): balances
#: near upright but recovers poorly from the start kick (the learning start point)
HAND_TUNED_THETA = np.array([1.0, 0.1, 16.0, 2.0])
