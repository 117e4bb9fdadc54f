"""Batch rollout: the contract's step order, bit-identical per episode; evaluate; train."""
import numpy as np
import pytest

from mcem_ros.learning.learner import EpisodeSpec, Learner
from mcem_ros.models.base import BatchModel
from mcem_ros.learning.rollout import evaluate, rollout, train
from mcem_ros.learning.schedules import FixedSchedule, GeometricSchedule
from mcem_ros.core.seeding import episode_streams

from helpers import linear_policy


class LinearSystem:
    """Double integrator with noise, saturated force, terminal when |position| > 2."""

    name = "linear"
    obs_dim, action_dim, noise_dim, reset_noise_dim = 2, 1, 2, 2
    dt, max_steps = 0.1, 0
    terminal_reason = "out of range"  #: step() is terminal when |position| > 2

    def __init__(self):
        self.u_low, self.u_high = np.array([-1.0]), np.array([1.0])

    def reset(self, w0):
        s = np.empty((w0.shape[0], 2))
        s[:, 0] = 1.0 + 0.3 * w0[:, 0]
        s[:, 1] = 0.3 * w0[:, 1]
        return s

    def step(self, s, u, w):
        sn = np.empty_like(s)
        sn[:, 0] = s[:, 0] + 0.1 * s[:, 1] + 0.01 * w[:, 0]
        sn[:, 1] = s[:, 1] + 0.1 * u[:, 0] + 0.01 * w[:, 1]
        return sn, np.abs(sn[:, 0]) > 2.0

    def observe(self, s):
        return s.copy()

    def reward(self, x):
        return np.exp(-x[:, 0] * x[:, 0])


class Bandit:
    """State [x, r]: x ~ N(0, 1) at reset; one step gives r = exp(-(u - (2x - 1))^2) and ends."""

    name = "bandit"
    obs_dim, action_dim, noise_dim, reset_noise_dim = 2, 1, 0, 1
    dt, max_steps = 1.0, 0
    terminal_reason = "pulled"  #: every step() is terminal: one pull per episode

    def __init__(self):
        self.u_low, self.u_high = np.array([-np.inf]), np.array([np.inf])

    def reset(self, w0):
        return np.stack([w0[:, 0], np.zeros(len(w0))], axis=1)

    def step(self, s, u, w):
        r = np.exp(-(u[:, 0] - (2 * s[:, 0] - 1)) ** 2)
        return np.stack([s[:, 0], r], axis=1), np.ones(len(s), bool)

    def observe(self, s):
        return s.copy()

    def reward(self, x):
        return x[:, 1].copy()


P = linear_policy(0, 1, constant=True)


def reference_episode(model, policy, spec):
    """The contract's step order, written out for one episode."""
    st = episode_streams(spec.run_seed, spec.episode_id)
    s = model.reset(st.dynamics.standard_normal((1, model.reset_noise_dim)))
    rows, terminal = [], False
    for t in range(spec.horizon + 1):
        x = model.observe(s)
        r = model.reward(x)
        eps = st.policy.standard_normal(policy.n_theta) * spec.sigma
        phi = policy.features(x)
        u_raw = policy.action(spec.theta, eps, phi)
        u = np.clip(u_raw, model.u_low, model.u_high)
        rows.append((x[0], phi[0], eps, u_raw[0], u[0], r[0]))
        if terminal or t == spec.horizon:
            break
        s, term = model.step(s, u, st.dynamics.standard_normal((1, model.noise_dim)))
        terminal = bool(term[0])
    return [np.array(c) for c in zip(*rows)], terminal


def specs_for(n, horizon_fn, theta, sigma, seed=3):
    return [EpisodeSpec(i, 0, np.asarray(theta, float), np.asarray(sigma, float), horizon_fn(i), seed)
            for i in range(n)]


def test_protocol():
    assert isinstance(LinearSystem(), BatchModel)


def test_rollout_matches_reference_bit_for_bit():
    m = LinearSystem()
    sch = GeometricSchedule(0.9, 0.97)
    specs = specs_for(12, lambda i: sch.sample_horizon(episode_streams(3, i).horizon),
                      [-2.0, -1.0, 0.5], [0.5, 0.5, 0.3])
    specs[0] = EpisodeSpec(0, 0, np.array([4.0, 4.0, 4.0]), np.ones(3), 300, 3)  # runs off: terminal
    eps = rollout(m, P, specs)
    assert eps[0].terminal and eps[0].length < 301
    assert np.any(eps[0].u_raw != eps[0].u_applied)  # saturation happened
    for spec, e in zip(specs, eps):
        (x, phi, ep, ur, ua, r), term = reference_episode(m, P, spec)
        assert e.length == len(r) and e.terminal == term
        if not term:
            assert e.length == spec.horizon + 1
        for a, b in ((e.x, x), (e.phi, phi), (e.eps, ep), (e.u_raw, ur), (e.u_applied, ua), (e.r, r)):
            assert np.array_equal(a, b)
    alone = rollout(m, P, specs[5:6])[0]
    assert np.array_equal(alone.u_raw, eps[5].u_raw) and np.array_equal(alone.r, eps[5].r)


