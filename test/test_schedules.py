"""Schedules: closed-form b(t), a(T), validation, and the Monte Carlo identity of DESIGN §2."""
import numpy as np
import pytest

from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule, schedule_from_spec


@pytest.mark.parametrize("gamma,delta", [(0.95, 0.95), (0.99, 0.95), (0.5, 1.0), (0.5, 0.0), (-0.1, 0.5),
                                         (float("nan"), 0.5)])
def test_geometric_rejects_bad_parameters(gamma, delta):
    with pytest.raises(ValueError, match="gamma|delta"):
        GeometricSchedule(gamma, delta)


@pytest.mark.parametrize("H", [-1, 2.5, True])
def test_fixed_rejects_bad_H(H):
    with pytest.raises(ValueError, match="H"):
        FixedSchedule(H)


def test_max_horizon_validation():
    with pytest.raises(ValueError, match="max_horizon"):
        GeometricSchedule(0.9, 0.95, max_horizon=-1)


def test_b_closed_form_and_normalized():
    s = GeometricSchedule(0.95, 0.99)
    t = np.arange(5)
    q = 0.95 / 0.99
    np.testing.assert_allclose(s.b(t), (1 - q) * q ** t)
    assert abs(s.b(np.arange(5000)).sum() - 1.0) < 1e-9  # b is a distribution over t
    assert abs(s.a(np.arange(5000)).sum() - 1.0) < 1e-9


def test_fixed_schedule():
    s = FixedSchedule(80)
    assert s.sample_horizon(np.random.default_rng(0)) == 80
    np.testing.assert_array_equal(s.b(np.arange(81)), np.full(81, 1 / 81))
    assert s.name == "power"


def test_horizon_distribution_and_determinism():
    s = GeometricSchedule(0.95, 0.99)
    Ts = np.array([s.sample_horizon(np.random.default_rng(i)) for i in range(20000)])
    assert Ts.min() >= 0
    mean, se = Ts.mean(), Ts.std() / np.sqrt(len(Ts))
    assert abs(mean - 0.99 / 0.01) < 4 * se  # E[T] = delta / (1 - delta)
    assert abs(np.mean(Ts == 0) - 0.01) < 0.004  # a(0) = 1 - delta
    a = [s.sample_horizon(np.random.default_rng(7)) for _ in range(3)]
    assert a[0] == a[1] == a[2]


def test_monte_carlo_identity():
    """E_T[sum_{t<=T} b(t) r_t] = (1 - gamma/delta) sum_t gamma^t r_t."""
    gamma, delta = 0.9, 0.97
    s = GeometricSchedule(gamma, delta)
    r = np.random.default_rng(1).uniform(0, 1, 600)
    C = np.cumsum(s.b(np.arange(len(r))) * r)  # C[T] = sum_{t<=T} b(t) r_t
    rng = np.random.default_rng(2)
    vals = np.array([C[min(s.sample_horizon(rng), len(r) - 1)] for _ in range(40000)])
    target = (1 - gamma / delta) * np.sum(gamma ** np.arange(len(r)) * r)
    se = vals.std() / np.sqrt(len(vals))
    assert abs(vals.mean() - target) < 4 * se
    # and exactly, summing over a(T)
    T = np.arange(len(r))
    exact = np.sum(s.a(T) * C) + delta ** len(r) * C[-1]
    assert abs(exact - target) < 1e-12


def test_cap_truncates_rewards_after_max_horizon():
    gamma, delta, Tmax = 0.9, 0.97, 30
    s = GeometricSchedule(gamma, delta, max_horizon=Tmax)
    rng = np.random.default_rng(3)
    assert max(s.sample_horizon(rng) for _ in range(3000)) == Tmax
    r = np.random.default_rng(4).uniform(0, 1, 100)
    C = np.cumsum(s.b(np.arange(len(r))) * r)
    T = np.arange(Tmax + 1)
    assert abs(s.a(T).sum() - 1.0) < 1e-12
    exact = np.sum(s.a(T) * C[T])
    target = (1 - gamma / delta) * np.sum(gamma ** T * r[: Tmax + 1])
    assert abs(exact - target) < 1e-12


def test_spec_round_trip_and_errors():
    for s in (GeometricSchedule(0.95, 0.99, 500), FixedSchedule(50)):
        s2 = schedule_from_spec(s.to_spec())
        assert type(s2) is type(s) and s2.to_spec() == s.to_spec()
    with pytest.raises(ValueError, match="type"):
        schedule_from_spec({"type": "sarsa"})
    with pytest.raises(ValueError):
        schedule_from_spec({"type": "power", "horizon": 3})
