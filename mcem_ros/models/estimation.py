"""State estimation for Robba from raw IMU and wheel encoders (works the same on the real robot).

Inputs are exactly sensor_msgs/Imu (angular_velocity rad/s, linear_acceleration m/s^2, body
frame x forward, y left, z up) and sensor_msgs/JointState (wheel angles in rad, relative to the
body). Output: x = [tilt (deg), tilt rate (deg/s), linear velocity (m/s), position (m)].
"""
from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike

from mcem_ros.core.checks import check_int

DEG = 180.0 / np.pi
_AXES = {"x": 0, "y": 1, "z": 2}


def accel_tilt_deg(linear_acceleration: ArrayLike, pitch_axis: str = "y") -> float:
    """Tilt from the gravity direction alone (deg); positive leaning towards +x."""
    a = np.asarray(linear_acceleration, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"linear_acceleration must have 3 components, got shape {a.shape}")
    if pitch_axis != "y":
        raise ValueError(f"pitch_axis must be 'y' (x forward, z up), got {pitch_axis!r}")
    return float(np.arctan2(-a[0], a[2]) * DEG)


class TiltEstimator:
    """Kalman filter on [angle, gyro bias] (deg) fused with a constant-velocity filter on the wheels.

    Tilt filter: predict angle += dt (gyro - bias), update with the accelerometer angle;
    Q = diag(q_angle, q_bias) dt, R = r_angle (deg units). Wheel filter: state [theta, theta-dot]
    of the absolute wheel angle (encoder angle + tilt), measured with the quantization variance.
    """

    def __init__(self, dt: float = 0.02, q_angle: float = 0.001, q_bias: float = 0.003,
                 r_angle: float = 0.03, wheel_radius: float = 0.06, encoder_ppr: int = 64,
                 q_wheel_accel: float = 400.0, pitch_axis: str = "y",
                 accel_gate: float = 0.5) -> None:
        for f, v in (("dt", dt), ("q_angle", q_angle), ("q_bias", q_bias), ("r_angle", r_angle),
                     ("wheel_radius", wheel_radius), ("q_wheel_accel", q_wheel_accel)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{f} must be finite and > 0, got {v}")
        check_int("encoder_ppr", encoder_ppr, 1)
        if pitch_axis not in _AXES:
            raise ValueError(f"pitch_axis must be one of 'x', 'y', 'z', got {pitch_axis!r}")
        self.dt = float(dt)
        self.q_angle, self.q_bias, self.r_angle = float(q_angle), float(q_bias), float(r_angle)
        self.wheel_radius = float(wheel_radius)
        self.quantum = 2 * np.pi / int(encoder_ppr)
        self.q_wheel_accel = float(q_wheel_accel)  #: white wheel-acceleration density (rad^2/s^3)
        self.pitch_axis = pitch_axis
        if not (np.isfinite(accel_gate) and accel_gate > 0):
            raise ValueError(f"accel_gate must be finite and > 0 m/s^2, got {accel_gate}")
        #: the accelerometer angle is used only while | |a| - g | <= accel_gate (m/s^2): during
        #: a kick or a hard stop the robot's own acceleration would dominate it
        self.accel_gate = float(accel_gate)
        self.reset()

    def reset(self) -> None:
        """Forget everything; the first sample initialises the angle from the accelerometer."""
        self.tilt = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
        self.tilt.H = np.array([[1.0, 0.0]])
        self.tilt.P = np.diag([100.0, 10.0])
        self.tilt.R = np.array([[self.r_angle]])
        self.wheel = KalmanFilter(dim_x=2, dim_z=1)
        self.wheel.H = np.array([[1.0, 0.0]])
        self.wheel.R = np.array([[self.quantum ** 2 / 12.0]])
        self.wheel.P = np.diag([self.quantum ** 2, 1.0])
        self._started = False
        self._last_rate = 0.0
        self.state = np.zeros(4)

    def update(self, linear_acceleration: ArrayLike, angular_velocity: ArrayLike,
               wheel_positions: ArrayLike, dt: float | None = None) -> np.ndarray:
        """Fuse one sample; returns x = [tilt deg, tilt rate deg/s, velocity m/s, position m]."""
        h = self.dt if dt is None else float(dt)
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"dt must be finite and > 0, got {h}")
        acc = np.asarray(linear_acceleration, dtype=np.float64)
        gyr = np.asarray(angular_velocity, dtype=np.float64)
        wp = np.asarray(wheel_positions, dtype=np.float64)
        if gyr.shape != (3,):
            raise ValueError(f"angular_velocity must have 3 components, got shape {gyr.shape}")
        if wp.ndim != 1 or wp.size < 1:
            raise ValueError(f"wheel_positions must be a non-empty vector, got shape {wp.shape}")
        for name, a in (("linear_acceleration", acc), ("angular_velocity", gyr),
                        ("wheel_positions", wp)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be finite, got {a}")
        angle_meas = accel_tilt_deg(acc, "y")
        rate = gyr[_AXES[self.pitch_axis]] * DEG
        kf = self.tilt
        trusted = abs(float(np.linalg.norm(acc)) - 9.81) <= self.accel_gate
        if not self._started:
            # start upright (0 deg, about 1 deg uncertain) when the first accelerometer sample
            # is not gravity alone (e.g. taken during the start kick)
            kf.x = np.array([[angle_meas if trusted else 0.0], [0.0]])
            if not trusted:
                kf.P = np.diag([1.0, 0.01])
        else:
            kf.F = np.array([[1.0, -h], [0.0, 1.0]])
            kf.B = np.array([[h], [0.0]])
            kf.Q = np.diag([self.q_angle, self.q_bias]) * h
            # angle += dt (gyro - bias), the gyro averaged over the interval (trapezoid)
            kf.predict(u=np.array([[0.5 * (rate + self._last_rate)]]))
            if trusted:
                kf.update(np.array([[angle_meas]]))
        self._last_rate = rate
        tilt_deg = float(kf.x[0, 0])
        tilt_rate = rate - float(kf.x[1, 0])
        theta = float(np.mean(wp)) + tilt_deg / DEG  # encoders measure relative to the body
        wf = self.wheel
        if not self._started:
            wf.x = np.array([[theta], [0.0]])
            self._started = True
        else:
            wf.F = np.array([[1.0, h], [0.0, 1.0]])
            q = self.q_wheel_accel
            wf.Q = q * np.array([[h ** 3 / 3, h ** 2 / 2], [h ** 2 / 2, h]])
            wf.predict()
            wf.update(np.array([[theta]]))
        self.state = np.array([tilt_deg, tilt_rate, self.wheel_radius * float(wf.x[1, 0]),
                               self.wheel_radius * float(wf.x[0, 0])])
        return self.state.copy()
