"""Robba with the Kalman-fused state in the loop, as one BatchModel: the controller sees the
estimate of :class:`mcem_ros.models.estimation.TiltEstimator` fed by
:class:`mcem_ros.models.robba_sensors.RobbaSensors`, not the true state.

:class:`BatchTiltEstimator` is the same filter vectorized over N robots (the tilt filter on
[angle, gyro bias] and the wheel filter on [theta, theta-dot], with filterpy's predict and
Joseph-form update written out for 2 x 2); a test checks it against the filterpy estimator
step for step. Sensor samples are taken, as in the sim node, after each step with the
voltage being applied; the episode ends when the true tilt passes the fall angle.
"""
from __future__ import annotations

import numpy as np

from mcem_ros.models.estimation import DEG, TiltEstimator
from mcem_ros.models.robba import Robba
from mcem_ros.models.robba_sensors import RobbaSensors

_G = 9.81


def _predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, Bu: np.ndarray | float) -> None:
    """x = F x + B u; P = F P F^T + Q, for (N, 2) x and (N, 2, 2) P, in place."""
    x[:] = np.einsum("ij,nj->ni", F, x) + Bu
    P[:] = np.einsum("ij,njk,lk->nil", F, P, F) + Q


def _update(x: np.ndarray, P: np.ndarray, z: np.ndarray, r: float, rows: np.ndarray) -> None:
    """Scalar measurement of x[0] with variance r, Joseph form, on ``rows`` only, in place."""
    if not rows.any():
        return
    xs, Ps = x[rows], P[rows]
    y = z[rows] - xs[:, 0]
    S = Ps[:, 0, 0] + r
    K = Ps[:, :, 0] / S[:, None]  # P H^T S^-1, (n, 2)
    xs = xs + K * y[:, None]
    IKH = np.broadcast_to(np.eye(2), Ps.shape).copy()
    IKH[:, :, 0] -= K
    Ps = np.einsum("nij,njk,nlk->nil", IKH, Ps, IKH) + r * K[:, :, None] * K[:, None, :]
    x[rows], P[rows] = xs, Ps


class BatchTiltEstimator:
    """TiltEstimator for N robots at once (same parameters, same step order)."""

    def __init__(self, like: TiltEstimator, n: int) -> None:
        self.p = like
        self.n = int(n)
        self.reset()

    def reset(self) -> None:
        n, p = self.n, self.p
        self.tx = np.zeros((n, 2))
        self.tP = np.broadcast_to(np.diag([100.0, 10.0]), (n, 2, 2)).copy()
        self.wx = np.zeros((n, 2))
        self.wP = np.broadcast_to(np.diag([p.quantum ** 2, 1.0]), (n, 2, 2)).copy()
        self.last_rate = np.zeros(n)
        self.started = False

    def update(self, acc: np.ndarray, gyr: np.ndarray, wheel_pos: np.ndarray) -> np.ndarray:
        """One fused sample per robot: (N, 3), (N, 3), (N, k) -> x (N, 4)."""
        p, h = self.p, self.p.dt
        angle = np.arctan2(-acc[:, 0], acc[:, 2]) * DEG
        rate = gyr[:, 1] * DEG
        trusted = np.abs(np.linalg.norm(acc, axis=1) - _G) <= p.accel_gate
        theta_rel = wheel_pos.mean(axis=1)
        if not self.started:
            self.tx[:, 0] = np.where(trusted, angle, 0.0)
            self.tx[:, 1] = 0.0
            self.tP[~trusted] = np.diag([1.0, 0.01])
        else:
            F = np.array([[1.0, -h], [0.0, 1.0]])
            Bu = np.stack([h * 0.5 * (rate + self.last_rate), np.zeros(self.n)], axis=1)
            _predict(self.tx, self.tP, F, np.diag([p.q_angle, p.q_bias]) * h, Bu)
            _update(self.tx, self.tP, angle, p.r_angle, trusted)
        self.last_rate = rate
        tilt = self.tx[:, 0].copy()
        tilt_rate = rate - self.tx[:, 1]
        theta = theta_rel + tilt / DEG
        if not self.started:
            self.wx[:, 0], self.wx[:, 1] = theta, 0.0
            self.started = True
        else:
            F = np.array([[1.0, h], [0.0, 1.0]])
            Q = p.q_wheel_accel * np.array([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]])
            _predict(self.wx, self.wP, F, Q, 0.0)
            _update(self.wx, self.wP, theta, p.quantum ** 2 / 12.0, np.ones(self.n, dtype=bool))
        R = p.wheel_radius
        return np.stack([tilt, tilt_rate, R * self.wx[:, 1], R * self.wx[:, 0]], axis=1)


