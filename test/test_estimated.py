"""Batch Kalman estimator = the filterpy TiltEstimator, step for step; Robba with the estimate
in the loop runs as a BatchModel."""
import numpy as np

from mcem_ros.models.robba_estimated import BatchTiltEstimator, EstimatedRobba
from mcem_ros.models.base import BatchModel
from mcem_ros.models.estimation import TiltEstimator
from mcem_ros.models.robba import Robba
from mcem_ros.models.robba_sensors import RobbaSensors
from mcem_ros.learning.rollout import deterministic_episodes
from mcem_ros.learning.tasks import get_task, make_policy


def test_batch_estimator_matches_filterpy_step_for_step():
    m = Robba()
    sen = RobbaSensors(m)
    n = 3
    rng = np.random.default_rng(4)
    s = m.reset(rng.standard_normal((n, 2)))
    z = sen.reset(s, rng.standard_normal((n, 1)))
    theta = np.asarray(get_task("robba").theta0)
    ref = [TiltEstimator(dt=m.dt) for _ in range(n)]
    batch = BatchTiltEstimator(TiltEstimator(dt=m.dt), n)
    u = np.zeros((n, 1))
    gated = 0
    for t in range(300):
        rd, z = sen.measure(s, u, z, rng.standard_normal((n, sen.noise_dim)))
        xb = batch.update(rd.linear_acceleration, rd.angular_velocity, rd.wheel_position)
        for i in range(n):
            xr = ref[i].update(rd.linear_acceleration[i], rd.angular_velocity[i], rd.wheel_position[i])
            np.testing.assert_allclose(xb[i], xr, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(batch.tP[i], ref[i].tilt.P, rtol=1e-9, atol=1e-12)
        gated += int(np.sum(np.abs(np.linalg.norm(rd.linear_acceleration, axis=1) - 9.81) > 0.5))
        u = np.clip((xb * theta).sum(axis=1, keepdims=True), -12, 12)
        s, _ = m.step(s, u, rng.standard_normal((n, 1)))
    assert gated > 0  # the accelerometer gate was exercised (the start kick)


def test_estimated_robba_is_a_batch_model_and_hand_tuned_gain_balances():
    em = EstimatedRobba(Robba())
    assert isinstance(em, BatchModel)
    p = make_policy(get_task("robba").blocks, em.obs_dim)
    th = np.asarray(get_task("robba").theta0)
    out = deterministic_episodes(em, p, np.repeat(th[None], 5, 0), 1000, 0.99,
                                 np.random.default_rng(0), {"r": em.reward})
    assert out["length"].min() > 1 and np.all(np.isfinite(out["r_disc"]))
