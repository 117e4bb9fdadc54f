"""The 2-D toy MDP of section 5."""
import numpy as np
import pytest

from mcem_ros.models.base import BatchModel
from mcem_ros.models.mdp2d import MDP2D


def _value(model: MDP2D, theta, n_runs=500, horizon=300, gamma=0.95, seed=0) -> np.ndarray:
    """Discounted return per run of the deterministic policy u = theta^T x (eps = 0)."""
    rng = np.random.default_rng(seed)
    s = model.reset(rng.standard_normal((n_runs, model.reset_noise_dim)))
    ret = np.zeros(n_runs)
    alive = np.ones(n_runs, dtype=bool)
    theta = np.asarray(theta, dtype=float)
    for t in range(horizon + 1):
        x = model.observe(s)
        ret += alive * gamma ** t * model.reward(x)
        if t == horizon:
            break
        u = (theta[0] * x[:, 0] + theta[1] * x[:, 1])[:, None]
        s, term = model.step(s, u, rng.standard_normal((n_runs, model.noise_dim)))
        alive &= ~term
    return ret


def test_protocol_and_shapes():
    m = MDP2D()
    assert isinstance(m, BatchModel)
    s = m.reset(np.zeros((3, 1)))
    assert np.array_equal(s, [[1.0, 0.0]] * 3)
    assert m.u_low.shape == (1,) and np.isneginf(m.u_low[0]) and np.isposinf(m.u_high[0])


def test_equations_25_26():
    m = MDP2D(sigma_kappa=0.02)
    s = np.array([[0.5, 0.2]])
    w = np.array([[0.3, -0.7]])
    sn, term = m.step(s, np.array([[1.5]]), w)
    x2 = 0.2 + 1 / (1 + np.exp(-1.5)) - 0.5 + 0.02 * 0.3
    x1 = 0.5 - 0.1 * x2 + 0.02 * -0.7
    assert sn[0, 1] == pytest.approx(x2, abs=1e-15) and sn[0, 0] == pytest.approx(x1, abs=1e-15)
    assert not term[0]
    assert m.reward(np.array([[0.06, 0.08], [0.07, 0.08]])).tolist() == [1.0, 0.0]


def test_value_near_zero_for_theta_0_m4():
    v = _value(MDP2D(), (0.0, -4.0))
    assert v.mean() < 0.5


def test_value_between_6_and_11_for_theta_10_m3():
    v = _value(MDP2D(), (10.0, -3.0))
    assert 6.0 <= v.mean() <= 11.0


def test_goal_terminates():
    m = MDP2D(goal_terminates=True, sigma_kappa=0.0)
    _, term = m.step(np.array([[0.0, 0.0], [1.0, 0.0]]), np.zeros((2, 1)), np.zeros((2, 2)))
    assert term.tolist() == [True, False]


def test_batch_of_one_equals_row_of_batch():
    m = MDP2D()
    rng = np.random.default_rng(1)
    s = rng.standard_normal((50, 2))
    u = rng.standard_normal((50, 1)) * 30
    w = rng.standard_normal((50, 2))
    big, _ = m.step(s, u, w)
    for i in (0, 17, 49):
        one, _ = m.step(s[i:i + 1], u[i:i + 1], w[i:i + 1])
        assert np.array_equal(one[0], big[i])


def test_bad_input():
    with pytest.raises(ValueError, match="sigma_kappa"):
        MDP2D(sigma_kappa=-1.0)
    m = MDP2D()
    with pytest.raises(ValueError, match="u must have shape"):
        m.step(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)))