class EstimatedRobba:
    """BatchModel: Robba whose observation is the Kalman estimate from its simulated sensors.

    The batch state row is an index into the episode's robots; the physical, sensor and filter
    states live in this object (one batch of episodes at a time, reset() starts a new one).
    """

    name = "robba_estimated"

    def __init__(self, model: Robba, sensors: RobbaSensors | None = None,
                 estimator: TiltEstimator | None = None) -> None:
        self.robot = model
        self.sensors = sensors or RobbaSensors(model)
        self.estimator = estimator or TiltEstimator(dt=model.dt, wheel_radius=model.params.wheel_radius,
                                                    encoder_ppr=self.sensors.encoder_ppr)
        self.obs_dim, self.action_dim = model.obs_dim, model.action_dim
        self.noise_dim = model.noise_dim + self.sensors.noise_dim
        self.reset_noise_dim = model.reset_noise_dim + self.sensors.reset_noise_dim + self.sensors.noise_dim
        self.u_low, self.u_high = model.u_low, model.u_high
        self.dt, self.max_steps = model.dt, getattr(model, "max_steps", 0)
        self.terminal_reason = model.terminal_reason  #: a fall of the true state, as Robba's

    def reset(self, w0: np.ndarray) -> np.ndarray:
        """New batch: robots, sensors and filters; the first sample is taken with u = 0."""
        m, sn = self.robot, self.sensors
        a, b = m.reset_noise_dim, m.reset_noise_dim + sn.reset_noise_dim
        n = w0.shape[0]
        self._s = m.reset(w0[:, :a])
        self._z = sn.reset(self._s, w0[:, a:b])
        self._kf = BatchTiltEstimator(self.estimator, n)
        self._x = np.zeros((n, self.obs_dim))
        self._sample(np.arange(n), np.zeros((n, 1)), w0[:, b:])
        return np.arange(n, dtype=float)[:, None]

    def _sample(self, idx: np.ndarray, u: np.ndarray, w: np.ndarray) -> None:
        rd, z = self.sensors.measure(self._s[idx], u, self._z[idx], w)
        self._z[idx] = z
        if idx.size == self._kf.n:
            self._x[idx] = self._kf.update(rd.linear_acceleration, rd.angular_velocity, rd.wheel_position)
        else:  # filters of the other robots are frozen: they have ended
            sub = BatchTiltEstimator(self.estimator, idx.size)
            sub.tx, sub.tP, sub.wx, sub.wP = (a[idx].copy()
                                              for a in (self._kf.tx, self._kf.tP, self._kf.wx, self._kf.wP))
            sub.last_rate, sub.started = self._kf.last_rate[idx].copy(), self._kf.started
            self._x[idx] = sub.update(rd.linear_acceleration, rd.angular_velocity, rd.wheel_position)
            for a, b in ((self._kf.tx, sub.tx), (self._kf.tP, sub.tP),
                         (self._kf.wx, sub.wx), (self._kf.wP, sub.wP)):
                a[idx] = b
            self._kf.last_rate[idx] = sub.last_rate

    def step(self, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        idx = np.asarray(s[:, 0], dtype=int)
        k = self.robot.noise_dim
        s_new, term = self.robot.step(self._s[idx], u, w[:, :k])
        self._s[idx] = s_new
        self._sample(idx, np.asarray(u, dtype=float), w[:, k:])
        return s.copy(), term

    def observe(self, s: np.ndarray) -> np.ndarray:
        return self._x[np.asarray(s[:, 0], dtype=int)].copy()

    def true_observation(self, s: np.ndarray) -> np.ndarray:
        return self.robot.observe(self._s[np.asarray(s[:, 0], dtype=int)])

    def reward(self, x: np.ndarray) -> np.ndarray:
        return self.robot.reward(x)