def test_rollout_checks_dimensions():
    with pytest.raises(ValueError, match="does not fit"):
        rollout(LinearSystem(), linear_policy(0),
                specs_for(1, lambda i: 3, [0.0], [1.0]))
    assert rollout(LinearSystem(), P, []) == []


def test_evaluate_is_deterministic_and_noise_free_in_policy():
    m = LinearSystem()
    th = np.array([-1.0, -1.5, 0.0])
    a = evaluate(m, P, th, 20, 50, 0.9, seed=1)
    b = evaluate(m, P, th, 20, 50, 0.9, seed=1)
    assert np.array_equal(a.discounted_returns, b.discounted_returns)
    assert a.lengths.max() == 51 and 0 < a.mean_discounted_return <= 1 / (1 - 0.9)
    # one run by hand
    rng = np.random.default_rng(1)
    s = m.reset(rng.standard_normal((20, 2)))
    disc = 0.0
    for t in range(51):
        disc += 0.9 ** t * m.reward(m.observe(s))[0]
        if t == 50:
            break
        u = np.clip(P.mean_action(th, P.features(m.observe(s))), -1, 1)
        s, _ = m.step(s, u, rng.standard_normal((20, 2)))
    assert a.discounted_returns[0] == pytest.approx(disc, rel=1e-12)
    with pytest.raises(ValueError, match="n_runs"):
        evaluate(m, P, th, 0, 5, 0.9)


def test_train_bandit_converges():
    """PoWER with H = 1 on a one-step bandit (the reward is that of the state after the step)."""
    p = linear_policy(0, constant=True, obs_dim=2)
    lr = Learner.paper(p, FixedSchedule(1), np.zeros(2), 0.3, 100, run_seed=2)
    res = train(Bandit(), p, lr, 50)
    assert len(res) == 50 and all(r.updated for r in res)
    np.testing.assert_allclose(np.mean([r.theta for r in res[-20:]], axis=0), [2.0, -1.0], atol=0.12)
    assert res[-1].mean_return > res[0].mean_return


def test_train_on_mdp2d_if_available():
    mdp = pytest.importorskip("mcem_ros.models.mdp2d")
    m = mdp.MDP2D()
    p = linear_policy(0, 1)
    lr = Learner.paper(p, GeometricSchedule(0.95, 0.99, max_horizon=400), np.array([20.0, -4.0]), 0.5, 20,
                 run_seed=1)
    res = train(m, p, lr, 3)
    assert [r.iteration for r in res] == [0, 1, 2]
    assert all(np.all(np.isfinite(r.theta)) for r in res)
    ev = evaluate(m, p, lr.theta, 50, 200, 0.95, seed=0)
    assert np.isfinite(ev.mean_discounted_return)


@pytest.mark.parametrize("mode", ["step", "episode", "mirrored"])
def test_runner_step_by_step_equals_batch_rollout(mode):
    """The controller's EpisodeRunner and the batch rollout draw the same eps in every mode."""
    from mcem_ros.control.runner import Assignment, EpisodeRunner
    m = LinearSystem()
    specs = [EpisodeSpec(i, 0, np.array([-2.0, -1.0, 0.5]), np.array([0.5, 0.5, 0.3]), 20 + i, 7, mode)
             for i in range(4)]
    batch = rollout(m, P, specs)
    runner = EpisodeRunner(P, m.u_low, m.u_high)
    for spec, e in zip(specs, batch):
        assert e.exploration == mode
        st = episode_streams(spec.run_seed, spec.episode_id)
        s = m.reset(st.dynamics.standard_normal((1, m.reset_noise_dim)))
        runner.start(Assignment(spec.episode_id, 0, spec.horizon, spec.run_seed, spec.theta, spec.sigma, mode))
        for t in range(e.length):
            out = runner.step(m.observe(s)[0])
            assert np.array_equal(out.eps, e.eps[t]) and np.array_equal(out.u_raw, e.u_raw[t])
            if t + 1 < e.length:
                s, _ = m.step(s, out.u_applied[None, :], st.dynamics.standard_normal((1, m.noise_dim)))
        if mode == "episode":  # one eps_i held for the whole episode, from the policy stream
            assert np.all(e.eps == e.eps[0])
            first = episode_streams(spec.run_seed, spec.episode_id).policy.standard_normal(3) * spec.sigma
            assert np.array_equal(e.eps[0], first)
        elif mode == "mirrored":  # held; episode 2k + 1 holds -eps of episode 2k
            assert np.all(e.eps == e.eps[0])
            pair = episode_streams(spec.run_seed, spec.episode_id - spec.episode_id % 2).policy
            first = pair.standard_normal(3) * spec.sigma
            assert np.array_equal(e.eps[0], -first if spec.episode_id % 2 else first)
        else:
            assert not np.all(e.eps == e.eps[0])


def test_bad_exploration_mode_is_rejected():
    with pytest.raises(ValueError, match="exploration"):
        rollout(LinearSystem(), P, [EpisodeSpec(0, 0, np.zeros(3), np.ones(3), 3, 0, "sometimes")])
    with pytest.raises(ValueError, match="exploration"):
        Learner.paper(P, FixedSchedule(1), np.zeros(3), 0.3, 5, exploration="held")
