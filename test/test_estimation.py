"""Robba's sensor model and the Kalman tilt estimator."""
import dataclasses

import numpy as np
import pytest

from mcem_ros.models.estimation import TiltEstimator, accel_tilt_deg
from mcem_ros.models.robba import Robba, RobbaParams
from mcem_ros.models.robba_sensors import RobbaSensors


def test_sensors_at_rest():
    m = Robba(dataclasses.replace(RobbaParams(), kick_duration=0.0))
    sen = RobbaSensors(m, accel_noise_std=0.0, gyro_noise_density_deg=0.0, gyro_bias_std_deg=0.0,
                       gyro_bias_walk_deg=0.0)
    s = m.reset(np.zeros((1, 2)))
    s[0, 1] = np.radians(5.0)
    s[0, 0] = 2 * np.pi / 64 * 3.4  # wheel turned 3.4 counts relative to the ground
    z = sen.reset(s, np.zeros((1, 1)))
    rd, z = sen.measure(s, np.zeros((1, 1)), z, np.zeros((1, 5)))
    assert rd.linear_acceleration.shape == (1, 3) and rd.angular_velocity.shape == (1, 3)
    # encoders count the wheel relative to the body, in whole pulses
    counts = rd.wheel_position[0] / (2 * np.pi / 64)
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-12)
    assert accel_tilt_deg(rd.linear_acceleration[0]) == pytest.approx(5.0, abs=0.5)


def test_kalman_tilt_within_1_deg_rms_accelerometer_worse():
    """LQR (on the true state) balances Robba under motor disturbances for 20 s."""
    m = Robba(dataclasses.replace(RobbaParams(), kick_duration=0.0, voltage_noise_std=0.5))
    sen = RobbaSensors(m)
    theta = m.lqr_gain()
    est = TiltEstimator(dt=m.dt)  # Q_angle 0.001, Q_bias 0.003, R 0.03 (deg units)
    rng = np.random.default_rng(7)
    s = m.reset(rng.standard_normal((1, 2)))
    z = sen.reset(s, rng.standard_normal((1, 1)))
    u = np.zeros((1, 1))
    err_kf, err_acc, err_x = [], [], []
    for _ in range(1000):
        rd, z = sen.measure(s, u, z, rng.standard_normal((1, sen.noise_dim)))
        xe = est.update(rd.linear_acceleration[0], rd.angular_velocity[0], rd.wheel_position[0])
        x = m.observe(s)[0]
        err_kf.append(xe[0] - x[0])
        err_acc.append(accel_tilt_deg(rd.linear_acceleration[0]) - x[0])
        err_x.append(xe - x)
        u = np.clip((theta * x).sum(keepdims=True)[None], -12.0, 12.0)
        s, term = m.step(s, u, rng.standard_normal((1, 1)))
        assert not term[0]
    rms_kf = np.sqrt(np.mean(np.square(err_kf)))
    rms_acc = np.sqrt(np.mean(np.square(err_acc)))
    assert rms_kf < 1.0 and rms_acc > rms_kf
    rms = np.sqrt(np.mean(np.square(err_x), axis=0))
    assert rms[2] < 0.1 and rms[3] < 0.02  # m/s, m from 64-ppr encoders


def test_estimator_bad_input():
    with pytest.raises(ValueError, match="r_angle"):
        TiltEstimator(r_angle=0.0)
    est = TiltEstimator()
    with pytest.raises(ValueError, match="angular_velocity"):
        est.update([0, 0, 9.81], [0, np.nan, 0], [0.0, 0.0])
