"""Robba's sensors, vectorized: accelerometer, single-axis gyro with drifting bias, 64-ppr encoders.

Outputs are what sensor_msgs/Imu and sensor_msgs/JointState carry, in REP-103/145 form:
IMU frame x forward, y left, z up, fixed to the body; pitch psi > 0 (leaning forward) is a
positive rotation about +y. ``angular_velocity`` (rad/s; only y is measured, x and z are 0),
``linear_acceleration`` (m/s^2, specific force: reads +9.81 on z at rest upright);
JointState ``position`` (rad, wheel relative to the body, quantized to 2 pi / ppr) and
``velocity`` (rad/s, count difference over dt) for [left_wheel, right_wheel].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mcem_ros.core.checks import check_int
from mcem_ros.models.robba import DEG, Robba


@dataclass(frozen=True)
class SensorReading:
    """One sample of all sensors for N robots."""

    angular_velocity: np.ndarray  #: (N, 3) rad/s
    linear_acceleration: np.ndarray  #: (N, 3) m/s^2
    wheel_position: np.ndarray  #: (N, 2) rad
    wheel_velocity: np.ndarray  #: (N, 2) rad/s


class RobbaSensors:
    """Sensor model; its own state (N, 3) is [gyro bias (rad/s), previous left, right counts]."""

    noise_dim = 5  #: accel x, y, z, gyro white noise, gyro bias walk
    reset_noise_dim = 1  #: initial gyro bias
    state_dim = 3

    def __init__(self, model: Robba, accel_height: float = 0.05, accel_noise_std: float = 0.05,
                 gyro_noise_density_deg: float = 0.1, gyro_bias_std_deg: float = 1.0,
                 gyro_bias_walk_deg: float = 0.02, encoder_ppr: int = 64) -> None:
        for f, v in (("accel_height", accel_height), ("accel_noise_std", accel_noise_std),
                     ("gyro_noise_density_deg", gyro_noise_density_deg),
                     ("gyro_bias_std_deg", gyro_bias_std_deg),
                     ("gyro_bias_walk_deg", gyro_bias_walk_deg)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{f} must be finite and >= 0, got {v}")
        check_int("encoder_ppr", encoder_ppr, 1)
        self.model = model
        self.dt = model.dt
        self.accel_height = float(accel_height)  #: IMU above the axle along the body (m)
        self.accel_noise_std = float(accel_noise_std)  #: per sample (m/s^2)
        # white noise of density d sampled at 1/dt (bandwidth 1/(2 dt)): std d sqrt(1/(2 dt))
        self.gyro_noise_std = gyro_noise_density_deg / DEG * np.sqrt(0.5 / self.dt)
        self.gyro_bias_std = gyro_bias_std_deg / DEG
        self.gyro_bias_walk = gyro_bias_walk_deg / DEG * np.sqrt(self.dt)  #: per sample (rad/s)
        self.encoder_ppr = int(encoder_ppr)
        self.rad_per_count = 2 * np.pi / self.encoder_ppr

    def reset(self, s: np.ndarray, w0: np.ndarray) -> np.ndarray:
        """Sensor state for robots in state s: random initial gyro bias, counts at s."""
        s = np.asarray(s, dtype=np.float64)
        w0 = np.asarray(w0, dtype=np.float64)
        if w0.ndim != 2 or w0.shape != (s.shape[0], 1):
            raise ValueError(f"w0 must have shape ({s.shape[0]}, 1), got {w0.shape}")
        c = self._counts(s)
        return np.stack([self.gyro_bias_std * w0[:, 0], c, c], axis=1)

    def _counts(self, s: np.ndarray) -> np.ndarray:
        return np.floor((s[:, 0] - s[:, 1]) / self.rad_per_count + 0.5)

    def measure(self, s: np.ndarray, u: np.ndarray, z: np.ndarray,
                w: np.ndarray) -> tuple[SensorReading, np.ndarray]:
        """Read the sensors of robots in state s while voltage u (N, 1) is applied: (reading, z')."""
        s = np.asarray(s, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        n = s.shape[0]
        for name, a, width in (("s", s, 5), ("u", u, 1), ("z", z, 3), ("w", w, self.noise_dim)):
            if a.shape != (n, width):
                raise ValueError(f"{name} must have shape ({n}, {width}), got {a.shape}")
        m = self.model
        th, psi, th_d, psi_d = (np.ascontiguousarray(s[:, j]) for j in range(4))
        v = m.applied_voltage(s, u)
        th_dd, psi_dd = m.accelerations(th_d, psi, psi_d, v)
        R, h, g = m.params.wheel_radius, self.accel_height, m.params.gravity
        c, sn = np.cos(psi), np.sin(psi)
        # world acceleration of the IMU point (horizontal forward, vertical up)
        ax = R * th_dd + h * (psi_dd * c - psi_d * psi_d * sn)
        az = -h * (psi_dd * sn + psi_d * psi_d * c)
        acc = np.zeros((n, 3))
        acc[:, 0] = ax * c - (az + g) * sn + self.accel_noise_std * w[:, 0]
        acc[:, 1] = self.accel_noise_std * w[:, 1]
        acc[:, 2] = ax * sn + (az + g) * c + self.accel_noise_std * w[:, 2]
        bias = z[:, 0] + self.gyro_bias_walk * w[:, 4]
        gyro = np.zeros((n, 3))
        gyro[:, 1] = psi_d + bias + self.gyro_noise_std * w[:, 3]
        counts = self._counts(s)
        pos = counts * self.rad_per_count
        vel = (counts - z[:, 1]) * self.rad_per_count / self.dt
        reading = SensorReading(gyro, acc, np.stack([pos, pos], axis=1),
                                np.stack([vel, vel], axis=1))
        return reading, np.stack([bias, counts, counts], axis=1)
