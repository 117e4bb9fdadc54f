"""Augmented Random Search (mcem_ros.learning.ars) and its method in `mcem experiment gym`."""
from __future__ import annotations

import numpy as np
import pytest

from mcem_ros.experiments import get_experiment
from mcem_ros.learning.ars import ArsSettings, RunningMoments, ars_step, check_foldable, fold_normalization
from mcem_ros.learning.policy import FeatureBlock, LinearGaussianPolicy

#: a cheap gym env (classic control) on a tiny budget
TINY = {"env": "MountainCarContinuous-v0", "eval_runs": 2, "eval_horizon": 40, "cma_horizon": 40,
        "max_horizon": 40, "reward_transform": "clip"}


@pytest.mark.parametrize("top", [8, 3])
def test_ars_solves_a_quadratic_bandit(top):
    """r(theta) = -|A (theta - theta*)|^2 in 6 dimensions: V1 (b = N) and V1-t reach theta*
    from 0 (distance 3.0) to within 0.15 in 300 iterations."""
    rng = np.random.default_rng(0)
    target = np.array([1.0, -2.0, 0.5, 1.5, -0.5, 1.0])
    scale = np.array([1.0, 2.0, 0.5, 1.0, 3.0, 1.0])
    st = ArsSettings(directions=8, top=top, step=0.05, noise=0.1, version="v1")
    theta = np.zeros(6)

    def r(t):
        return -np.sum((scale * (t - target)) ** 2, axis=-1)

    for _ in range(300):
        d = rng.standard_normal((8, 6))
        theta, _ = ars_step(theta, d, r(theta + 0.1 * d), r(theta - 0.1 * d), st)
    assert np.linalg.norm(theta - target) < 0.15, theta


def test_ars_step_keeps_the_top_b_and_divides_by_their_std():
    st = ArsSettings(directions=3, top=2, step=0.5, noise=0.1, version="v1")
    d = np.eye(3)
    rp, rm = np.array([1.0, 5.0, 0.0]), np.array([3.0, 0.0, 4.0])
    new, fig = ars_step(np.zeros(3), d, rp, rm, st)
    # top 2 by max(r+, r-): direction 1 (5) and 2 (4); sigma_R = std of [5, 0, 0, 4]
    sr = np.std([5.0, 0.0, 0.0, 4.0])
    assert fig["ars_sigma_r"] == pytest.approx(sr)
    assert new == pytest.approx(0.5 / (2 * sr) * np.array([0.0, 5.0, -4.0]))
    same, fig = ars_step(np.ones(3), d, np.ones(3), np.ones(3), st)  # all returns equal: no step
    assert np.array_equal(same, np.ones(3)) and fig["ars_step_norm"] == 0.0


def test_running_moments_are_those_of_every_state_added():
    rng = np.random.default_rng(1)
    batches = [rng.normal(3.0, 2.0, (n, 4)) for n in (1, 7, 50)]
    m = RunningMoments(4)
    assert np.array_equal(m.std, np.ones(4)) and np.array_equal(m.mean, np.zeros(4))
    for b in batches:
        m.add(b)
    x = np.concatenate(batches)
    assert m.count == 58
    assert np.allclose(m.mean, x.mean(axis=0)) and np.allclose(m.std, x.std(axis=0))
    m.add(np.zeros((5, 4)) + np.array([0, 0, 0, 1e9]))  # a coordinate that does not move: s = 1
    c = RunningMoments(2)
    c.add(np.array([[1.0, 2.0], [1.0, 3.0]]))
    assert c.std[0] == 1.0 and c.std[1] == pytest.approx(0.5)


def test_v2_folded_theta_acts_as_theta_on_the_normalized_state():
    policy = LinearGaussianPolicy([FeatureBlock((0, 2), True), FeatureBlock((1, 2, 0), True)], 3)
    rng = np.random.default_rng(2)
    theta = rng.standard_normal((4, policy.n_theta))
    mean, std = rng.standard_normal(3), rng.uniform(0.5, 2.0, 3)
    x = rng.standard_normal((4, 3))
    folded = fold_normalization(policy, theta, mean, std)
    assert np.allclose(policy.mean_action(folded, policy.features(x)),
                       policy.mean_action(theta, policy.features((x - mean) / std)))
    assert np.allclose(fold_normalization(policy, theta, np.zeros(3), np.ones(3)), theta)
    with pytest.raises(ValueError, match="output 0's features have no constant"):
        check_foldable(LinearGaussianPolicy([FeatureBlock((0, 1))], 2))


def _run(seed, **over):
    from mcem_ros.experiments.sweep import run_method
    return run_method(get_experiment("gym", **{**TINY, **over}), "ars", seed, 3)


@pytest.mark.parametrize("n", [1, 5, 15])
def test_ars_spends_the_em_methods_episodes(monkeypatch, n):
    """2N episodes per ARS iteration, as many iterations as make episodes_per_iteration x
    iterations (10 x 3 = 30); each row's 'episodes' counts those spent before its theta."""
    from mcem_ros.experiments import baselines
    spent = []
    real = baselines.deterministic_episodes

    def counting(model, policy, thetas, *a, **k):
        spent.append(len(thetas))
        return real(model, policy, thetas, *a, **k)

    monkeypatch.setattr(baselines, "deterministic_episodes", counting)
    res = _run(0, ars_directions=n, ars_top=1)
    assert spent == [2 * n] * (30 // (2 * n))
    per = 2 * n
    assert [row["episodes"] for row in res.rows] == [(10 * k // per) * per for k in range(4)]
    assert res.rows[-1]["episodes"] == 30


def test_ars_is_determined_by_the_seed_and_v2_normalizes_the_states_it_met():
    a, b, c = _run(4), _run(4), _run(5)
    assert a.rows == b.rows and a.theta_final == b.theta_final
    assert a.theta_final != c.theta_final
    # V2: the states met move the normalization off (0, 1); V1 keeps none
    assert a.extra["ars_state_std"] != [1.0, 1.0] and a.extra["ars_state_mean"] != [0.0, 0.0]
    v1 = _run(4, ars_version="v1")
    assert v1.extra["ars_state_mean"] == [0.0, 0.0] and v1.theta_final != a.theta_final


@pytest.mark.ros  # the gym env is made (and checked) in a child process before the run starts
@pytest.mark.parametrize("sets, message", [
    (["ars_version=v3"], "ars_version = 'v3': must be one of ['v1', 'v2']"),
    (["ars_top=6"], "ars_top = 6: must be in [1, ars_directions = 5]"),
    (["ars_directions=4", "ars_top=2"], "ars_directions = 4: 2N = 8 episodes per ARS iteration must divide"),
    (["ars_noise=0"], "ars_noise = 0"),
])
def test_bad_ars_settings_are_one_line_and_exit_2(capsys, tmp_path, sets, message):
    from mcem_ros.cli import main
    argv = ["experiment", "gym", "--methods", "ars", "--iterations", "3", "--out", str(tmp_path / "x"),
            "--quiet"]
    assert main(argv + [a for s in sets for a in ("--set", s)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "x").exists()
