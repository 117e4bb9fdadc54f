"""RL-Competition helicopter hover model."""
import math

import numpy as np
import pytest

from mcem_ros.models.base import BatchModel
from mcem_ros.models.helicopter import (COMPETITION_W, HELI_BLOCKS, REWARD_INDICES,
                                        Helicopter, competition_action, competition_theta)


def _rotm(q):
    """Body->world rotation matrix of the unit quaternion q = (x, y, z, w)."""
    x, y, z, w = q
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def _mv(m, v, transpose=False):
    if transpose:
        return [sum(m[k][i] * v[k] for k in range(3)) for i in range(3)]
    return [sum(m[i][k] * v[k] for k in range(3)) for i in range(3)]


def _reference_step(vel, pos, om, q, a, n, wind):
    """The hover equations written out per substep with rotation matrices (no noise update)."""
    a = [min(max(ai, -1.0), 1.0) for ai in a]
    h = 0.01
    for _ in range(10):
        pos = [pos[i] + h * vel[i] for i in range(3)]
        rm = _rotm(q)
        uvw = _mv(rm, vel, transpose=True)
        wuvw = _mv(rm, [wind[0], wind[1], 0.0], transpose=True)
        f = [-0.18 * (uvw[0] + wuvw[0]) + n[0],
             -0.43 * (uvw[1] + wuvw[1]) - 0.54 + n[1],
             -0.49 * uvw[2] - 42.15 * a[3] + n[2]]
        fw = _mv(rm, f)
        vel = [vel[0] + h * fw[0], vel[1] + h * fw[1], vel[2] + h * (fw[2] + 9.81)]
        rv = [h * om[0], h * om[1], h * om[2]]
        ang = math.sqrt(sum(c * c for c in rv))
        if ang < 1e-4:
            d = [c / 2 for c in rv] + [math.sqrt(1 - sum((c / 2) ** 2 for c in rv))]
        else:
            d = [c / ang * math.sin(ang / 2) for c in rv] + [math.cos(ang / 2)]
        x1, y1, z1, w1 = q
        x2, y2, z2, w2 = d
        q = [w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
             w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
             w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
             w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2]
        dot = [-12.78 * om[0] + 33.04 * a[0] + n[3],
               -10.12 * om[1] - 33.32 * a[1] + n[4],
               -8.16 * om[2] + 70.54 * a[2] + n[5]]
        om = [om[i] + h * dot[i] for i in range(3)]
    return vel, pos, om, q


def test_protocol():
    m = Helicopter()
    assert isinstance(m, BatchModel)
    s = m.reset(np.zeros((2, 0)))
    assert s.shape == (2, m.state_dim) and np.all(s[:, 12] == 1.0)
    assert m.max_steps == 6000 and m.dt == pytest.approx(0.1)
    assert m.reward(m.observe(s)).tolist() == [9.0, 9.0]


def test_noise_off_matches_reference_step_by_step():
    m = Helicopter(noise=False, wind=(0.7, -0.4))
    rng = np.random.default_rng(3)
    steps = 60
    actions = np.clip(0.3 * rng.standard_normal((steps, 4)) + [0.0, 0.0, 0.0, 0.23], -1, 1)
    s = m.reset(np.zeros((1, 0)))
    vel, pos, om, q = [0.0] * 3, [0.0] * 3, [0.0] * 3, [0.0, 0.0, 0.0, 1.0]
    for t in range(steps):
        s, _ = m.step(s, actions[t:t + 1], rng.standard_normal((1, 6)))
        vel, pos, om, q = _reference_step(vel, pos, om, q, actions[t], [0.0] * 6, (0.7, -0.4))
        ref = vel + pos + om + q
        np.testing.assert_allclose(s[0, :13], ref, rtol=1e-9, atol=1e-9, err_msg=f"step {t}")
        assert abs(math.sqrt(sum(c * c for c in s[0, 9:13])) - 1.0) < 1e-9
    assert np.all(s[0, 13:] == 0.0)
    # the observation is the body-frame velocity / position, rates and quaternion vector part
    o = m.observe(s)[0]
    rm = _rotm(q)
    np.testing.assert_allclose(o[0:3], np.clip(_mv(rm, vel, True), -5, 5), atol=1e-9)
    np.testing.assert_allclose(o[3:6], np.clip(_mv(rm, pos, True), -20, 20), atol=1e-9)
    np.testing.assert_allclose(o[9:12], q[:3], atol=1e-12)


