"""Robba: the two-wheeled inverted pendulum with DC motors."""
import dataclasses
import os

import numpy as np
import pytest

from mcem_ros.models.base import BatchModel
from mcem_ros.models.robba import HAND_TUNED_THETA, Robba, RobbaParams

CONFIG = os.path.join(os.path.dirname(__file__), "..", "config", "robba_model.yaml")


def _fly(model: Robba, theta, seconds: float, n: int = 8, seed: int = 0):
    """Run u = theta . x (true state); returns (first fall step or -1 per run, discounted eq 32)."""
    rng = np.random.default_rng(seed)
    s = model.reset(rng.standard_normal((n, model.reset_noise_dim)))
    fell_at = np.full(n, -1)
    ret = np.zeros(n)
    for t in range(int(round(seconds / model.dt))):
        x = model.observe(s)
        ret += (fell_at < 0) * 0.99 ** t * model.reward(x)
        u = np.clip((x * theta).sum(axis=1, keepdims=True), model.u_low, model.u_high)
        s, term = model.step(s, u, rng.standard_normal((n, 1)))
        fell_at[term & (fell_at < 0)] = t
    return fell_at, ret


def test_protocol_and_config():
    m = Robba(RobbaParams.from_yaml(CONFIG))
    assert isinstance(m, BatchModel)
    assert m.u_low[0] == -12.0 and m.u_high[0] == 12.0 and m.dt == 0.02
    s = m.reset(np.zeros((2, 2)))
    assert s.shape == (2, m.state_dim) and np.all(m.observe(s) == 0.0)
    assert np.all(m.reward(m.observe(s)) == 1.0)


def test_open_loop_unstable_upright():
    A, _ = Robba().linearize()
    ev = np.linalg.eigvals(A).real
    assert 5.0 < ev.max() < 8.0


def test_no_control_falls_within_2_s():
    m = Robba(dataclasses.replace(RobbaParams(), kick_duration=0.0))
    fell_at, _ = _fly(m, np.zeros(4), 2.0)
    assert np.all(fell_at >= 0) and np.all(fell_at * m.dt < 2.0)


def test_lqr_holds_20_s_through_the_kick():
    m = Robba()
    theta = m.lqr_gain()
    fell_at, _ = _fly(m, theta, 20.0)
    assert np.all(fell_at < 0)
    # the kick is sized so that a twice-as-long one is beyond this controller
    big = Robba(dataclasses.replace(RobbaParams(), kick_duration=0.2))
    fell_big, _ = _fly(big, theta, 3.0)
    assert np.all(fell_big >= 0)


def test_hand_tuned_balances_but_recovers_poorly_from_the_kick():
    quiet = Robba(dataclasses.replace(RobbaParams(), kick_duration=0.0))
    fell, ret_quiet = _fly(quiet, HAND_TUNED_THETA, 10.0)
    assert np.all(fell < 0)
    m = Robba()
    _, ret_kick = _fly(m, HAND_TUNED_THETA, 4.0)
    _, ret_lqr = _fly(m, m.lqr_gain(), 4.0)
    assert ret_kick.mean() < ret_lqr.mean() and ret_kick.mean() < ret_quiet.mean() - 10


def test_reward_units_eq32():
    m = Robba()
    x = np.array([[1.0, 50.0, 0.0, 0.3], [0.0, 0.0, 1.0, 0.0]])  # 1 deg tilt; 1 m/s
    np.testing.assert_allclose(m.reward(x), [0.5 * np.exp(-1) + 0.5, 0.5 + 0.5 * np.exp(-1)])


def test_batch_of_one_equals_row_of_batch():
    m = Robba()
    rng = np.random.default_rng(4)
    s = m.reset(rng.standard_normal((50, 2)))
    s[:, :4] += 0.1 * rng.standard_normal((50, 4))
    u = rng.uniform(-12, 12, (50, 1))
    w = rng.standard_normal((50, 1))
    big, tb = m.step(s, u, w)
    for i in (0, 23, 49):
        one, t1 = m.step(s[i:i + 1], u[i:i + 1], w[i:i + 1])
        assert np.array_equal(one[0], big[i]) and t1[0] == tb[i]


def test_bad_params():
    with pytest.raises(ValueError, match="fall_angle_deg"):
        RobbaParams(fall_angle_deg=120.0)
    with pytest.raises(ValueError, match="wheel_radius"):
        RobbaParams.from_dict({"wheel_radius": -1.0})
    with pytest.raises(ValueError, match="unknown"):
        RobbaParams.from_dict({"wheel_radiu": 0.06})


def test_estimate_in_the_loop_ends_for_the_same_reason():
    from mcem_ros.models.robba_estimated import EstimatedRobba
    em = EstimatedRobba(Robba())
    assert isinstance(em, BatchModel) and em.terminal_reason == Robba.terminal_reason == "fallen"