def test_ar1_noise_held_over_the_step():
    m = Helicopter(noise=True)
    s = m.reset(np.zeros((1, 0)))
    w = np.array([[1.0, -1.0, 0.5, 0.0, 2.0, -2.0]])
    s, _ = m.step(s, np.array([[0.0, 0.0, 0.0, 0.23]]), w)
    std = np.array([0.1941, 0.2975, 0.6058, 0.1508, 0.2492, 0.0734])
    np.testing.assert_allclose(s[0, 13:], 0.2 * 2.0 * std * w[0], rtol=1e-15)
    s2, _ = m.step(s, np.array([[0.0, 0.0, 0.0, 0.23]]), w)
    np.testing.assert_allclose(s2[0, 13:], 0.8 * s[0, 13:] + 0.4 * std * w[0], rtol=1e-15)


def test_competition_controller_hovers_6000_steps_zero_action_crashes():
    m = Helicopter(noise=True)
    n = 10
    rng = np.random.default_rng(2024)
    s = m.reset(np.zeros((n, 0)))
    crashed = np.zeros(n, dtype=bool)
    for _ in range(m.max_steps):
        u = np.clip(competition_action(m.observe(s)), m.u_low, m.u_high)
        s, term = m.step(s, u, rng.standard_normal((n, 6)))
        crashed |= term
    assert (~crashed).sum() >= 9
    s = m.reset(np.zeros((n, 0)))
    crashed = np.zeros(n, dtype=bool)
    for _ in range(100):
        s, term = m.step(s, np.zeros((n, 4)), rng.standard_normal((n, 6)))
        crashed |= term
    assert crashed.all()


def test_blocks_reproduce_competition_controller():
    theta = competition_theta()
    rng = np.random.default_rng(5)
    o = rng.standard_normal((7, 12))
    u = np.zeros((7, 4))
    k = 0
    for j, (idx, const) in enumerate(HELI_BLOCKS):
        for i in idx:
            u[:, j] += theta[k] * o[:, i]
            k += 1
        if const:
            u[:, j] += theta[k]
            k += 1
    assert k == theta.size == 12 == COMPETITION_W.size
    np.testing.assert_allclose(u, competition_action(o), rtol=1e-14, atol=1e-15)


def test_crash_rules_and_quirk():
    m = Helicopter(noise=False)
    s = m.reset(np.zeros((4, 0)))
    s[0, 5] = 100.0  # far down: never a crash in the reference
    s[1, 3] = 20.5  # north beyond 20 m
    s[2, 8] = 13.0  # yaw rate beyond 4 pi
    s[3, 9], s[3, 12] = math.sin(math.radians(16)), math.cos(math.radians(16))  # 32 deg roll
    hover = np.array([[0.0, 0.0, 0.0, 0.2327]] * 4)
    _, term = m.step(s, hover, np.zeros((4, 6)))
    assert term.tolist() == [False, True, True, True]


def test_rewards():
    m = Helicopter()
    x = np.zeros((2, 12))
    x[1, 3] = 1.0
    x[1, 6] = 3.0  # rates are not among the nine eq-31 components
    r = m.reward(x)
    assert r[0] == 9.0 and r[1] == pytest.approx(8.0 + math.exp(-1.0))
    assert len(set(REWARD_INDICES)) == 9
    s = m.reset(np.zeros((2, 0)))
    s[:, 0] = 1.0
    nat = Helicopter.native_reward(s, np.array([False, True]), 10)
    assert nat[0] == -1.0
    crash = 3 * 20 ** 2 + 3 * 12.566 ** 2 + 3 * 5 ** 2 + math.sin(math.radians(15)) ** 2
    assert nat[1] == pytest.approx(-crash * 5990, rel=1e-4)


def test_batch_of_one_equals_row_of_batch():
    m = Helicopter(noise=True, wind=(1.0, 0.5))
    rng = np.random.default_rng(9)
    s = m.reset(np.zeros((50, 0)))
    s[:, :9] = 0.5 * rng.standard_normal((50, 9))
    u = np.clip(0.4 * rng.standard_normal((50, 4)), -1, 1)
    w = rng.standard_normal((50, 6))
    big, tb = m.step(s, u, w)
    ob = m.observe(big)
    for i in (0, 31, 49):
        one, t1 = m.step(s[i:i + 1], u[i:i + 1], w[i:i + 1])
        assert np.array_equal(one[0], big[i]) and t1[0] == tb[i]
        assert np.array_equal(m.observe(one)[0], ob[i])


def test_bad_input():
    with pytest.raises(ValueError, match="wind"):
        Helicopter(wind=(1.0,))
    with pytest.raises(ValueError, match="u must have shape"):
        Helicopter().step(np.zeros((1, 19)), np.zeros((1, 3)), np.zeros((1, 6)))


def test_linear_gaussian_policy_blocks():
    from mcem_ros.learning.tasks import make_policy
    from mcem_ros.models.helicopter import HELI_BLOCKS
    pol = make_policy(HELI_BLOCKS, 12)
    o = np.random.default_rng(0).standard_normal((5, 12))
    u = pol.action(competition_theta(), np.zeros(12), pol.features(o))
    np.testing.assert_allclose(u, competition_action(o), rtol=1e-14, atol=1e-15)
